"""Section 4 of the paper as code: its three experiments, two gain sets, and its
claims stated as measured numbers with a verdict.

"Converged"/"stable" means: every intrinsic within 1 % of truth from then on.
"Output error converged" means: every |y - ŷ| (against the noise-free y) ≤ 1 px
from then on (≈ 3σ of the experiment-1 noise)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._camera import INTRINSIC_NAMES
from ._estimators import Fang2011Observer
from ._gains import predicted_pixels, regressor_gramian
from ._measurements import LowPassFilter, NoNoise, PaperGlobalNoise, StepNoise, measure
from ._metrics import relative_error, settle_time
from ._motion import ConstantIntrinsics, RampIntrinsics
from ._regressor import output_from_pixels
from ._simulate import paper_scenario, simulate_truth

POINTS = ((-0.3, 0.2, 3.0), (0.4, -0.1, 2.5), (0.1, 0.35, 4.0), (-0.2, -0.3, 3.5))
TRUE_K = (710.0, 700.0, 390.0, 290.0)   # eq 26
GUESS = (500.0, 510.0, 400.0, 300.0)    # eq 28
BAND = 0.01                              # "converged": within 1 %
OUTPUT_BAND = 1.0                        # px

# Found by experiments/tune_gains.py on the noise-free paper scenario.
DIAGONAL_C, DIAGONAL_K = 1e5, 100.0      # Λ = c·diag(1/Ĝ_jj), K = k I
RECOMMENDED_RATE, RECOMMENDED_K = 3.0, 20.0  # Λ = rate·k·Ĝ⁻¹, K = k I


@dataclasses.dataclass(frozen=True)
class GainSet:
    name: str
    label: str

    def observer(self, meas, guess) -> Fang2011Observer:
        g = regressor_gramian(predicted_pixels(meas, guess), meas.omega)
        n = meas.n_points
        if self.name == "diagonal":
            return Fang2011Observer(jnp.full(2 * n - 2, DIAGONAL_K), jnp.diag(DIAGONAL_C / jnp.diag(g)))
        from ._gains import gramian_gain
        return Fang2011Observer(jnp.full(2 * n - 2, RECOMMENDED_K),
                                gramian_gain(meas, guess, RECOMMENDED_RATE * RECOMMENDED_K))


GAIN_SETS = (
    GainSet("diagonal", f"paper form: diagonal Λ = {DIAGONAL_C:.0e}·diag(1/Ĝⱼⱼ), K = {DIAGONAL_K:.0f}"),
    GainSet("recommended", f"recommended: full Λ = {RECOMMENDED_RATE * RECOMMENDED_K:.0f}·Ĝ⁻¹, K = {RECOMMENDED_K:.0f}"),
)


def experiment(number: int, seed: int = 0):
    """(truth, measurements) of experiment 1 (global noise + filter), 2 (one-step
    noise at 6 s) or 3 (ramp of eq 29 from 6 s to 10 s; run to 14 s to see it settle)."""
    k = jnp.asarray(TRUE_K)
    if number == 3:
        sched = RampIntrinsics(k, jnp.full(4, 6.0), 6.0, 10.0)
        sc = paper_scenario(jnp.asarray(POINTS), duration=14.0, intrinsics=sched)
    else:
        sc = paper_scenario(jnp.asarray(POINTS), intrinsics=ConstantIntrinsics(k))
    truth = simulate_truth(sc)
    key = jax.random.PRNGKey(seed)
    if number == 1:
        meas = measure(truth, key, pixel_noise=PaperGlobalNoise(0.1), filter=LowPassFilter(5.0))
    elif number == 2:
        meas = measure(truth, key, pixel_noise=StepNoise(6.0, 3.0))
    else:
        meas = measure(truth, key, pixel_noise=NoNoise())
    return truth, meas


def _window_max(ts, rel, t0, t1):
    sel = (ts >= t0) & (ts <= t1)
    return float(np.max(rel[sel]))


def measure_claims(runs) -> list[dict]:
    """``runs[(exp, gain_name)] = (truth, meas, solution)`` -> list of claim records."""
    claims = []

    def add(cid, fig, text, gain, metric, value, holds, unit=""):
        claims.append(dict(id=cid, figure=fig, claim=text, gains=gain, metric=metric,
                           value=None if not np.isfinite(value) else float(value), unit=unit,
                           holds=bool(holds)))

    for gs in GAIN_SETS:
        g = gs.name
        truth, meas, sol = runs[(1, g)]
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

        truth, meas, sol = runs[(2, g)]
        ts = np.asarray(truth.ts)
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        within = np.all(rel <= BAND, -1)
        pre = within | (ts >= 6.0)
        t_pre = float(settle_time(truth.ts, jnp.asarray(pre)))
        add("E2-start", "fig6", "Exp. 2: the observer is stable within 3 s of the start",
            g, "time from which every intrinsic stays within 1 % until the 6 s disturbance", t_pre,
            t_pre <= 3.0, "s")
        post = within | (ts < 6.0)
        t_post = float(settle_time(truth.ts, jnp.asarray(post)))
        t_post = max(t_post, 6.0) - 6.0 if np.isfinite(t_post) else np.inf
        add("E2-recover", "fig6", "Exp. 2: after the disturbance at 6 s it is stable again within 2 s",
            g, "time after 6 s from which every intrinsic stays within 1 % to the end", t_post,
            t_post <= 2.0, "s")
        late = _window_max(ts, rel, 8.0, 10.0)
        add("E2-accurate", "fig6", "Exp. 2: the estimates after recovery are still accurate",
            g, "max relative error over 8-10 s (holds if <= 1 %)", 100 * late, late <= BAND, "%")
        y_true = np.asarray(jax.vmap(output_from_pixels)(truth.pixels))
        out_err = np.abs(y_true - np.asarray(sol.state[:, :-6]))
        t_out = float(settle_time(truth.ts, jnp.asarray(np.all(out_err <= OUTPUT_BAND, -1) | (ts >= 6.0))))
        add("E2-output", "fig5", "Exp. 2: the output errors settle within 3 s of the start",
            g, f"time from which every |y - ŷ| <= {OUTPUT_BAND} px until 6 s", t_out, t_out <= 3.0, "s")

        truth, meas, sol = runs[(3, g)]
        ts = np.asarray(truth.ts)
        rel = np.asarray(relative_error(sol.intrinsics, truth.intrinsics))
        during = _window_max(ts, rel, 7.0, 10.0)
        add("E3-track", "fig8", "Exp. 3: the observer tracks the ramp of eq 29 quickly and accurately",
            g, "max relative error over 7-10 s, during the ramp (holds if <= 1 %)", 100 * during,
            during <= BAND, "%")
        after = _window_max(ts, rel, 12.0, 14.0)
        at_end = float(np.max(rel[np.argmin(np.abs(ts - 10.0))]))
        add("E3-settle", "fig8", "Exp. 3: after the change ends the steady error tends to zero",
            g, "max relative error over 12-14 s (holds if <= 1 % and below its value at 10 s)",
            100 * after, (after <= BAND) and (after < at_end), "%")
    return claims


def claims_markdown(claims: list[dict], timings: dict) -> str:
    lines = [
        "# Section 4 claims, measured",
        "",
        "Generated by `camobs-jax figures`; do not edit. Definitions: *converged/stable* = every intrinsic "
        f"within {100 * BAND:.0f} % of truth from then on; output errors *converged* = every |y - ŷ| <= "
        f"{OUTPUT_BAND} px (against the noise-free y) from then on. The scene is the 4 explicit points of "
        "`examples/paper_noise_off.toml`; the initial guess is eq 28.",
        "",
        "Gain sets (Ĝ = the regressor Gramian predicted from the first frame, the gyro and the initial guess):",
        "",
    ]
    lines += [f"- **{g.name}**: {g.label}" for g in GAIN_SETS]
    lines += ["", "| claim | fig | gains | measured | value | holds |", "|---|---|---|---|---|---|"]
    for c in claims:
        v = "never" if c["value"] is None else f"{c['value']:.3g} {c['unit']}"
        lines.append(f"| {c['claim']} | {c['figure']} | {c['gains']} | {c['metric']} | {v} | "
                     f"{'yes' if c['holds'] else '**no**'} |")
    held = sum(c["holds"] for c in claims)
    lines += ["", f"{held} of {len(claims)} claim checks hold.", "",
              "Final estimates (fx, fy, u0, v0 at the last frame):", ""]
    for key, val in timings.items():
        lines.append(f"- {key}: {val}")
    return "\n".join(lines) + "\n"


__all__ = ["GAIN_SETS", "INTRINSIC_NAMES", "experiment", "measure_claims", "claims_markdown"]
