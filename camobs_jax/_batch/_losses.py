"""Robust losses of the batch fit (IRLS weights and the sandwich's slope)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

LOSSES = ("linear", "huber", "cauchy")


# Tuning constants in units of the robust scale σ̂, for ρ on the 2-D residual norm
# |e_tn|/σ̂: each gives 98 % efficiency under Gaussian pixel noise (for the radial
# loss in 2-D; 95 % would be 1.50 and 2.55), so that on clean data the robust fit
# stays within ~0.15 std of the ML fit.
LOSS_C = {"huber": 1.94, "cauchy": 3.64}


def robust_weights(r: Float[ArrayLike, "..."], loss: str, c: float) -> Float[Array, "..."]:
    """IRLS weight w = ψ(r)/r of normalised residual norms r = |e|/σ̂: Huber
    min(1, c/r), Cauchy 1/(1 + (r/c)²), linear 1."""
    r = jnp.asarray(r)
    if loss == "huber":
        return jnp.minimum(1.0, c / jnp.maximum(r, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (r / c) ** 2)
    return jnp.ones_like(r)


def _slope(r, loss: str, c: float):
    """Isotropic mean slope of the influence w(r)·e per coordinate, w + w'(r)·r/2:
    the sandwich's bread (Huber c/(2r) beyond c, Cauchy w²)."""
    if loss == "huber":
        return jnp.where(r <= c, 1.0, c / (2.0 * jnp.maximum(r, 1e-300)))
    if loss == "cauchy":
        return robust_weights(r, loss, c) ** 2
    return jnp.ones_like(r)
