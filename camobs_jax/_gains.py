"""Gain design for the paper's observer and the filtered least-squares estimator.

The paper gives no gains. With a diagonal Λ the regression is badly conditioned
(mean WᵀW has condition ~1e9), so the Gramian gain design is a full SPD
Λ = c Ĝ⁻¹ (Lemma 1 allows any SPD Λ), where Ĝ is the regressor Gramian *predicted*
from the first frame, the measured body rates and the initial intrinsics guess: no
pixel after t0 is used, so the gain is causal. The estimators' option classes
(``_estimators``) build their gains from these functions."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._camera import back_project, project
from ._motion import SampledAngularVelocity
from ._recording import Recording
from ._regressor import regressor
from ._simulate import frame_rotations

# Example diagonal gains, in the paper's diagonal form; they are NOT the paper's (it
# gives none) and they are weak: fx only moves 500 -> 485 px in 10 s (truth 710).
EXAMPLE_K_OUTPUT = 20.0
EXAMPLE_K_PARAM = (2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3)
# The best diagonal gain found by experiments/tune_gains.py (data-scaled):
# Λ = c·diag(1/Ĝ_jj), K = k·I.
TUNED_DIAGONAL_C, TUNED_DIAGONAL_K = 1e5, 100.0
# The Gramian full gain (gains = "gramian"): K = k·I, Λ = rate·k·Ĝ⁻¹.
GRAMIAN_K_OUTPUT = 20.0
GRAMIAN_RATE = 1.5
# Filtered least squares: filter corner and the weight of the guess.
LEAST_SQUARES_K_FILTER = 2.0        # 1/s
LEAST_SQUARES_PRIOR_SECONDS = 0.05  # the guess weighs as much as this much data


def regressor_gramian(pixels: Float[ArrayLike, "T N 2"], omega: Float[ArrayLike, "T W"]) -> Float[Array, "6 6"]:
    """Ĝ = mean over frames of WᵀW (eq 15), the excitation of eq 23 with P = I."""
    ws = jax.vmap(regressor)(pixels, omega)
    return jnp.mean(jnp.einsum("tri,trj->tij", ws, ws), axis=0)


def predicted_pixels(meas: Recording, intrinsics_guess: Float[ArrayLike, "4"]) -> Float[Array, "T N 2"]:
    """Pixels the guess predicts: first-frame bearings rotated by the planned rates."""
    omega = SampledAngularVelocity(meas.ts, meas.omega)
    rot = frame_rotations(omega, meas.ts, substeps=4)
    bearings = jax.vmap(lambda p: back_project(intrinsics_guess, p))(meas.pixels[0])
    cam = jnp.einsum("tij,nj->tni", rot, bearings)
    return jax.vmap(lambda ms: jax.vmap(lambda m: project(intrinsics_guess, m))(ms))(cam)


def gramian_gain(
    meas: Recording, intrinsics_guess: Float[ArrayLike, "4"], scale: float | Float[ArrayLike, ""],
    *, ridge: float = 1e-9,
) -> Float[Array, "6 6"]:
    """Λ = scale · Ĝ⁻¹ from the predicted Gramian (Jacobi-scaled ridge for safety)."""
    g = regressor_gramian(predicted_pixels(meas, intrinsics_guess), meas.omega)
    d = jnp.sqrt(jnp.diag(g))
    gs = g / (d[:, None] * d[None, :]) + ridge * jnp.eye(6)
    inv = jnp.linalg.inv(gs) / (d[:, None] * d[None, :])
    return scale * 0.5 * (inv + inv.T)
