"""Robust losses of the batch fit: ρ on the normalised residual norm r = |e|/σ̂ of
one observation (its 2-D reprojection error e over the robust scale σ̂), with the
IRLS weight ψ(r)/r and the slope of the influence that the sandwich covariance
needs. ``calibrate_batch(loss=...)`` takes one of these or its name."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._errors import CamobsInputError

# Tuning constants c in units of the robust scale σ̂, for ρ on the 2-D residual norm
# |e_tn|/σ̂: each gives 98 % efficiency under Gaussian pixel noise (for the radial
# loss in 2-D; 95 % would be 1.50 and 2.55), so that on clean data the robust fit
# stays within ~0.15 std of the ML fit.
HUBER_C, CAUCHY_C = 1.94, 3.64


class Loss(eqx.Module):
    """ρ(r) on r = |e|/σ̂ ≥ 0 with tuning constant ``c`` (units of σ̂). ``robust``:
    whether the fit runs the IRLS rounds and the outlier test."""

    c: float

    name: ClassVar[str] = ""
    robust: ClassVar[bool] = True

    def rho(self, r: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        raise NotImplementedError

    def weights(self, r: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """The IRLS weight w = ψ(r)/r, ψ = ρ'."""
        raise NotImplementedError

    def slope(self, r: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Isotropic mean slope of the influence w(r)·e per coordinate, w + w'(r)·r/2:
        the sandwich's bread."""
        raise NotImplementedError


class Linear(Loss):
    """ρ = r²/2: plain least squares, maximum likelihood under Gaussian noise."""

    c: float = 1.0

    name: ClassVar[str] = "linear"
    robust: ClassVar[bool] = False

    def rho(self, r):
        return 0.5 * jnp.asarray(r) ** 2

    def weights(self, r):
        return jnp.ones_like(jnp.asarray(r))

    def slope(self, r):
        return jnp.ones_like(jnp.asarray(r))


class Huber(Loss):
    """ρ = r²/2 up to c, c·r - c²/2 beyond: w = min(1, c/r), slope c/(2r) beyond c."""

    c: float = HUBER_C

    name: ClassVar[str] = "huber"

    def rho(self, r):
        r = jnp.asarray(r)
        return jnp.where(r <= self.c, 0.5 * r**2, self.c * r - 0.5 * self.c**2)

    def weights(self, r):
        return jnp.minimum(1.0, self.c / jnp.maximum(jnp.asarray(r), 1e-300))

    def slope(self, r):
        r = jnp.asarray(r)
        return jnp.where(r <= self.c, 1.0, self.c / (2.0 * jnp.maximum(r, 1e-300)))


class Cauchy(Loss):
    """ρ = (c²/2) log(1 + (r/c)²): w = 1/(1 + (r/c)²), slope w²."""

    c: float = CAUCHY_C

    name: ClassVar[str] = "cauchy"

    def rho(self, r):
        return 0.5 * self.c**2 * jnp.log1p((jnp.asarray(r) / self.c) ** 2)

    def weights(self, r):
        return 1.0 / (1.0 + (jnp.asarray(r) / self.c) ** 2)

    def slope(self, r):
        return self.weights(r) ** 2


LOSS_TYPES: dict[str, type[Loss]] = {"linear": Linear, "huber": Huber, "cauchy": Cauchy}
LOSSES = tuple(LOSS_TYPES)
LOSS_C = {"huber": HUBER_C, "cauchy": CAUCHY_C}


def as_loss(loss: str | Loss, c: float | None = None) -> Loss:
    """The loss object for ``loss`` (a :class:`Loss`, or its name with tuning
    constant ``c``, default its own). Raises :class:`CamobsInputError` for another
    name, or for a ``c`` given beside a loss object (which carries its own)."""
    if isinstance(loss, Loss):
        if c is not None:
            raise CamobsInputError(f"loss_c goes with a loss name: the loss object {loss!r} carries its own c")
        return loss
    if not isinstance(loss, str) or loss not in LOSS_TYPES:
        raise CamobsInputError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r} (or a loss object: "
                               "Linear, Huber, Cauchy)")
    cls = LOSS_TYPES[loss]
    return cls() if c is None else cls(float(c))
