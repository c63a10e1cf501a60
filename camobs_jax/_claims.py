"""Section 4 of the paper as configs, and its claims stated as measured numbers.

The three experiments are run configs (the same as ``examples/experiment{1,2,3}.toml``),
so they go through the one pipeline (``_run.run_config``) with any estimator. The
estimators the figures compare are named presets of the ``[observer]`` table. The
paper gives no gains: no preset is "the paper's" gains.

"Converged"/"stable" means: every intrinsic within 1 % of truth from then on.
"Output error converged" means: the RMS of y - ŷ (against the noise-free y, over
every output and a 0.5 s window) stays within twice the measured noise std of y
(floor 0.05 px) from then on, judged on a run that starts with a real output error
(ŷ(0) = y(0) ± ``START_OFFSET`` px, ``start_offset``), so that the check can fail; a
window, not each sample, so that the noise alone does not fail it. A time that never
comes is reported as never."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _paper
from ._config import RunConfig, parse_config
from ._errors import CamobsInputError, did_you_mean
from ._regressor import output_from_pixels

BAND = 0.01            # "converged": within 1 %
OUTPUT_SIGMAS = 2.0    # output band: this many noise stds of y ...
OUTPUT_WINDOW = 15     # frames (0.5 s) of the windowed RMS
OUTPUT_FLOOR = 0.05    # ... and at least this (px)
START_OFFSET = 5.0     # px: the initial output error of the output-claim runs
# The EKF is told experiment 1's noise: σ = √0.1 px on the coordinates that carry it
# and this on the noise-free ones, its own model error (the gyro interpolation, the
# 5 Hz filter's lag on a nonlinear motion): with σ = 1e-4 px on every coordinate the
# EKF's deterministic error was ~2e-3 px, and a floor of 0.001 px made its reported
# std 3-10x too small over 200 runs (0.01 px: 1.05-3x too large).
NOISE_FREE_FLOOR = 0.01  # px
# ... and experiment 3's ramp as a random walk on the intrinsics (the EKF has no
# ramp model). Over 7-10 s a walk of 1 px/√s left fy 3.0 % off, 3 px/√s 1.26 %, and
# 10 px/√s 0.79 % but 3.6 % before the ramp: 3, half the ramp's 6 px/s, is not tuned further.
RAMP_WALK = 3.0          # px/√s

_GUESS = dict(zip(("fx", "fy", "u0", "v0"), _paper.GUESS))

# The number each claim's value is judged against (it holds if value <= limit; None: if
# the time comes at all; E3-settle also needs the error below its value at 10 s).
LIMITS = {"E1-output": 1.0, "E1-accurate": 100 * BAND, "E1-converge": None, "E2-start": 3.0, "E2-recover": 2.0,
          "E2-accurate": 100 * BAND, "E2-output": 3.0, "E3-track": 100 * BAND, "E3-settle": 100 * BAND}

# Named [observer] tables the figures and experiments can be told to draw.
ESTIMATOR_PRESETS = {
    "diagonal": ({"kind": "fang2011", "gains": "tuned-diagonal"},
                 "paper's observer, diagonal Λ = 1e5·diag(1/Ĝⱼⱼ), K = 100 (tuned here)"),
    "gramian": ({"kind": "fang2011", "gains": "gramian"},
                "paper's observer, full Λ = 1.5·20·Ĝ⁻¹, K = 20 (Gramian design, here)"),
    "example": ({"kind": "fang2011", "gains": "example"},
                "paper's observer, weak example diagonal gains (not the paper's: it gives none)"),
    "filtered-ls": ({"kind": "filtered-ls"}, "filtered least squares (beyond the paper)"),
    "ekf": ({"kind": "ekf"}, "EKF on the un-differenced eq 11, σ_p = 0.316 px (exp. 1: its noise pattern; "
                             "exp. 3: a 3 px/√s walk; beyond the paper)"),
}
DEFAULT_ESTIMATORS = ("diagonal", "gramian", "ekf")
# Old preset names, refused with the new one ("recommended" is the EKF's word now).
_RENAMED = {"recommended": "gramian"}


def check_estimator(name: str, where: str = "estimator") -> None:
    """Refuse ``name`` unless it is a preset, with a did-you-mean (the new name of an old one)."""
    if name in ESTIMATOR_PRESETS:
        return
    hint = (f" (did you mean {_RENAMED[name]!r}? {name!r} is its old name)" if name in _RENAMED
            else did_you_mean(name, ESTIMATOR_PRESETS))
    raise CamobsInputError(f"{where}: unknown estimator {name!r}{hint} (choose from: {', '.join(ESTIMATOR_PRESETS)})")


def experiment_doc(number: int) -> dict:
    """The config of experiment 1 (paper noise + 5 Hz filter), 2 (one-frame 3 px noise
    at 6 s) or 3 (the eq 29 ramp from 6 s to 10 s, run to 14 s), noise seed 0."""
    doc = {
        "camera": dict(zip(("fx", "fy", "u0", "v0"), _paper.INTRINSICS), width=_paper.IMAGE_SIZE[0],
                       height=_paper.IMAGE_SIZE[1]),
        "motion": {"profile": "paper", "duration": _paper.DURATION, "fps": _paper.FPS},
        "scene": {"points": [list(p) for p in _paper.POINTS]},
        "observer": {"initial": dict(_GUESS)},
    }
    if number == 1:
        doc["noise"] = {"kind": "paper", "variance": _paper.EXP1_VARIANCE, "filter_hz": _paper.EXP1_FILTER_HZ}
    elif number == 2:
        doc["noise"] = {"kind": "step", "std": _paper.EXP2_STD, "time": _paper.EXP2_TIME}
    elif number == 3:
        doc["noise"] = {"kind": "off"}
        doc["camera"]["ramp"] = {"start": _paper.RAMP_START, "stop": _paper.RAMP_STOP, "rate": _paper.RAMP_RATE}
        doc["motion"]["duration"] = _paper.EXP3_DURATION
    else:
        raise CamobsInputError(f"the paper has experiments 1, 2 and 3, not {number}")
    return doc


def with_estimator(doc: dict, name: str, *, start_offset: float = 0.0) -> RunConfig:
    """``doc`` with the ``[observer]`` table of preset ``name`` (the initial guess kept)."""
    check_estimator(name)
    table = dict(ESTIMATOR_PRESETS[name][0], initial=doc.get("observer", {}).get("initial", dict(_GUESS)))
    if table["kind"] == "ekf":
        table.update(ekf_model_keys(doc))
    if start_offset:
        table["start_offset"] = start_offset
    return parse_config(dict(doc, observer=table))


def ekf_model_keys(doc: dict) -> dict:
    """What the EKF's ``[observer]`` table is told of ``doc``'s experiment: for experiment
    1's noise pattern (``kind = "paper"``), σ per track and axis (``NOISE_FREE_FLOOR``
    where it has none); for a ramp of the intrinsics (experiment 3), a random walk of
    ``RAMP_WALK``. Otherwise nothing (σ_p = 0.316 px on every coordinate, constant intrinsics)."""
    from ._measurements import PaperGlobalNoise  # here, so that `camobs-jax --help` stays light

    out = {}
    noise = doc.get("noise", {})
    if noise.get("kind") == "paper":
        on = np.asarray(PaperGlobalNoise.pattern(len(doc["scene"]["points"])))
        std = np.sqrt(noise.get("variance", _paper.EXP1_VARIANCE))
        out["pixel_std_per_track"] = np.where(on, std, NOISE_FREE_FLOOR).tolist()
    if "ramp" in doc.get("camera", {}):
        out["intrinsics_walk"] = [RAMP_WALK] * 4
    return out


def label(name: str) -> str:
    return f"{name}: {ESTIMATOR_PRESETS[name][1]}"


def _window_max(ts, rel, t0, t1):
    sel = (ts >= t0) & (ts <= t1)
    return float(np.max(rel[sel]))


def _settled(ts, within, t_end=np.inf) -> float:
    """First time from which ``within`` holds up to ``t_end`` (exclusive); inf (never)
    when it does not hold before then, or only at the last frame before it."""
    from ._metrics import settle_time  # here, so that `camobs-jax --help` stays light

    sel = ts < t_end
    return float(settle_time(jnp.asarray(ts[sel]), jnp.asarray(within[sel])))


def output_errors(res) -> tuple[np.ndarray, float]:
    """y - ŷ against the noise-free y, and the noise std of the measured y (RMS of
    measured minus noise-free y over every frame)."""
    y_true = np.asarray(jax.vmap(output_from_pixels)(res.truth.pixels))
    y_meas = np.asarray(jax.vmap(output_from_pixels)(res.measurements.pixels))
    err = y_true - np.asarray(res.solution.state[:, :-6])
    return err, float(np.sqrt(np.mean((y_meas - y_true) ** 2)))


def windowed_rms(err, frames: int = OUTPUT_WINDOW) -> np.ndarray:
    """RMS of ``err`` (T, M) over all M and frames k .. k + frames - 1 (fewer at the end)."""
    sq = np.concatenate([[0.0], np.cumsum(np.mean(err**2, axis=1))])
    k = np.arange(err.shape[0])
    end = np.minimum(k + frames, err.shape[0])
    return np.sqrt((sq[end] - sq[k]) / (end - k))


def output_band(noise_std: float) -> float:
    return max(OUTPUT_SIGMAS * noise_std, OUTPUT_FLOOR)


def measure_claims(runs: dict, names, output_runs: dict) -> list[dict]:
    """``runs[(experiment, name)]`` = a ``RunResult``, ``output_runs`` the same runs
    started with an output error (experiments 1 and 2) -> one record per claim and
    estimator."""
    from ._metrics import relative_error

    claims = []

    def add(cid, fig, text, est, metric, value, holds, unit=""):
        claims.append(dict(id=cid, figure=fig, claim=text, estimator=est, metric=metric,
                           value=None if not np.isfinite(value) else float(value), unit=unit,
                           holds=bool(holds), limit=LIMITS[cid]))

    for g in names:
        res = output_runs[(1, g)]
        ts = np.asarray(res.truth.ts)
        err, noise = output_errors(res)
        band = output_band(noise)
        t_out = _settled(ts, windowed_rms(err) <= band)
        add("E1-output", "fig3", "Exp. 1: the output (first 2N-2 state) errors converge to 0 within 1 s",
            g, f"from ŷ(0) = y(0) ± {START_OFFSET:g} px: time after which the 0.5 s RMS of y - ŷ stays <= "
               f"2σ_y = {band:.2f} px (σ_y = {noise:.3f} px, measured)", t_out, t_out <= 1.0, "s")
        res = runs[(1, g)]
        truth, sol = res.truth, res.solution
        ts = np.asarray(truth.ts)
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        late = _window_max(ts, rel, 8.0, 10.0)
        add("E1-accurate", "fig4", "Exp. 1: the intrinsics are estimated accurately despite the noise",
            g, "max relative error of fx, fy, u0, v0 over 8-10 s (holds if <= 1 %)", 100 * late, late <= BAND, "%")
        tconv = _settled(ts, np.all(rel <= BAND, -1))
        add("E1-converge", "fig4", "Exp. 1 (implied): the intrinsic estimates converge",
            g, "time after which every intrinsic stays within 1 %", tconv, np.isfinite(tconv), "s")

        res = runs[(2, g)]
        truth, sol = res.truth, res.solution
        ts = np.asarray(truth.ts)
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        within = np.all(rel <= BAND, -1)
        t_pre = _settled(ts, within, _paper.EXP2_TIME)
        add("E2-start", "fig6", "Exp. 2: the observer is stable within 3 s of the start",
            g, "time from which every intrinsic stays within 1 % until the 6 s disturbance", t_pre,
            t_pre <= 3.0, "s")
        after = ts >= _paper.EXP2_TIME
        t_post = _settled(ts[after], within[after]) - _paper.EXP2_TIME
        add("E2-recover", "fig6", "Exp. 2: after the disturbance at 6 s it is stable again within 2 s",
            g, "time after 6 s from which every intrinsic stays within 1 % to the end", t_post,
            t_post <= 2.0, "s")
        late = _window_max(ts, rel, 8.0, 10.0)
        add("E2-accurate", "fig6", "Exp. 2: the estimates after recovery are still accurate",
            g, "max relative error over 8-10 s (holds if <= 1 %)", 100 * late, late <= BAND, "%")
        res = output_runs[(2, g)]
        err, _ = output_errors(res)
        band = output_band(0.0)   # no noise before the disturbance
        t_out = _settled(np.asarray(res.truth.ts), windowed_rms(err) <= band, _paper.EXP2_TIME - 0.5)
        add("E2-output", "fig5", "Exp. 2: the output errors settle within 3 s of the start",
            g, f"from ŷ(0) = y(0) ± {START_OFFSET:g} px: time from which the 0.5 s RMS of y - ŷ stays <= "
               f"{band:.2f} px (noise-free before 6 s) until 6 s", t_out, t_out <= 3.0, "s")

        res = runs[(3, g)]
        truth, sol = res.truth, res.solution
        ts = np.asarray(truth.ts)
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        during = _window_max(ts, rel, 7.0, 10.0)
        add("E3-track", "fig8", "Exp. 3: the observer tracks the ramp of eq 29 quickly and accurately",
            g, "max relative error over 7-10 s, during the ramp (holds if <= 1 %)", 100 * during,
            during <= BAND, "%")
        after = _window_max(ts, rel, 12.0, 14.0)
        at_end = float(np.max(rel[np.argmin(np.abs(ts - _paper.RAMP_STOP))]))
        add("E3-settle", "fig8", "Exp. 3: after the change ends the steady error tends to zero",
            g, "max relative error over 12-14 s (holds if <= 1 % and below its value at 10 s)",
            100 * after, (after <= BAND) and (after < at_end), "%")
    return claims


def differenced_bound() -> dict:
    """The Cramér-Rao bound on the paper scene over 10 s at σ = 0.316 px white on every
    coordinate, for all the pixels and for the differences y = p_i - p_1 only."""
    from ._crlb import crlb
    from ._simulate import paper_scenario

    sigma = float(np.sqrt(_paper.EXP1_VARIANCE))
    sc = paper_scenario()
    full, diff = crlb(sc, sigma), crlb(sc, sigma, model="differences")
    def finite(v):   # None: not identifiable (JSON has no infinity)
        return [float(x) if np.isfinite(x) else None for x in np.asarray(v)]

    return {"sigma": sigma, "full_std": finite(full.std), "differences_std": finite(diff.std),
            "truth": list(_paper.INTRINSICS)}


def _bound_line(bound: dict) -> str:
    d, f, k = bound["differences_std"], bound["full_std"], bound["truth"]
    pp = "u0, v0 cannot be identified from the differences at all" if None in d[2:] else \
        f"u0, v0 >= {d[2]:.1f}, {d[3]:.1f} px"
    return (f"**What the differences allow.** On the paper scene over 10 s with σ = {bound['sigma']:.3f} px on every "
            f"coordinate, an unbiased estimator that sees only y = p_i - p_1 and the gyro has std >= {d[0]:.1f} px on fx "
            f"and {d[1]:.1f} px on fy ({100 * d[0] / k[0]:.1f} %, {100 * d[1] / k[1]:.1f} %), and {pp}; with all the "
            f"pixels the bound is {f[0]:.2f}, {f[1]:.2f}, {f[2]:.2f}, {f[3]:.2f} px. So experiment 1's claim (accurate "
            "intrinsics under this noise) cannot hold for the paper's observer, or for any estimator that uses only "
            "the differences, whatever its gains.")


def claims_markdown(claims: list[dict], names, finals: dict, bound: dict | None = None) -> str:
    lines = [
        "# Section 4 claims, measured",
        "",
        "Generated by `camobs-jax figures`; do not edit. Definitions: *converged/stable* = every intrinsic "
        f"within {100 * BAND:.0f} % of truth from then on; output errors *converged* = the RMS of y - ŷ "
        f"(against the noise-free y, over all outputs and {OUTPUT_WINDOW} frames) within {OUTPUT_SIGMAS:g}× the "
        f"measured noise std of y (at least {OUTPUT_FLOOR} px) from then on, on runs started with an output error of ±{START_OFFSET:g} px "
        "(`start_offset`; the paper starts ŷ(0) from the measured pixels, where the check could not fail). "
        "*never* = the time never comes. The scene is the 4 explicit points of "
        "`examples/paper_noise_off.toml`; the initial guess is eq 28. **The paper gives no gains**: every "
        "gain set below was chosen here.",
        "",
        "Estimators (Ĝ = the regressor Gramian predicted from the first frame, the gyro and the initial guess):",
        "",
    ]
    lines += [f"- **{label(n)}**" for n in names]
    if bound is not None:
        lines += ["", _bound_line(bound)]
    lines += ["", "| claim | fig | estimator | measured | value | holds |", "|---|---|---|---|---|---|"]
    for c in claims:
        v = "never" if c["value"] is None else f"{c['value']:.3g} {c['unit']}"
        cells = [str(x).replace("|", "\\|") for x in (c["claim"], c["figure"], c["estimator"], c["metric"], v)]
        lines.append("| " + " | ".join(cells) + " | "
                     f"{'yes' if c['holds'] else '**no**'} |")
    held = sum(c["holds"] for c in claims)
    lines += ["", "Notes on the figures:", "",
              "- Fig. 8, the paper's observer: the spikes at 6 s and 10 s are the kinks of eq 29 (k̇ jumps "
              "between 0 and 6 px/s): y gains a velocity ∂y/∂k·k̇ that no constant θ explains, and Λ Wᵀ e "
              "throws θ̂. The spike near 7.85 s is where both rates of eq 27 vanish at once (0.8t = 2π and "
              "1.6t = 4π at t = 7.854 s): W, linear in ω, is zero, so θ̂ cannot move while e keeps growing "
              "from the ramp, and the stored error is projected into θ̂ as the camera moves again.",
              "- The EKF is told what each experiment's data are: in experiment 1, which coordinates carry "
              f"the noise (σ = √0.1 px there, {NOISE_FREE_FLOOR:g} px on the noise-free ones, so they carry "
              "most of the information); in experiment 3, that the intrinsics move (a random walk of "
              f"{RAMP_WALK:g} px/√s each, its pixels moving with them). It has no ramp model: during the ramp "
              "it lags, and the walk costs accuracy before and after it.",
              "- The EKF's first second is relinearised: a second pass linearises the prediction up to 1 s "
              "about the first pass's intrinsics at 1 s; the curves before 1 s are the first pass."]
    lines += ["", f"{held} of {len(claims)} claim checks hold.", "",
              "Final estimates (fx, fy, u0, v0 at the last frame):", ""]
    for key, val in finals.items():
        lines.append(f"- {key}: {val}")
    return "\n".join(lines) + "\n"


# --- the paper observer with tuned gains (experiments/tuned_paper_gains.py) ---

TUNED_FILE = "experiments/tuned_paper_gains.json"
TUNED_COMMAND = ".venv/bin/python experiments/tuned_paper_gains.py"
TUNED_FORMS = {"tuned_diagonal": "diagonal Λ", "tuned_full": "full Λ"}   # the claim record's keys


def observer_run(number: int, observer: dict, *, start_offset: float = 0.0, keys=None, doc: dict | None = None):
    """Experiment ``number`` (or the config ``doc``) run with the ``[observer]`` table
    ``observer`` (eq 28's guess unless it gives ``initial``); ``keys`` = (scene, noise)
    keys, default the config's."""
    from ._run import run_config

    doc = experiment_doc(number) if doc is None else doc
    table = dict(observer)
    table.setdefault("initial", doc["observer"]["initial"])
    if start_offset:
        table["start_offset"] = start_offset
    return run_config(parse_config(dict(doc, observer=table)), keys=keys)


def observer_claims(observers: dict, name: str, *, keys=None, docs: dict | None = None) -> tuple[list[dict], dict]:
    """The section-4 claim checks of :func:`measure_claims` for ``observers[n]``, the
    ``[observer]`` table of experiment n (1, 2, 3), named ``name``; and the runs.
    ``docs[n]`` replaces experiment n's config (e.g. experiment 1 without its noise)."""
    docs = docs or {}
    runs = {(n, name): observer_run(n, observers[n], keys=keys, doc=docs.get(n)) for n in (1, 2, 3)}
    output_runs = {(n, name): observer_run(n, observers[n], start_offset=START_OFFSET, keys=keys, doc=docs.get(n))
                   for n in (1, 2)}
    return measure_claims(runs, [name], output_runs), runs


def shortfall(claim: dict) -> str:
    """``met``, ``never`` or by how much the value misses the claim's limit."""
    if claim["holds"]:
        return "met"
    if claim["value"] is None:
        return "never"
    limit = claim.get("limit")
    if limit is None or claim["value"] <= limit:   # E3-settle: under 1 % but not below its value at 10 s
        return "not below its value at 10 s" if claim["id"] == "E3-settle" else "no"
    return f"misses by {claim['value'] - limit:.3g} {claim['unit']}".rstrip()


def check_tuned(data, where: str = TUNED_FILE) -> dict:
    """``data`` (the tuned-gains JSON) with every field the section reads, else an error
    naming the file and the field."""
    def need(obj, key, path=""):
        if not isinstance(obj, dict) or key not in obj:
            raise CamobsInputError(f"{where}: missing field {path}{key} (rerun {TUNED_COMMAND})")
        return obj[key]

    for key in ("file", "command"):
        need(need(data, "produced_by"), key, "produced_by.")
    need(data, "objective")
    for n in ("1", "2", "3"):
        for form in ("diagonal", "full"):
            for key in ("observer", "objective"):
                need(need(need(need(data, "experiments"), n, "experiments."), form, f"experiments.{n}."), key,
                     f"experiments.{n}.{form}.")
    claims = need(data, "claims")
    if not isinstance(claims, list):
        raise CamobsInputError(f"{where}: claims must be a list")
    for i, c in enumerate(claims):
        at = f"claims[{c.get('id', i) if isinstance(c, dict) else i}]."
        for key in ("id", "claim", "metric", "unit", "limit", "present"):
            need(c, key, at)
        for form in TUNED_FORMS:
            for key in ("value", "holds"):
                need(need(c, form, at), key, f"{at}{form}.")
    return data


def _value(rec: dict, unit: str) -> str:
    v = "never" if rec["value"] is None else f"{rec['value']:.3g} {unit}".rstrip()
    return v if rec["holds"] else f"**{v}**"


def _verdict(c: dict) -> str:
    met = [TUNED_FORMS[f] for f in TUNED_FORMS if c[f]["holds"]]
    if met:
        return "met" + ("" if len(met) == len(TUNED_FORMS) else f" ({', '.join(met)} only)")
    best = min(TUNED_FORMS, key=lambda f: np.inf if c[f]["value"] is None else c[f]["value"])
    return f"{shortfall(dict(c, **c[best]))} (best: {TUNED_FORMS[best]})"


def _gains_line(n, exp: dict) -> str:
    parts = []
    for form in ("diagonal", "full"):
        e = exp[form]
        obs = e["observer"]
        lam = np.asarray(obs.get("lambda_matrix", np.diag(obs.get("k_param", [np.nan] * 6))), float)
        k = np.asarray(obs.get("k_output", [obs.get("k", np.nan)]), float)
        text = (f"{form} Λ: objective {e.get('objective_start', float('nan')):.3g} → {e['objective']:.3g}; "
                f"K = diag({', '.join(f'{x:.3g}' for x in k)}) 1/s; ")
        if form == "diagonal":
            text += f"Λ = diag({', '.join(f'{x:.3g}' for x in np.diag(lam))})"
        else:
            text += (f"Λ's eigenvalues {', '.join(f'{x:.3g}' for x in np.linalg.eigvalsh(lam))} "
                     f"(its diagonal {', '.join(f'{x:.3g}' for x in np.diag(lam))})")
        parts.append(text)
    return f"- Experiment {n}: " + "; ".join(parts) + "."


def tuned_markdown(data: dict, rerun: dict | None = None, where: str = TUNED_FILE) -> str:
    """CLAIMS.md's section "The paper observer with tuned gains", from the tuned-gains
    JSON (checked by :func:`check_tuned`). ``rerun[(id, form)]`` = the value the figures
    job measured again with the same gains: the section says whether the file still holds."""
    check_tuned(data, where)
    prod = data["produced_by"]
    lines = ["## The paper observer with tuned gains", "",
             f"Read from `{prod['file'].replace('.py', '.json')}`, written by `{prod['command']}`; "
             "`camobs-jax figures` reads it and "
             "does not retune. The gains keep the paper's form (eqs 16-18): K = diag(k_1..k_{2N-2}) > 0 and "
             "Λ symmetric positive definite, diagonal (the paper's Λ = diag(k_{2N-1}..k_{2N+4})) or full "
             "(Lemma 1), tuned for each experiment on its own data. " + data["objective"], ""]
    held = any("held_out" in c for c in data["claims"])
    head = ["claim", "limit", "present: diagonal", "present: gramian", "tuned diagonal Λ", "tuned full Λ",
            "tuned"]
    if held:
        head.insert(6, "held-out draws met (diagonal / full Λ)")
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in data["claims"]:
        limit = "a finite time" if c["limit"] is None else f"<= {c['limit']:g} {c['unit']}".rstrip()
        cells = [c["claim"], limit] + [_value(c["present"][p], c["unit"]) if p in c["present"] else "-"
                                       for p in ("diagonal", "gramian")]
        cells += [_value(c[f], c["unit"]) for f in TUNED_FORMS]
        if held:
            h = c.get("held_out")
            cells.append("-" if not h else " / ".join(f"{h[f]['met']} of {h[f]['of']}" for f in TUNED_FORMS))
        cells.append(_verdict(c))
        lines.append("| " + " | ".join(str(x).replace("|", "\\|") for x in cells) + " |")
    met = {f: sum(c[f]["holds"] for c in data["claims"]) for f in TUNED_FORMS}
    lines += ["", f"Tuned diagonal Λ meets {met['tuned_diagonal']} and tuned full Λ {met['tuned_full']} of "
                  f"{len(data['claims'])} claims (the present diagonal gains: "
                  f"{sum(c['present'].get('diagonal', {}).get('holds', False) for c in data['claims'])}).", "",
              "The tuned gains (each experiment its own):", ""]
    lines += [_gains_line(n, exp) for n, exp in sorted(data["experiments"].items())]
    wins = {n: exp.get("windows") for n, exp in sorted(data["experiments"].items()) if exp.get("windows")}
    if wins:
        first = ", ".join(f"experiment {n} before {min(a for a, _ in w):g} s" for n, w in wins.items())
        lines += ["", "Only the objective's windows weigh: the tuned gains are not asked to be right before them "
                      f"({first}: Figs 4, 6 and 8 show, dashed, what they do there), and the output "
                      "claims (E1-output, E2-output) are checked, not tuned for."]
    if data.get("noise_cost"):
        lines += ["", f"**What experiment 1's noise costs.** {data['noise_cost']}"]
    if data.get("notes"):
        lines += [""] + [f"- {x}" for x in data["notes"]]
    if rerun is not None:
        off = []
        for c in data["claims"]:
            for f in TUNED_FORMS:
                if (c["id"], f) not in rerun:
                    continue
                a, b = c[f]["value"], rerun[(c["id"], f)]
                if (a is None) != (b is None) or (a is not None and not np.isclose(a, b, rtol=1e-6, atol=1e-9)):
                    off.append(f"{c['id']} {TUNED_FORMS[f]}: file {a}, now {b}")
        lines += ["", "The figures job reran these gains (dashed in Figs 4, 6 and 8): "
                  + ("every value agrees with the file." if not off else
                     f"**the file is stale** ({'; '.join(off)}): rerun `{prod['command']}`.")]
    return "\n".join(lines) + "\n"
