"""Monte Carlo comparison of the estimators against the Cramér-Rao bound.

For each scene set and each pixel-noise level σ, ``--trials`` independent noise
draws (white Gaussian of std σ on every pixel coordinate of every frame; gyro
exact; no filter) are fed to

- batch LS: maximum likelihood on the reprojection error (``calibrate_batch``,
  optimistix Levenberg-Marquardt from its closed-form start);
- linear LS: the filtered regression of eq 14-15 (``calibrate_linear``);
- the paper's observer (eqs 16-18 with a diagonal gain Λ, the paper's form): by
  default the tuned diagonal gains (``gains = "tuned-diagonal"``,
  Λ = 1e5·diag(1/Ĝ_jj), K = 100 I, which converges noise-free in 5.7 s);
  ``--paper-gains defaults`` uses the example gains (``gains = "example"``, Λ =
  diag(2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3), K = 20 I), which barely moves θ̂ in 10 s
  even without noise (fx 500 -> 485 px), so its RMSE is just the initial error;
- the recommended observer (full gain Λ = 1.5·20·Ĝ⁻¹, ``recommended_observer``);
- beyond the paper, the online filtered least-squares estimator (``FilteredLeastSquares``
  via ``least_squares_estimator``: k = 2 1/s, prior worth 0.05 s of data, no forgetting);

the observers start from eq 28's guess (500, 510, 400, 300) and are read at the
last frame (t = 10 s). No estimator gets a pre-filter: all see the same raw noisy
samples. Scene sets:

- ``paper``: section 4's camera and motion (eqs 26-27, 780×582, 30 fps, 10 s) with
  four fixed points (the ones the tests and ``tune_gains.py`` use);
- ``random``: the same camera and motion, a new random 4-point scene per trial
  (``random_scene`` vmapped over keys: central 40 % of the frame, depth 2-5 m).

The bound is ``crlb`` (same reprojection model and parameterisation as the batch
fit: unknowns the 4 intrinsics and each point's bearing at its first frame; white
Gaussian noise of std σ on every pixel coordinate; gyro exact). For random scenes
the reference is the RMS of the per-scene bound, sqrt(mean over scenes of the CRLB
variance), which is what an efficient estimator's RMSE over random scenes would be.

Statistics per estimator, intrinsic and level: RMSE over every trial with a finite
estimate (diverged ones included), the median |error| (robust to a few blow-ups),
the bias, and the divergence fraction: a trial *diverged* when its estimate is not
finite, the solver reports failure, or any intrinsic is off by more than 50 % of
its true value.

Output: a table on stdout, ``paper_figs/compare_estimators.json`` (every number),
``paper_figs/compare_estimators.csv`` (one row per scene set, level, estimator and
intrinsic), ``paper_figs/compare_estimators.png`` (RMSE against σ, log-log, one
panel per intrinsic and scene set, the CRLB as a line) and
``paper_figs/compare_estimators_median.png`` (the same for median |error|).

    .venv/bin/python experiments/compare_estimators.py            # 200 trials per level
    .venv/bin/python experiments/compare_estimators.py --quick    # 40 trials, a smoke run
    .venv/bin/python experiments/compare_estimators.py --trials 500

Vectorisation: every trial of a level runs in one jitted program. Data, CRLB,
linear LS and both observers are ``jax.vmap``-ed over trials. The batch fit is
mapped with ``jax.lax.map`` (one trial after another inside the program): under
``vmap`` its Levenberg-Marquardt while-loop (its QR step included) ran ~5x slower on
this 2-core CPU than the sequential map, measured with 200 trials.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import _paper
from camobs_jax._batch import calibrate_batch
from camobs_jax._crlb import crlb
from camobs_jax._estimators import (
    ExampleGains,
    Fang2011Options,
    Intrinsics,
    TunedDiagonalGains,
    least_squares_estimator,
    recommended_observer,
)
from camobs_jax._linear import calibrate_linear
from camobs_jax._metrics import DIVERGE_BAND

POINTS = [list(p) for p in _paper.POINTS]
GUESS = jnp.asarray(_paper.GUESS)  # eq 28
NOISE_LEVELS = (0.1, 0.316, 1.0, 3.0)
ESTIMATORS = ("batch", "linear", "paper_observer", "recommended_observer", "least_squares")
LABELS = {
    "batch": "batch LS (optimistix LM)",
    "linear": "linear LS (filtered eq 14-15)",
    "paper_observer": "paper's observer (diagonal Λ)",
    "recommended_observer": "recommended observer (Λ = c·Ĝ⁻¹)",
    "least_squares": "online filtered LS (beyond the paper)",
}
STYLE = {
    "batch": dict(color="tab:blue", marker="o"),
    "linear": dict(color="tab:orange", marker="s"),
    "paper_observer": dict(color="tab:green", marker="^"),
    "recommended_observer": dict(color="tab:red", marker="D"),
    "least_squares": dict(color="tab:purple", marker="v"),
}
TARGET_RATIO = 1.25  # issue 3: batch LS RMSE within 1.25x the CRLB at σ = 0.316 px
CHECK_LEVEL = "0.316"
DIVERGED_REL = DIVERGE_BAND  # the toolkit's one divergence band (|error| above 50 % of the truth)
HERE = os.path.dirname(os.path.abspath(__file__))
OUT_DIR = os.path.join(HERE, "..", "paper_figs")


def _scenario(points):
    return cj.paper_scenario(POINTS) if points is None else eqx.tree_at(
        lambda s: s.points, cj.paper_scenario(POINTS), points)


def _measure(points, key, std):
    truth = cj.simulate_truth(_scenario(points))
    return truth, cj.measure(truth, key, pixel_noise=cj.GaussianNoise(std))


def _paper_gain_observer(meas, gains: str):
    design = ExampleGains() if gains == "defaults" else TunedDiagonalGains()   # "tuned": the data-scaled form
    return Fang2011Options(initial=Intrinsics.of(GUESS), gains=design).design(meas)


@eqx.filter_jit
def fast_estimates(points, keys, std, paper_gains: str):
    """Linear LS and both observers, vmapped over trials (``points`` (M, N, 3))."""

    def one(pts, key):
        truth, meas = _measure(pts, key, std)
        lin = calibrate_linear(meas)
        po = cj.solve_observer(_paper_gain_observer(meas, paper_gains), meas, GUESS, throw=False)
        ro = cj.solve_observer(recommended_observer(meas, GUESS), meas, GUESS, throw=False)
        ls = cj.solve_observer(least_squares_estimator(meas, GUESS), meas, GUESS, throw=False, method="scan")
        return {
            "truth": truth.intrinsics[0],
            "linear": lin.intrinsics, "linear_ok": lin.successful,
            "paper_observer": po.intrinsics[-1], "paper_observer_ok": po.successful,
            "recommended_observer": ro.intrinsics[-1], "recommended_observer_ok": ro.successful,
            "least_squares": ls.intrinsics[-1], "least_squares_ok": ls.successful,
        }

    return jax.vmap(one)(points, keys)


@eqx.filter_jit
def batch_estimates(points, keys, std):
    """Batch LS over trials with ``jax.lax.map`` (see the module docstring)."""

    def one(args):
        pts, key = args
        _, meas = _measure(pts, key, std)
        res = calibrate_batch(meas)
        return {"batch": res.intrinsics, "batch_ok": res.successful, "batch_steps": res.num_steps,
                "batch_noise_std": res.noise_std}

    return jax.lax.map(one, (points, keys))


@eqx.filter_jit
def crlb_std(points):
    """Per-scene CRLB std of [fx, fy, u0, v0] at σ = 1 px (it scales with σ)."""
    return jax.vmap(lambda p: crlb(_scenario(p), 1.0).std)(points)


def scene_points(kind: str, key, n_trials: int):
    """(points (M, 4, 3), n_rejected) for the scene set ``kind``; for ``random``
    extra candidates are drawn so that M = ``n_trials`` valid scenes remain."""
    if kind == "paper":
        return jnp.broadcast_to(jnp.asarray(POINTS, float), (n_trials, 4, 3)), 0
    base = cj.paper_scenario(POINTS)
    n_draw = int(n_trials * 1.25) + 8
    pts, ok = jax.jit(jax.vmap(lambda k: cj.random_scene(k, base, 4)))(jax.random.split(key, n_draw))
    ok = np.asarray(ok)
    if ok.sum() < n_trials:
        raise RuntimeError(f"only {ok.sum()} of {n_draw} random scenes are valid; need {n_trials}")
    idx = np.nonzero(ok)[0][:n_trials]
    return pts[idx], int((~ok[: idx[-1] + 1]).sum())


def summarise(est: dict, truth: np.ndarray, crlb1: np.ndarray, std: float) -> dict:
    """RMSE (over trials with a finite estimate), median |error|, bias, divergence
    fraction, and the CRLB reference sqrt(mean σ²_CRLB) at this σ."""
    bound_var = (crlb1 * std) ** 2  # (M, 4)
    bound = np.sqrt(bound_var.mean(axis=0))
    out = {"crlb": bound.tolist()}
    nan4 = [float("nan")] * 4
    for name in ESTIMATORS:
        err = np.asarray(est[name]) - truth
        finite = np.all(np.isfinite(err), axis=1)
        ok = np.asarray(est[name + "_ok"], bool)
        with np.errstate(invalid="ignore"):
            far = np.any(np.abs(err) > DIVERGED_REL * np.abs(truth), axis=1)
        diverged = ~finite | ~ok | far
        e = err[finite]
        have = bool(finite.any())
        rmse = np.sqrt(np.mean(e**2, axis=0)) if have else np.full(4, np.nan)
        out[name] = {
            "rmse": rmse.tolist(),
            "median_abs_error": np.median(np.abs(e), axis=0).tolist() if have else nan4,
            "bias": np.mean(e, axis=0).tolist() if have else nan4,
            "rmse_not_diverged": np.sqrt(np.mean(err[~diverged] ** 2, axis=0)).tolist()
            if (~diverged).any() else nan4,
            # RMS of the error in units of each trial's own bound (1 = efficient).
            "normalised_rms": np.sqrt(np.mean(e**2 / bound_var[finite], axis=0)).tolist() if have else nan4,
            "ratio_to_crlb": (rmse / bound).tolist(),
            "divergence_fraction": float(diverged.mean()),
            "n_nonfinite": int((~finite).sum()),
            "n_not_successful": int((~ok).sum()),
        }
    return out


def _cached(path, compute):
    """The estimates of one (scene set, σ) cell: loaded when a previous run (even an
    interrupted one) finished it, else computed and written atomically."""
    if path is not None and path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}, True
    est = compute()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **est)
        os.replace(tmp, path)
    return est, False


def run(n_trials: int, noise_levels, scene_sets, seed: int, paper_gains: str, cache=None) -> dict:
    """``cache``: a directory keeping each finished (scene set, σ) cell, so that a run
    that is interrupted resumes where it stopped (cells depend only on the arguments)."""
    results = {"config": {
        "trials": n_trials, "noise_levels_px": list(noise_levels), "scene_sets": list(scene_sets),
        "seed": seed, "guess_observers": np.asarray(GUESS).tolist(), "paper_points": POINTS,
        "scenario": "780x582, fx fy u0 v0 = 710 700 390 290, eq 27 motion, 30 fps, 10 s; "
                    "pixel noise white Gaussian of std sigma on every coordinate of every frame; "
                    "gyro exact; no filter",
        "paper_observer_gains": "tuned: gains = 'tuned-diagonal' (Lambda = 1e5 diag(1/G_jj), K = 100 I)"
        if paper_gains == "tuned" else "defaults: gains = 'paper', the example gains (Lambda = diag(2e-8, 1e-3, 1e-3, "
                                       "2e-8, 1e-3, 1e-3), K = 20 I)",
        "recommended_observer_gains": "gains = 'recommended' (Lambda = 1.5*20*inv(G_hat), K = 20 I)",
        "observers_read_at": "last frame (t = 10 s)",
        "crlb_definition": "paper: sqrt(diag(CRLB)); random: sqrt(mean over scenes of diag(CRLB_scene))",
        "rmse_definition": "sqrt(mean over trials with a finite estimate of (estimate - truth)^2), "
                           "diverged trials included",
        "diverged_definition": f"non-finite estimate, solver failure, or any |error| > {DIVERGED_REL:g} x truth",
        "jax": jax.__version__, "platform": platform.platform(), "cpu_count": os.cpu_count(),
    }, "scenes": {}}
    key = jax.random.PRNGKey(seed)
    for s_idx, kind in enumerate(scene_sets):
        k_scene, k_noise = jax.random.split(jax.random.fold_in(key, s_idx))
        t0 = time.perf_counter()
        pts, n_rejected = scene_points(kind, k_scene, n_trials)
        crlb1 = np.asarray(crlb_std(pts))
        rec = {"n_scenes_rejected": n_rejected, "n_trials": int(pts.shape[0]), "levels": {},
               "crlb_std_at_1px_mean": crlb1.mean(axis=0).tolist(),
               "crlb_std_at_1px_rms": np.sqrt((crlb1**2).mean(axis=0)).tolist(),
               "crlb_std_at_1px_min": crlb1.min(axis=0).tolist(),
               "crlb_std_at_1px_max": crlb1.max(axis=0).tolist(), "timing_s": {}}
        rec["timing_s"]["scenes_and_crlb"] = time.perf_counter() - t0
        for l_idx, std in enumerate(noise_levels):
            keys = jax.random.split(jax.random.fold_in(k_noise, l_idx), pts.shape[0])
            sd = jnp.asarray(std, float)
            cell = None if cache is None else (
                cache / f"{kind}_trials{n_trials}_seed{seed}_{paper_gains}_sigma{std:g}.npz")
            t0 = time.perf_counter()
            fast, hit = _cached(cell and cell.with_name("fast_" + cell.name), lambda: jax.tree_util.tree_map(
                np.asarray, fast_estimates(pts, keys, sd, paper_gains)))
            t1 = time.perf_counter()
            slow, hit2 = _cached(cell and cell.with_name("batch_" + cell.name), lambda: jax.tree_util.tree_map(
                np.asarray, batch_estimates(pts, keys, sd)))
            t2 = time.perf_counter()
            est = {**fast, **slow}
            summary = summarise(est, fast["truth"], crlb1, std)
            summary["batch_steps_mean"] = float(np.mean(slow["batch_steps"]))
            summary["batch_steps_max"] = int(np.max(slow["batch_steps"]))
            summary["batch_noise_std_mean"] = float(np.mean(slow["batch_noise_std"]))
            rec["levels"][f"{std:g}"] = summary
            rec["timing_s"][f"{std:g}"] = {"linear_and_observers_vmap": t1 - t0, "batch_lax_map": t2 - t1}
            print(f"  [{kind}] σ = {std:g} px: {pts.shape[0]} trials, linear+observers {t1 - t0:.1f} s, "
                  f"batch {t2 - t1:.1f} s" + (" (from the cache)" if hit and hit2 else ""), flush=True)
        results["scenes"][kind] = rec
    return results


def _row(label, values, fmt="{:11.4g}", extra=""):
    return f"{label}" + "".join(fmt.format(v) for v in values) + extra


def print_table(results: dict) -> bool | None:
    """Print the tables and the 1.25x check; returns whether it passed (None when
    the paper scene at σ = 0.316 px was not run)."""
    names = cj.INTRINSIC_NAMES
    cfg = results["config"]
    print("\nDefinitions: RMSE over trials with a finite estimate (diverged trials included); "
          f"diverged = {cfg['diverged_definition']}; CRLB = {cfg['crlb_definition']}.")
    print(f"Paper observer gains: {cfg['paper_observer_gains']}.")
    verdict = None
    for kind, rec in results["scenes"].items():
        ref = "sqrt(mean CRLB variance) over the scenes" if kind == "random" else "sqrt(diag CRLB)"
        print(f"\n=== {kind} scene{'s' if kind == 'random' else ''}: RMSE in px over {rec['n_trials']} "
              f"trials per level (CRLB row: {ref}) ===")
        head = f"{'σ px':>6} {'estimator':<22}" + "".join(f"{n:>11}" for n in names) + "   diverged"
        print(head)
        print("-" * len(head))
        for lev, s in rec["levels"].items():
            print(_row(f"{lev:>6} {'CRLB':<22}", s["crlb"]))
            for name in ESTIMATORS:
                r = s[name]
                print(_row(f"{'':>6} {name:<22}", r["rmse"],
                           extra=f"   {100 * r['divergence_fraction']:5.1f} %"))
        print(f"\n[{kind}] median |error| in px (robust to the observers' diverged trials):")
        for lev, s in rec["levels"].items():
            for i, name in enumerate(ESTIMATORS):
                print(_row(f"{lev if i == 0 else '':>6} {name:<22}", s[name]["median_abs_error"]))
        print(f"\n[{kind}] batch LS RMSE / CRLB (issue 3 check: < {TARGET_RATIO} at σ = {CHECK_LEVEL} px, "
              "paper scene):")
        for lev, s in rec["levels"].items():
            ratio = s["batch"]["ratio_to_crlb"]
            ok = bool(np.all(np.isfinite(ratio)) and max(ratio) < TARGET_RATIO)
            tag = ""
            if lev == CHECK_LEVEL and kind == "paper":
                verdict = ok
                tag = "   <- CHECK: " + ("PASS" if ok else "FAIL")
            print(f"  σ = {lev:>5} px: " + "  ".join(f"{n} {v:.3f}" for n, v in zip(names, ratio)) + tag)
    if verdict is not None:
        rec = results["scenes"]["paper"]
        ratio = rec["levels"][CHECK_LEVEL]["batch"]["ratio_to_crlb"]
        print(f"\nCHECK batch LS RMSE <= {TARGET_RATIO} x CRLB at σ = {CHECK_LEVEL} px, paper scene, "
              f"{rec['n_trials']} trials: " + ", ".join(f"{n} {v:.3f}" for n, v in zip(names, ratio))
              + f" -> {'PASS' if verdict else 'FAIL'}")
    return verdict


def write_csv(results: dict, path: str) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scenes", "sigma_px", "estimator", "intrinsic", "rmse_px", "median_abs_error_px", "bias_px",
                    "rmse_not_diverged_px", "crlb_px", "ratio_to_crlb", "divergence_fraction", "trials"])
        for kind, rec in results["scenes"].items():
            for lev, s in rec["levels"].items():
                for name in ESTIMATORS:
                    r = s[name]
                    for i, n in enumerate(cj.INTRINSIC_NAMES):
                        w.writerow([kind, lev, name, n, f"{r['rmse'][i]:.6g}", f"{r['median_abs_error'][i]:.6g}",
                                    f"{r['bias'][i]:.6g}", f"{r['rmse_not_diverged'][i]:.6g}",
                                    f"{s['crlb'][i]:.6g}", f"{r['ratio_to_crlb'][i]:.6g}",
                                    f"{r['divergence_fraction']:.4f}", rec["n_trials"]])


def plot(results: dict, path: str, stat: str = "rmse") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(results["scenes"])
    fig, axes = plt.subplots(len(kinds), 4, figsize=(16, 3.8 * len(kinds) + 1.3), squeeze=False)
    ylab = {"rmse": "RMSE (px)", "median_abs_error": "median |error| (px)"}[stat]
    for row, kind in enumerate(kinds):
        rec = results["scenes"][kind]
        levels = list(rec["levels"])
        sig = np.array([float(v) for v in levels])
        for col, name in enumerate(cj.INTRINSIC_NAMES):
            ax = axes[row, col]
            bound = np.array([rec["levels"][lv]["crlb"][col] for lv in levels])
            fine = np.geomspace(sig.min() / 1.3, sig.max() * 1.3, 50)
            # The bound is exactly proportional to σ (Fisher information ∝ 1/σ²).
            ax.plot(fine, np.mean(bound / sig) * fine, "-", color="0.35", lw=4, alpha=0.55,
                    label="CRLB" + (" (random: √ of mean variance)" if "random" in kinds else ""),
                    zorder=1)
            for est in ESTIMATORS:
                y = np.array([rec["levels"][lv][est][stat][col] for lv in levels])
                ax.plot(sig, y, ls="--", lw=1.3, ms=6, label=LABELS[est], **STYLE[est], zorder=2)
                div = [rec["levels"][lv][est]["divergence_fraction"] for lv in levels]
                for x, v, d in zip(sig, y, div):
                    if d > 0 and np.isfinite(v):  # share of diverged trials beside the marker
                        ax.annotate(f"{100 * d:.0f}%" if d >= 0.01 else "<1%", (x, v), xytext=(5, 3), textcoords="offset points",
                                    fontsize=7.5, color=STYLE[est]["color"])
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xticks(sig)
            ax.set_xticklabels([f"{v:g}" for v in sig])
            ax.minorticks_off()
            ax.grid(True, which="major", alpha=0.3)
            ax.set_title(f"{name}, {'paper scene' if kind == 'paper' else 'random scenes'}", fontsize=11)
            if row == len(kinds) - 1:
                ax.set_xlabel("pixel-noise std σ (px)")
            if col == 0:
                ax.set_ylabel(f"{ylab}, {rec['n_trials']} trials")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.018), ncol=3, fontsize=10, frameon=False)
    other = "compare_estimators_median.png (median |error|)" if stat == "rmse" else "compare_estimators.png (RMSE)"
    fig.text(0.5, 0.005, "n% beside a marker: share of diverged trials (non-finite, solver failure or an intrinsic "
             f"off by > {100 * DIVERGED_REL:.0f} % of truth), included in the statistic; see also {other}"
             + ("" if stat == "rmse" else "; an efficient unbiased estimator has median |error| = 0.674 x CRLB"),
             ha="center", fontsize=9, color="0.3")
    what = "RMSE" if stat == "rmse" else "Median |error|"
    fig.suptitle(f"{what} of the intrinsics against pixel noise: 780×582 camera (fx, fy, u0, v0 = 710, 700, 390, "
                 "290), eq 27 motion, 10 s at 30 fps, 4 points; observers from eq 28, read at 10 s", fontsize=12)
    fig.tight_layout(rect=(0, 0.09, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="noise draws (and random scenes) per level (default 200)")
    ap.add_argument("--quick", action="store_true", help="40 trials per level (a smoke run; overrides --trials)")
    ap.add_argument("--scenes", nargs="+", choices=("paper", "random"), default=["paper", "random"])
    ap.add_argument("--noise", nargs="+", type=float, default=list(NOISE_LEVELS), help="σ levels in px")
    ap.add_argument("--paper-gains", choices=("tuned", "defaults"), default="tuned",
                    help="diagonal gains of the paper's observer (module docstring)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(OUT_DIR, "compare_estimators"),
                    help="output path without extension (.json, .csv, .png, _median.png are written)")
    ap.add_argument("--from-json", metavar="JSON", help="re-print and re-plot a saved run instead of running")
    ap.add_argument("--cache", default=os.path.join(HERE, "..", "runs", "compare_estimators"),
                    help="directory of finished cells: an interrupted run resumes from it ('' = none; clear it after changing the code)")
    args = ap.parse_args(argv)
    n_trials = 40 if args.quick else args.trials
    if n_trials < 2:
        ap.error("--trials must be at least 2")
    if args.from_json:
        with open(args.from_json) as fh:
            results = json.load(fh)
    else:
        t0 = time.perf_counter()
        cache = pathlib.Path(args.cache) if args.cache else None
        results = run(n_trials, args.noise, args.scenes, args.seed, args.paper_gains, cache)
        results["config"]["wall_time_s"] = time.perf_counter() - t0
    verdict = print_table(results)
    results["check_batch_within_1.25_crlb_at_0.316_paper"] = verdict
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out + ".json", "w") as fh:
        json.dump(results, fh, indent=1, allow_nan=True)
    write_csv(results, args.out + ".csv")
    plot(results, args.out + ".png")
    plot(results, args.out + "_median.png", stat="median_abs_error")
    print(f"\nwall time {results['config']['wall_time_s']:.0f} s; wrote {args.out}.json, .csv, .png, _median.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
