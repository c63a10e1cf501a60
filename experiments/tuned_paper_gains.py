"""The paper's observer with the best gains its form allows, for each experiment's claims
(issue 19, item 10). Writes experiments/tuned_paper_gains.json, which ``camobs-jax
figures`` reads into paper_figs/CLAIMS.md ("The paper observer with tuned gains") and
draws dashed beside the present gains in Figs 4, 6 and 8.

The paper's form (eqs 16-18): ŷ' = W θ̂ + K e, θ̂' = Λ Wᵀ e with K = diag(k_1..k_{2N-2})
> 0 and Λ = diag(k_{2N-1}..k_{2N+4}) > 0; Lemma 1 allows any symmetric positive definite
Λ ("full Λ"). The tuner is ``camobs_jax.tune`` (what ``camobs-jax tune`` runs): its
parameters are log K and Λ = C Cᵀ through log C_jj and C_ij / C_ii, so every step is a
gain of that form; ``[tune] fixed = ["lambda_lower"]`` keeps C, hence Λ, diagonal.

Per experiment n, on its own scene and noise model:

1. a coarse grid of starts, each scored by the objective (``steps = 0``): diagonal
   Λ = c·diag(1/Ĝ_jj), K = k·I (``gains = "tuned-diagonal"``); full Λ = rate·k·Ĝ⁻¹
   (``gains = "gramian"``) and the tuned diagonal gains;
2. Adam from the best starts (``STEPS`` steps), the lowest objective kept;
3. the check: ``paper.measure_claims`` (the figures' exact claim checks) on the
   figures' own runs (noise seed 0, not a training draw), and for the noisy experiments
   on ``HELD_OUT`` other noise draws.

Objective: the tuner's loss with ``time_weight = "window"`` and ``windows`` = the claim's
windows: the mean over the training runs and over the frames in the windows of
Σ_j ((k̂_j - k_j) / k_j)², j over (fx, fy, u0, v0): a smooth surrogate of "every
intrinsic within 1 % on those frames".

    .venv/bin/python experiments/tuned_paper_gains.py [--steps 80] [--quick]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import numpy as np

import camobs_jax as cj
from camobs_jax import paper

OUT = pathlib.Path(__file__).with_suffix(".json")
STEPS = 80
# Adam's step in the unconstrained parameters: 0.05 (5 % of a gain) for the diagonal; the
# full Λ's factor entries are correlations, and at 0.05 its runs rose after a few steps.
LEARNING_RATE = {"diagonal": 0.05, "full": 0.02}
# Then, from the best so far, these many steps at these fractions of the step size (a
# single refinement at 0.2x had left experiment 2's diagonal Λ 1.4 s short of E2-start;
# 12 more steps at 0.4x met it).
REFINE = ((40, 0.4), (40, 0.1))
HELD_OUT = 8
# The claims' windows [start, stop) in s (stops past the end take the last frame).
WINDOWS = {
    1: [[8.0, 11.0]],                # E1-accurate (8-10 s)
    2: [[3.0, 6.0], [8.0, 11.0]],    # E2-start (3 s to the disturbance), E2-recover / -accurate (2 s after it)
    3: [[7.0, 10.0], [12.0, 15.0]],  # E3-track (7-10 s), E3-settle (12-14 s)
}
NOISE_DRAWS = {1: 4, 2: 4, 3: 1}     # experiment 3 is noise-free
DIAGONAL_GRID = [(k, c) for k in (20.0, 100.0) for c in (1e3, 1e4, 1e5)]
FULL_GRID = [(k, r) for k in (20.0, 100.0) for r in (0.5, 1.5, 5.0)]
N_ADAM_STARTS = 2


def spec_doc(n: int, observer: dict, steps: int, lr: float, doc: dict | None = None, fixed=()) -> dict:
    doc = dict(paper.experiment_doc(n) if doc is None else doc)
    doc["observer"] = dict(doc["observer"], **observer)
    doc["tune"] = {"scenes": "config", "held_out": 0, "noise_draws": NOISE_DRAWS[n], "steps": steps,
                   "learning_rate": lr, "time_weight": "window", "windows": WINDOWS[n], "fixed": list(fixed)}
    return doc


def tuned_table(res) -> dict:
    """The tuned ``[observer]`` table, JSON-ready."""
    return json.loads(json.dumps(res.doc["observer"], default=lambda x: np.asarray(x).tolist()))


def search(n: int, starts: list[tuple[str, dict]], steps: int, lr: float, doc=None, fixed=()) -> dict:
    """Score every start, run Adam from the best ``N_ADAM_STARTS``, refine the best
    (``REFINE``), keep the lowest objective seen."""
    scored = []
    for name, obs in starts:
        res = cj.tune(cj.parse_tune_spec(spec_doc(n, obs, 0, lr, doc, fixed)), progress=False)
        loss = float(res.losses[0])
        scored.append((loss if np.isfinite(loss) else np.inf, name, obs))
        print(f"  start {name}: objective {loss:.4g}", flush=True)
    scored.sort(key=lambda x: x[0])
    best = None
    runs = [(name, obs, steps, lr) for _, name, obs in scored[:N_ADAM_STARTS]] + list(REFINE)
    for run in runs:
        refine = len(run) == 2
        if refine:   # from the best so far, with smaller steps
            if not steps:
                break
            run = (f"{best['start'].removesuffix(', refined')}, refined",
                   {k: v for k, v in best["observer"].items() if k != "initial"}, min(run[0], steps), lr * run[1])
        name, obs, n_steps, step = run
        t0 = time.perf_counter()
        res = cj.tune(cj.parse_tune_spec(spec_doc(n, obs, n_steps, step, doc, fixed)), progress=False)
        print(f"  Adam from {name} (step size {step:g}): {res.train_before:.4g} -> {res.train_after:.4g} "
              f"(step {res.best_step} of {n_steps}, {time.perf_counter() - t0:.0f} s)", flush=True)
        if best is None or res.train_after < best["objective"]:
            best = {"observer": tuned_table(res), "objective": res.train_after, "start": name,
                    "objective_start": best["objective_start"] if refine else res.train_before,
                    "best_step": res.best_step, "steps": n_steps, "learning_rate": step,
                    "objective_per_step": res.losses.tolist()}
    best["grid"] = [{"start": name, "objective": None if not np.isfinite(v) else v} for v, name, _ in scored]
    return best


def tune_experiment(n: int, steps: int, doc=None) -> dict:
    print(f"experiment {n}{'' if doc is None else ' (variant)'}: diagonal Λ", flush=True)
    diag = search(n, [(f"tuned-diagonal k={k:g} c={c:g}", {"kind": "fang2011", "gains": "tuned-diagonal", "k": k,
                                                          "c": c}) for k, c in DIAGONAL_GRID],
                  steps, LEARNING_RATE["diagonal"], doc, fixed=("lambda_lower",))
    lam = np.asarray(diag["observer"]["lambda_matrix"])
    assert np.count_nonzero(lam - np.diag(np.diag(lam))) == 0, "the diagonal search left the diagonal"
    print(f"experiment {n}: full Λ", flush=True)
    starts = [(f"gramian k={k:g} rate={r:g}", {"kind": "fang2011", "gains": "gramian", "k": k, "rate": r})
              for k, r in FULL_GRID]
    starts.append(("the tuned diagonal Λ", {k: v for k, v in diag["observer"].items() if k != "initial"}))
    full = search(n, starts, steps, LEARNING_RATE["full"], doc)
    return {"windows": WINDOWS[n], "noise_draws": NOISE_DRAWS[n], "steps": steps, "learning_rate": LEARNING_RATE,
            "refine": [{"steps": a, "step_size_fraction": b} for a, b in REFINE], "diagonal": diag, "full": full}


def by_id(claims, n=None):
    return {c["id"]: c for c in claims if n is None or c["id"].startswith(f"E{n}-")}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--quick", action="store_true", help="3 Adam steps, 2 held-out draws (a smoke run; "
                                                         "writes to /tmp, not the JSON)")
    args = ap.parse_args()
    steps, held_out = (3, 2) if args.quick else (args.steps, HELD_OUT)
    out = pathlib.Path("/tmp/tuned_paper_gains_quick.json") if args.quick else OUT
    t0 = time.perf_counter()

    # Each experiment's search is kept as it ends (a run killed on a shared machine resumes).
    partial = out.with_suffix(".partial.json")
    done = json.loads(partial.read_text()) if partial.exists() else {}
    settings = {"steps": steps, "windows": WINDOWS, "draws": NOISE_DRAWS, "lr": LEARNING_RATE, "refine": REFINE,
                "grids": [DIAGONAL_GRID, FULL_GRID]}
    if done.get("settings") != json.loads(json.dumps(settings)):
        done = {"settings": settings}

    def kept(key, fn):
        if key not in done:
            done[key] = fn()
            partial.write_text(json.dumps(done))
        return done[key]

    exps = {n: kept(str(n), lambda n=n: tune_experiment(n, steps)) for n in (1, 2, 3)}
    tables = {form: {n: exps[n][form]["observer"] for n in exps} for form in ("diagonal", "full")}
    presets = {p: paper.ESTIMATOR_PRESETS[p][0] for p in ("diagonal", "gramian")}

    print("checking the claims on the figures' runs", flush=True)
    present = {p: by_id(paper.observer_claims({n: presets[p] for n in (1, 2, 3)}, p)[0]) for p in presets}
    tuned = {form: by_id(paper.observer_claims(tables[form], f"tuned {form} Λ")[0]) for form in tables}
    # held-out noise draws (experiments 1 and 2; 3 is noise-free): the same scene, noise keys 1..HELD_OUT
    scene_key = jax.random.PRNGKey(0)
    held = {form: {} for form in tables}
    for form in tables:
        for d in range(1, held_out + 1):
            cl = by_id(paper.observer_claims(tables[form], form, keys=(scene_key, jax.random.PRNGKey(d)))[0])
            for cid, c in cl.items():
                if cid[1] in "12":
                    held[form].setdefault(cid, []).append(c)

    claims = []
    for cid, c in present["diagonal"].items():
        rec = {k: c[k] for k in ("id", "figure", "claim", "metric", "unit", "limit")}
        rec["present"] = {p: {"value": present[p][cid]["value"], "holds": present[p][cid]["holds"]} for p in present}
        for form in tables:
            t = tuned[form][cid]
            rec[f"tuned_{form}"] = {"value": t["value"], "holds": t["holds"], "shortfall": paper.shortfall(t)}
        if cid in held["diagonal"]:
            rec["held_out"] = {}
            for form in tables:
                hs = held[form][cid]
                vals = [np.inf if h["value"] is None else h["value"] for h in hs]
                med = float(np.median(vals))
                rec["held_out"][f"tuned_{form}"] = {"met": sum(h["holds"] for h in hs), "of": len(hs),
                                                    "median": med if np.isfinite(med) else None}
        claims.append(rec)

    # What experiment 1's noise costs: the same tuning on experiment 1 with the noise off.
    clean_doc = dict(paper.experiment_doc(1), noise={"kind": "off"})
    clean = kept("1-noise-free", lambda: tune_experiment(1, steps, clean_doc))
    clean_claims = {form: by_id(paper.observer_claims({1: clean[form]["observer"], 2: tables[form][2],
                                                         3: tables[form][3]}, form, docs={1: clean_doc})[0], 1)
                    for form in ("diagonal", "full")}
    parts = []
    for cid in ("E1-accurate", "E1-converge"):
        c = tuned["diagonal"][cid]

        def show(rec):
            return "never" if rec["value"] is None else f"{rec['value']:.3g} {rec['unit']}"

        parts.append(f"{cid} ({c['metric']}): without the noise {show(clean_claims['diagonal'][cid])} "
                     f"(diagonal Λ) and {show(clean_claims['full'][cid])} (full Λ), with it "
                     f"{show(tuned['diagonal'][cid])} and {show(tuned['full'][cid])}")
    noise_cost = ("Tuned the same way on experiment 1 with its noise off (objective "
                  f"{clean['diagonal']['objective']:.3g} diagonal, {clean['full']['objective']:.3g} full Λ, against "
                  f"{exps[1]['diagonal']['objective']:.3g} and {exps[1]['full']['objective']:.3g} with the "
                  "noise): " + "; ".join(parts) + ". The bound above (the differences y = p_i - p_1 alone) is "
                  "why no gain set closes the gap.")

    data = {
        "produced_by": {"file": "experiments/tuned_paper_gains.py", "command": paper.TUNED_COMMAND
                        + (" --quick" if args.quick else ""),
                        # wall time of the process that wrote the file (one that resumed counts its part only)
                        "seconds": round(time.perf_counter() - t0, 1),
                        "tuner": "camobs_jax.tune (camobs-jax tune)"},
        "objective": (
            "Objective (the tuner's loss with `time_weight = \"window\"` and `windows`): the mean over the "
            "training runs and over the frames in the claims' windows of Σ_j ((k̂_j - k_j)/k_j)², j over fx, fy, "
            "u0, v0, a smooth surrogate of \"every intrinsic within 1 % on those frames\"; windows [start, stop) "
            + "; ".join(f"experiment {n}: {', '.join(f'[{a:g}, {b:g})' for a, b in w)} s" for n, w in WINDOWS.items())
            + f". Training runs: the experiment's scene with {NOISE_DRAWS[1]} noise draws (experiments 1 and 2) "
            f"from `[tune] seed = 0`, none of them the figures' draw, which is the check. Starts: a grid of "
            f"{len(DIAGONAL_GRID)} diagonal (`tuned-diagonal`, c and k) and {len(FULL_GRID)} full (`gramian`, "
            f"rate and k, and the tuned diagonal) gain sets scored by the objective; Adam ({steps} steps of "
            f"{LEARNING_RATE['diagonal']:g} diagonal, {LEARNING_RATE['full']:g} full, in the log gains and the factor "
            f"of Λ) from the best {N_ADAM_STARTS} of each, then from the best "
            + " and ".join(f"{a} steps of {b:g}x that" for a, b in REFINE) + "; "
            "the lowest objective kept. The check is "
            "the exact claim check of the table above on the figures' runs (noise seed 0)"
            + (f", and on {held_out} other noise draws for experiments 1 and 2" if held_out else "") + "."),
        "experiments": {str(n): e for n, e in exps.items()},
        "claims": claims,
        "noise_cost": noise_cost,
        "noise_free_experiment_1": clean,
    }
    out.write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
    partial.unlink()
    print(paper.tuned_markdown(data))
    print(f"wrote {out} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
