"""Gain design for the paper's observer.

The paper gives no gains. With a diagonal Λ the regression is badly conditioned
(mean WᵀW has condition ~1e9), so the recommended constant gain is a full SPD
Λ = c Ĝ⁻¹ (Lemma 1 allows any SPD Λ), where Ĝ is the regressor Gramian *predicted*
from the first frame, the planned body rates and the initial intrinsics guess: no
pixel after t0 is used, so the gain is causal."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._camera import back_project, project
from ._estimators import Fang2011Observer, FilteredLeastSquares
from ._measurements import Measurements
from ._motion import SampledAngularVelocity
from ._regressor import regressor
from ._simulate import frame_rotations

# The paper's diagonal form with the example gains of examples/paper_noise_off.toml. They are
# weak: fx only moves 500 -> 485 px in 10 s (truth 710). The best diagonal gain found by
# experiments/tune_gains.py is data-scaled, Λ = 1e5·diag(1/Ĝ_jj), K = 100 (_paper.GAIN_SETS).
PAPER_K_OUTPUT = 20.0
PAPER_K_PARAM = (2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3)


def regressor_gramian(pixels: Float[Array, "T N 2"], omega: Float[Array, "T 2"]) -> Float[Array, "6 6"]:
    """Ĝ = mean over frames of WᵀW (eq 15), the excitation of eq 23 with P = I."""
    ws = jax.vmap(regressor)(pixels, omega)
    return jnp.mean(jnp.einsum("tri,trj->tij", ws, ws), axis=0)


def predicted_pixels(meas: Measurements, intrinsics_guess: Float[Array, "4"]) -> Float[Array, "T N 2"]:
    """Pixels the guess predicts: first-frame bearings rotated by the planned rates."""
    omega = SampledAngularVelocity(meas.ts, meas.omega)
    rot = frame_rotations(omega, meas.ts, substeps=4)
    bearings = jax.vmap(lambda p: back_project(intrinsics_guess, p))(meas.pixels[0])
    cam = jnp.einsum("tij,nj->tni", rot, bearings)
    return jax.vmap(lambda ms: jax.vmap(lambda m: project(intrinsics_guess, m))(ms))(cam)


def gramian_gain(
    meas: Measurements, intrinsics_guess: Float[Array, "4"], scale: float | Float[Array, ""],
    *, ridge: float = 1e-9,
) -> Float[Array, "6 6"]:
    """Λ = scale · Ĝ⁻¹ from the predicted Gramian (Jacobi-scaled ridge for safety)."""
    g = regressor_gramian(predicted_pixels(meas, intrinsics_guess), meas.omega)
    d = jnp.sqrt(jnp.diag(g))
    gs = g / (d[:, None] * d[None, :]) + ridge * jnp.eye(6)
    inv = jnp.linalg.inv(gs) / (d[:, None] * d[None, :])
    return scale * 0.5 * (inv + inv.T)


def paper_observer(n_points: int, k_output: float = PAPER_K_OUTPUT, k_param=PAPER_K_PARAM) -> Fang2011Observer:
    """The paper's diagonal form with the (weak) example gains above."""
    return Fang2011Observer.diagonal(jnp.full(2 * n_points - 2, k_output), jnp.asarray(k_param))


RECOMMENDED_K_OUTPUT = 20.0
RECOMMENDED_RATE = 1.5


def recommended_observer(
    meas: Measurements, intrinsics_guess: Float[Array, "4"], *,
    rate: float = RECOMMENDED_RATE, k_output: float = RECOMMENDED_K_OUTPUT,
) -> Fang2011Observer:
    """K = k_output·I, Λ = rate·k_output·Ĝ⁻¹: on the slow manifold e_y ≈ W e_θ / k the
    parameter error then decays at about ``rate`` 1/s (averaging argument)."""
    n = meas.n_points
    gain = gramian_gain(meas, jnp.asarray(intrinsics_guess, float), rate * k_output)
    return Fang2011Observer(jnp.full(2 * n - 2, k_output), gain)


LEAST_SQUARES_K_FILTER = 2.0       # 1/s
LEAST_SQUARES_PRIOR_SECONDS = 0.05  # the guess weighs as much as this much data


def least_squares_estimator(
    meas: Measurements, intrinsics_guess: Float[Array, "4"], *,
    k_filter: float = LEAST_SQUARES_K_FILTER, prior_seconds: float = LEAST_SQUARES_PRIOR_SECONDS,
    forgetting: float = 0.0,
) -> FilteredLeastSquares:
    """:class:`FilteredLeastSquares` with P0 = k² / prior_seconds · Ĝ⁻¹: for slowly
    varying W, Φ ≈ W / k, so the prior counts like ``prior_seconds`` of data."""
    p0 = gramian_gain(meas, jnp.asarray(intrinsics_guess, float), k_filter**2 / prior_seconds)
    return FilteredLeastSquares(jnp.asarray(k_filter, float), p0, jnp.asarray(forgetting, float))
