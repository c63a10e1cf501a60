"""Section 4 of the paper as configs, and its claims stated as measured numbers.

The three experiments are run configs (the same as ``examples/experiment{1,2,3}.toml``),
so they go through the one pipeline (``_run.run_config``) with any estimator. The
estimators the figures compare are named presets of the ``[observer]`` table.

"Converged"/"stable" means: every intrinsic within 1 % of truth from then on.
"Output error converged" means: every |y - ŷ| (against the noise-free y) <= 1 px
from then on (≈ 3σ of the experiment-1 noise)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _paper
from ._config import RunConfig, parse_config
from ._errors import CamobsInputError
from ._metrics import relative_error, settle_time
from ._regressor import output_from_pixels

BAND = 0.01            # "converged": within 1 %
OUTPUT_BAND = 1.0      # px

_GUESS = dict(zip(("fx", "fy", "u0", "v0"), _paper.GUESS))

# Named [observer] tables the figures and experiments can be told to draw.
ESTIMATOR_PRESETS = {
    "diagonal": ({"kind": "fang2011", "gains": "tuned-diagonal"},
                 "paper's observer, diagonal Λ = 1e5·diag(1/Ĝⱼⱼ), K = 100"),
    "recommended": ({"kind": "fang2011", "gains": "recommended"},
                    "paper's observer, full Λ = 1.5·20·Ĝ⁻¹, K = 20"),
    "example": ({"kind": "fang2011", "gains": "paper"},
                "paper's observer, example diagonal gains (not the paper's; weak)"),
    "filtered-ls": ({"kind": "filtered-ls"}, "filtered least squares (beyond the paper)"),
}
DEFAULT_ESTIMATORS = ("diagonal", "recommended")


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


def with_estimator(doc: dict, name: str) -> RunConfig:
    """``doc`` with the ``[observer]`` table of preset ``name`` (the initial guess kept)."""
    if name not in ESTIMATOR_PRESETS:
        raise CamobsInputError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATOR_PRESETS)}")
    table = dict(ESTIMATOR_PRESETS[name][0], initial=doc.get("observer", {}).get("initial", dict(_GUESS)))
    return parse_config(dict(doc, observer=table))


def label(name: str) -> str:
    return f"{name}: {ESTIMATOR_PRESETS[name][1]}"


def _window_max(ts, rel, t0, t1):
    sel = (ts >= t0) & (ts <= t1)
    return float(np.max(rel[sel]))


def measure_claims(runs: dict, names) -> list[dict]:
    """``runs[(experiment, name)]`` = a ``RunResult`` -> one record per claim and estimator."""
    claims = []

    def add(cid, fig, text, est, metric, value, holds, unit=""):
        claims.append(dict(id=cid, figure=fig, claim=text, estimator=est, metric=metric,
                           value=None if not np.isfinite(value) else float(value), unit=unit,
                           holds=bool(holds)))

    for g in names:
        res = runs[(1, g)]
        truth, sol = res.truth, res.solution
        ts = np.asarray(truth.ts)
        y_true = np.asarray(jax.vmap(output_from_pixels)(truth.pixels))
        out_err = np.abs(y_true - np.asarray(sol.state[:, :-6]))
        t_out = float(settle_time(truth.ts, jnp.asarray(np.all(out_err <= OUTPUT_BAND, -1))))
        add("E1-output", "fig3", "Exp. 1: the output (first 2N-2 state) errors converge to 0 within 1 s",
            g, f"time after which every |y - ŷ| <= {OUTPUT_BAND} px", t_out, t_out <= 1.0, "s")
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        late = _window_max(ts, rel, 8.0, 10.0)
        add("E1-accurate", "fig4", "Exp. 1: the intrinsics are estimated accurately despite the noise",
            g, "max relative error of fx, fy, u0, v0 over 8-10 s (holds if <= 1 %)", 100 * late, late <= BAND, "%")
        tconv = float(settle_time(truth.ts, jnp.asarray(np.all(rel <= BAND, -1))))
        add("E1-converge", "fig4", "Exp. 1 (implied): the intrinsic estimates converge",
            g, "time after which every intrinsic stays within 1 %", tconv, np.isfinite(tconv), "s")

        res = runs[(2, g)]
        truth, sol = res.truth, res.solution
        ts = np.asarray(truth.ts)
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        within = np.all(rel <= BAND, -1)
        t_pre = float(settle_time(truth.ts, jnp.asarray(within | (ts >= _paper.EXP2_TIME))))
        add("E2-start", "fig6", "Exp. 2: the observer is stable within 3 s of the start",
            g, "time from which every intrinsic stays within 1 % until the 6 s disturbance", t_pre,
            t_pre <= 3.0, "s")
        t_post = float(settle_time(truth.ts, jnp.asarray(within | (ts < _paper.EXP2_TIME))))
        t_post = max(t_post, _paper.EXP2_TIME) - _paper.EXP2_TIME if np.isfinite(t_post) else np.inf
        add("E2-recover", "fig6", "Exp. 2: after the disturbance at 6 s it is stable again within 2 s",
            g, "time after 6 s from which every intrinsic stays within 1 % to the end", t_post,
            t_post <= 2.0, "s")
        late = _window_max(ts, rel, 8.0, 10.0)
        add("E2-accurate", "fig6", "Exp. 2: the estimates after recovery are still accurate",
            g, "max relative error over 8-10 s (holds if <= 1 %)", 100 * late, late <= BAND, "%")
        y_true = np.asarray(jax.vmap(output_from_pixels)(truth.pixels))
        out_err = np.abs(y_true - np.asarray(sol.state[:, :-6]))
        t_out = float(settle_time(truth.ts, jnp.asarray(np.all(out_err <= OUTPUT_BAND, -1)
                                                        | (ts >= _paper.EXP2_TIME))))
        add("E2-output", "fig5", "Exp. 2: the output errors settle within 3 s of the start",
            g, f"time from which every |y - ŷ| <= {OUTPUT_BAND} px until 6 s", t_out, t_out <= 3.0, "s")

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


def claims_markdown(claims: list[dict], names, finals: dict) -> str:
    lines = [
        "# Section 4 claims, measured",
        "",
        "Generated by `camobs-jax figures`; do not edit. Definitions: *converged/stable* = every intrinsic "
        f"within {100 * BAND:.0f} % of truth from then on; output errors *converged* = every |y - ŷ| <= "
        f"{OUTPUT_BAND} px (against the noise-free y) from then on. The scene is the 4 explicit points of "
        "`examples/paper_noise_off.toml`; the initial guess is eq 28. The paper gives no gains.",
        "",
        "Estimators (Ĝ = the regressor Gramian predicted from the first frame, the gyro and the initial guess):",
        "",
    ]
    lines += [f"- **{label(n)}**" for n in names]
    lines += ["", "| claim | fig | estimator | measured | value | holds |", "|---|---|---|---|---|---|"]
    for c in claims:
        v = "never" if c["value"] is None else f"{c['value']:.3g} {c['unit']}"
        lines.append(f"| {c['claim']} | {c['figure']} | {c['estimator']} | {c['metric']} | {v} | "
                     f"{'yes' if c['holds'] else '**no**'} |")
    held = sum(c["holds"] for c in claims)
    lines += ["", f"{held} of {len(claims)} claim checks hold.", "",
              "Final estimates (fx, fy, u0, v0 at the last frame):", ""]
    for key, val in finals.items():
        lines.append(f"- {key}: {val}")
    return "\n".join(lines) + "\n"
