"""Beyond the paper: recursive least squares on the filtered regression (eqs 14-15).

With y_f' = k (y - y_f) and Φ' = -k Φ + W(p, ω) (Φ(0) = 0, y_f(0) = y(0)), eq 14's
ẏ = W θ gives, for constant θ, the exact linear regression ζ = y - y_f = Φ θ (no
derivative of y is taken). θ̂ follows it by least squares with forgetting β:

    θ̂' = P Φᵀ (ζ - Φ θ̂),   P' = β P - P Φᵀ Φ P,

so P⁻¹(t) = e^{-βt} P0⁻¹ + ∫ e^{-β(t-s)} Φᵀ Φ ds: the gain adapts to the regression's
conditioning (~1e8 here) instead of a fixed Λ having to (eq 16-18)."""


import dataclasses
from typing import no_type_check

import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import _gains
from .._camera import theta_from_intrinsics
from .._options import keys_of, option, param, table
from .._regressor import output_from_pixels, regressor
from ._base import AbstractEstimator, EstimatorOptions, Intrinsics, require_spd


class FilteredLeastSquares(AbstractEstimator):
    """Online LS estimate of θ from the regression ζ = Φ θ above.

    ``k_filter`` (1/s) is the filter corner, ``p0`` the initial covariance-like gain
    (SPD 6×6; :class:`FilteredLSOptions` scales a default from the data) and
    ``forgetting`` β ≥ 0 (1/s; 0 = plain least squares). A track that is not observed
    is left out of the update while it is missing (its rows get zero weight); the
    reference point 1 must stay observed."""

    k_filter: Float[Array, ""] = param(lo=0, lo_open=True, unit="1/s", doc="filter corner k of y_f' = k (y - y_f)",
                                       key=dict(default=_gains.LEAST_SQUARES_K_FILTER))
    p0: Float[Array, "6 6"] = param(shape=(6, 6), key=False, doc="initial gain P0, symmetric positive definite")
    forgetting: Float[Array, ""] = param(0.0, lo=0, unit="1/s", doc="forgetting rate β (0: plain least squares)")

    def requirements(self):
        return require_spd(self.p0, "FilteredLeastSquares p0")

    def init(self, pixels0, mask0, intrinsics0):
        y0 = output_from_pixels(pixels0)
        return (y0, jnp.zeros((y0.shape[0], 6), y0.dtype), theta_from_intrinsics(intrinsics0), self.p0)

    def vector_field(self, t, state, pixels, omega, mask):
        y_f, phi, theta, p = state
        omega = omega[:2]
        rows = jnp.repeat(mask[1:] & mask[0], 2)
        y = jnp.where(rows, output_from_pixels(jnp.where(mask[:, None], pixels, 0.0)), y_f)
        w = regressor(jnp.where(mask[:, None], pixels, 0.0), omega) * rows[:, None]
        d_yf = self.k_filter * (y - y_f)
        d_phi = -self.k_filter * phi + w
        phi_obs = phi * rows[:, None]
        eps = jnp.where(rows, (y - y_f) - phi @ theta, 0.0)
        d_theta = p @ (phi_obs.T @ eps)
        d_p = self.forgetting * p - p @ (phi_obs.T @ phi_obs) @ p
        return (d_yf, d_phi, d_theta, 0.5 * (d_p + d_p.T))

    def paper_state(self, state):
        y_f, phi, theta, _ = state
        return jnp.concatenate([y_f + phi @ theta, theta])


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class FilteredLSOptions(EstimatorOptions):
    """``[observer] kind = "filtered-ls"``: :class:`FilteredLeastSquares` with
    P0 = k² / prior_seconds · Ĝ⁻¹ (for slowly varying W, Φ ≈ W / k, so the guess counts
    like ``prior_seconds`` of data)."""

    TAG = "filtered-ls"
    _filter = keys_of(FilteredLeastSquares, "k_filter")
    prior_seconds: float = option(_gains.LEAST_SQUARES_PRIOR_SECONDS, lo=0, lo_open=True, unit="s",
                                  doc="weight of the initial guess, in seconds of data")
    _forgetting = keys_of(FilteredLeastSquares)    # forgetting

    def design(self, rec) -> FilteredLeastSquares:
        k = jnp.asarray(self.k_filter, float)
        p0 = _gains.gramian_gain(rec, self.initial.array(), k**2 / self.prior_seconds)
        return FilteredLeastSquares(k, p0, jnp.asarray(self.forgetting, float))

    def tunable(self, rec):
        """log k_filter, log forgetting and log prior_seconds. A forgetting rate of 0 (a log
        cannot start there) starts at ``FORGETTING_START`` = 1e-3 1/s (e^{-βt} ≈ 1 over a run)."""
        return {"log_k_filter": jnp.log(jnp.asarray(self.k_filter, float)),
                "log_forgetting": jnp.log(jnp.maximum(jnp.asarray(self.forgetting, float), FORGETTING_START)),
                "log_prior_seconds": jnp.log(jnp.asarray(self.prior_seconds, float))}

    def with_tunable(self, params):
        return dataclasses.replace(self, k_filter=jnp.exp(params["log_k_filter"]),
                                   forgetting=jnp.exp(params["log_forgetting"]),
                                   prior_seconds=jnp.exp(params["log_prior_seconds"]))


FORGETTING_START = 1e-3   # 1/s: where a tuner starts log β when the options say β = 0


def least_squares_estimator(rec, initial, *, k_filter=_gains.LEAST_SQUARES_K_FILTER,
                            prior_seconds=_gains.LEAST_SQUARES_PRIOR_SECONDS, forgetting=0.0):
    """:class:`FilteredLSOptions` ``.design(rec)`` with the given keys."""
    return FilteredLSOptions(initial=Intrinsics.of(initial), k_filter=k_filter, prior_seconds=prior_seconds,
                             forgetting=forgetting).design(rec)
