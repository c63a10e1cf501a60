"""The Cramér-Rao lower bound of the intrinsics for a scenario or for tracks.

The measurement model is the batch fit's (:class:`ReprojectionModel`: eq 6 of
bearings rotated by the sampled gyro), with white Gaussian pixel noise of standard
deviation σ on every observed coordinate and the gyro taken as exact. The Fisher
information of the unknowns x = (fx, fy, u0, v0, bearings[, gyro bias]) is
F = JᵀJ / σ², J = ∂(predicted pixels)/∂x at the true x, from ``jax.jacfwd``; the bound
on any unbiased estimate of the intrinsics is the 4×4 block of F⁻¹ (bearings and bias
are nuisance parameters, so this is the marginal bound, not (F_kk)⁻¹)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._batch import DEFAULT_SUBSTEPS, ReprojectionModel, gauss_newton_covariance, initial_bearings
from ._errors import CamobsInputError
from ._recording import Recording
from ._simulate import Scenario, simulate_truth


class CRLBResult(eqx.Module):
    """``covariance`` (4, 4) bound on cov([fx, fy, u0, v0]); ``std`` its root diagonal;
    ``fisher`` (P, P) over all unknowns; ``full_covariance`` F⁻¹; ``parameters`` the
    true x at which it was evaluated (see :class:`ReprojectionModel` for the order)."""

    covariance: Float[Array, "4 4"]
    std: Float[Array, "4"]
    fisher: Float[Array, "P P"]
    full_covariance: Float[Array, "P P"]
    parameters: Float[Array, " P"]


@eqx.filter_jit
def _crlb(model: ReprojectionModel, x: Float[ArrayLike, " P"], pixel_std) -> CRLBResult:
    jac = model.jacobian(x)
    sigma2 = jnp.asarray(pixel_std, float) ** 2
    fisher = jac.T @ jac / sigma2
    cov = gauss_newton_covariance(jac, sigma2)
    return CRLBResult(cov[:4, :4], jnp.sqrt(jnp.diag(cov)[:4]), fisher, cov, x)


def crlb(
    source: Scenario | Recording,
    pixel_std: float | Float[ArrayLike, ""],
    *,
    intrinsics: Float[ArrayLike, "4"] | None = None,
    bearings: Float[ArrayLike, "N 2"] | None = None,
    estimate_gyro_bias: bool = False,
    substeps: int = DEFAULT_SUBSTEPS,
) -> CRLBResult:
    """The Cramér-Rao bound on [fx, fy, u0, v0] at pixel-noise std ``pixel_std`` px.

    - ``source`` a :class:`Scenario`: its noise-free truth (all frames, visible points)
      at its intrinsics at t = 0 (a time-varying schedule is not modelled), with the
      true bearings of its points.
    - ``source`` :class:`Recording`: evaluated at ``intrinsics`` (required; e.g. a batch
      estimate) and ``bearings`` (default: the first observation of each track
      back-projected with ``intrinsics``, exact on noise-free tracks).

    ``estimate_gyro_bias`` counts a constant gyro bias (2 or 3 components, as in
    :func:`calibrate_batch`) among the unknowns (its value is taken as 0).
    Jit/vmap friendly: ``eqx.filter_vmap(lambda s: crlb(s, 0.316))(scenarios)``."""
    if isinstance(source, Scenario):
        truth = simulate_truth(source)
        tracks = truth.recording()
        k = source.intrinsics(truth.ts[0]) if intrinsics is None else jnp.asarray(intrinsics, float)
    elif isinstance(source, Recording):
        if intrinsics is None:
            raise CamobsInputError("crlb on a recording needs intrinsics= (the point to evaluate the bound at)")
        tracks, k = source, jnp.asarray(intrinsics, float)
    else:
        raise CamobsInputError(f"crlb needs a Scenario or a Recording, got {type(source).__name__}")
    n_bias = (3 if tracks.has_omega_z else 2) if estimate_gyro_bias else 0
    model = ReprojectionModel.from_tracks(tracks, n_bias, substeps)
    if bearings is None:
        if isinstance(source, Scenario):
            # True directions at each track's reference frame.
            m = jnp.einsum("nij,nj->ni", model.rotations0[model.ref], source.points)
            bearings = m[:, :2] / m[:, 2:]
        else:
            bearings = initial_bearings(k, model)
    x = model.pack(k, bearings)
    return _crlb(model, x, pixel_std)
