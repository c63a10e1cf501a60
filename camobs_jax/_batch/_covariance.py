"""The covariance algebra of the batch fits: Gauss-Newton (JᵀJ)⁻¹, the robust
sandwich, the inverse of an information matrix with uninformed parameters, the
Schur complement's pieces with gyro noise, and bounds on a singular information
matrix."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._constraints import expand_covariance, reduce
from ._eliminate import Eliminated, huu_inverse_trace
from ._losses import Loss
from ._normal import _jacobi_inverse, _with_unit_diagonal
from ._robust import _Robust


def gauss_newton_covariance(jac: Float[ArrayLike, "M P"], sigma2) -> Float[Array, "P P"]:
    """σ² (JᵀJ)⁻¹, inverted in Jacobi-scaled form (raw cond is ~1e10)."""
    return sigma2 * _jacobi_inverse(jac.T @ jac)


def _bias_std(cov, first: int, n_bias: int):
    d = jnp.sqrt(jnp.diag(cov))
    return jnp.zeros(3, cov.dtype).at[:n_bias].set(d[first : first + n_bias])


def _rot_std(cov, first: int, n_rot: int):
    """The std of the IMU rotation's φ (rad; NaN where not estimated)."""
    d = jnp.sqrt(jnp.diag(cov))
    return jnp.full(3, jnp.nan, cov.dtype) if n_rot == 0 else d[first : first + 3]


def _blank_uninformed(cov, info):
    """NaN in the rows and columns of ``cov`` whose parameter has no information
    (``info``'s diagonal 0: a rejected or never observed track's bearing), so that
    ``full_covariance`` says "not estimated" the same way on every path."""
    none = ~(jnp.diag(info) > 0)
    return jnp.where(none[:, None] | none[None, :], jnp.nan, cov)


def _info_inverse(info):
    """``info``⁻¹ (Jacobi-scaled Cholesky) over the informed parameters, NaN rows
    and columns for the others (:func:`_blank_uninformed`)."""
    return _blank_uninformed(_jacobi_inverse(_with_unit_diagonal(info)), info)


def _sandwich(bread, meat, dof_factor):
    """A⁻¹ B A⁻¹ (Huber's sandwich), the bread inverted in Jacobi scaling."""
    inv = _jacobi_inverse(_with_unit_diagonal(bread))
    cov = dof_factor * inv @ meat @ inv
    return _blank_uninformed(0.5 * (cov + cov.T), bread)


def _robust_covariance(loc_or_jac, e, rob: _Robust, loss: Loss, n_params, assemble):
    """Covariance of the M-estimate at its solution: A⁻¹ B A⁻¹ with A = Σ a_i JᵢᵀJᵢ
    (a_i = w + w'r/2, the influence's mean slope), B = Σ b_i JᵢᵀJᵢ (b_i = w²|e|²/2,
    the per-coordinate variance of the weighted residual) over the inlier
    observations, times m/(m - P). It does not assume the weights are right."""
    live = rob.weights > 0
    a = jnp.where(live, loss.slope(rob.norm), 0.0)
    b = jnp.where(live, 0.5 * rob.weights**2 * jnp.sum(e**2, axis=-1), 0.0)
    m = 2.0 * jnp.sum(live)
    return _sandwich(assemble(loc_or_jac, a), assemble(loc_or_jac, b), m / jnp.maximum(m - n_params, 1.0))


def _covariance_pieces(el: Eliminated, tf=None):
    """From the reduced system at the solution of an LM run: Cov_θθ = S⁻¹ and the gyro
    redundancy r_g = wg·tr(Cov_uu), tr(Cov_uu) = tr(H_uu⁻¹) + tr(S⁻¹ Y_θᵀ Y_θ) (the
    share of the gyro readings the fit has used). Parameters without information
    (S's diagonal 0) get NaN rows and columns (:func:`_info_inverse`; they do not
    enter r_g: their columns of Y_θ are 0). ``tf`` T: the parameters constrained to
    T φ (:mod:`._constraints`): Cov_θθ = T (Tᵀ S T)⁻¹ Tᵀ."""
    y = el.y[:, : el.schur.shape[0]]
    s = el.schur
    if tf is not None:   # the same algebra in the free directions φ
        s, y = reduce(s, tf), y @ jnp.asarray(tf, y.dtype)
    cov = _jacobi_inverse(_with_unit_diagonal(s))
    tr_cov_uu = huu_inverse_trace(el) + jnp.sum(cov * (y.T @ y))
    cov = _blank_uninformed(cov, s)
    return (cov if tf is None else expand_covariance(cov, tf)), el.wg * tr_cov_uu


def marginal_bound(fisher, structural_zero, n_interest: int = 4, rtol: float = 1e-12, null_tol: float = 1e-6):
    """Covariance bound on the first ``n_interest`` parameters from an information
    matrix that may be singular.

    Parameters flagged in ``structural_zero`` (no information at all, e.g. u0 and v0
    under differencing, or a track not yet seen) are removed. On the rest, in Jacobi
    scaling, the eigenvectors with eigenvalue below ``rtol``·max span the null space;
    a parameter of interest with a component (squared, in the scaled eigenbasis) above
    ``null_tol`` in it has no unbiased estimator of finite variance (bound ∞).
    Otherwise its bound is that of the pseudo-inverse restricted to the identifiable
    subspace, which equals F⁻¹ when F is invertible. Returns ``(covariance (n, n),
    std (n,), identifiable (n,), full (P, P))``; rows and columns of non-identifiable
    parameters are 0 off the diagonal and ∞ on it."""
    keep = ~structural_zero
    f = jnp.where(keep[:, None] & keep[None, :], fisher, 0.0)
    f = f + jnp.diag(jnp.where(keep, 0.0, 1.0))
    dg = jnp.diag(f)
    s = 1.0 / jnp.sqrt(jnp.where(dg > 0, dg, 1.0))
    fs = f * s[:, None] * s[None, :]
    fs = 0.5 * (fs + fs.T)
    lam, vec = jnp.linalg.eigh(fs)
    big = lam > rtol * jnp.max(lam)
    inv = jnp.einsum("ij,j,kj->ik", vec, jnp.where(big, 1.0 / jnp.where(big, lam, 1.0), 0.0), vec)
    null_frac = jnp.sum(jnp.where(big, 0.0, 1.0)[None, :] * vec**2, axis=1)
    ident = keep & (null_frac < null_tol) & (dg > 0)
    full = inv * s[:, None] * s[None, :]
    full = jnp.where(ident[:, None] & ident[None, :], full, 0.0)
    full = full + jnp.diag(jnp.where(ident, 0.0, jnp.inf))
    cov = full[:n_interest, :n_interest]
    return cov, jnp.sqrt(jnp.diag(cov)), ident[:n_interest], full
