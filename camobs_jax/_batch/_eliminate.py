"""Normal equations of the gyro-noise model with the nuisance (the noise-free gyro
readings) eliminated: the Woodbury form of :mod:`camobs_jax._batch._gyro_model`."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._gyro_model import Linearization
from ._normal import place_blocks


def _cumsum0(x, reverse: bool = False):
    """Cumulative sum over axis 0 by a sequential scan (XLA's CPU cumsum is quadratic
    in the axis length)."""

    def f(c, xi):
        c = c + xi
        return c, c

    return jax.lax.scan(f, jnp.zeros_like(x[0]), x, reverse=reverse)[1]


def apply_c(lin: Linearization, x: Float[Array, "U M"]) -> Float[Array, "I 3 M"]:
    """(C X)_k for frames k = 1..T-1 (row k-1): Σ_{i<k} M_i X[window_i]."""
    y = jnp.einsum("kaw,kwm->kam", lin.m, x[lin.col])
    return _cumsum0(y)


def apply_ct(lin: Linearization, z: Float[Array, "I 3 M"], n_u: int) -> Float[Array, "U M"]:
    """Cᵀ Z = Σ_i M_iᵀ Σ_{k>i} Z_k, scattered onto the windows."""
    tail = _cumsum0(z, reverse=True)
    y = jnp.einsum("kaw,kam->kwm", lin.m, tail)
    out = jnp.zeros((n_u, z.shape[-1]), z.dtype)
    return out.at[lin.col.reshape(-1)].add(y.reshape(-1, z.shape[-1]))


def cct(lin: Linearization, n_u: int, band: int) -> Float[Array, "K K"]:
    """C Cᵀ from the banded products M_i M_jᵀ (0 ≤ j - i ≤ band) by a double
    cumulative sum."""
    n_i = lin.m.shape[0]
    band = min(band, n_i - 1)
    mfull = jnp.zeros((n_i, 3, n_u), lin.m.dtype)
    mfull = mfull.at[jnp.arange(n_i)[:, None, None], jnp.arange(3)[None, :, None], lin.col[:, None, :]].set(lin.m)
    idx = jnp.arange(n_i)
    dd = jnp.arange(band + 1)
    j = jnp.minimum(idx[:, None] + dd[None, :], n_i - 1)  # (n_i, D+1)
    other = mfull[j[:, :, None, None], jnp.arange(3)[None, None, :, None], lin.col[:, None, None, :]]
    blk = jnp.einsum("kaw,kdbw->kdab", lin.m, other)
    blk = jnp.where((idx[:, None] + dd[None, :] < n_i)[..., None, None], blk, 0.0)
    nmat = jnp.zeros((n_i, n_i, 3, 3), lin.m.dtype).at[idx[:, None], j].add(blk)
    low = jnp.where((dd > 0)[None, :, None, None], jnp.swapaxes(blk, -1, -2), 0.0)
    nmat = nmat.at[j, idx[:, None]].add(low)
    cc = jnp.swapaxes(_cumsum0(jnp.swapaxes(_cumsum0(nmat), 0, 1)), 0, 1)
    return cc.transpose(0, 2, 1, 3).reshape(3 * n_i, 3 * n_i)


def _sym_sqrt(b):
    lam, vec = jnp.linalg.eigh(b)
    return jnp.einsum("...ij,...j,...kj->...ik", vec, jnp.sqrt(jnp.maximum(lam, 0.0)), vec)


def frame_coupling(a, loc, n_rest: int):
    """Σ_n a_tnᵀ J_tn per frame (T, 3, P) from the local Jacobian (T, N, 2, L): the
    intrinsics and rest columns summed over the tracks, each track's own bearing
    columns in its place."""
    t, n = loc.shape[0], loc.shape[1]
    pk = jnp.einsum("tnci,tncj->tij", a, loc[..., :4])
    pb = jnp.einsum("tnci,tncj->tinj", a, loc[..., 4:6]).reshape(t, 3, 2 * n)
    pr = jnp.einsum("tnci,tncj->tij", a, loc[..., 6:])
    return jnp.concatenate([pk, pb, pr], axis=-1)


class Eliminated(NamedTuple):
    """The Gauss-Newton system reduced onto θ: ``schur`` S = H_θθ - H_θu H_uu⁻¹ H_uθ,
    ``rhs`` its right-hand side, ``y`` = H_uu⁻¹ [H_uθ, g_u] (to recover δu = y_g - Y_θ δθ),
    ``grad``, ``grad_u`` the Gauss-Newton right-hand sides g_θ = Jᵀ W e and g_u (minus
    the gradient of -log L), and ``chol`` the lower Cholesky factor of K (for
    :func:`huu_inverse_trace`)."""

    schur: Float[Array, "P P"]
    rhs: Float[Array, " P"]
    y: Float[Array, "U Q"]
    grad: Float[Array, " P"]
    grad_u: Float[Array, " U"]
    chol: Float[Array, "K K"]
    wg: Float[Array, ""]


def eliminate(lin: Linearization, gyro_resid, w, wg, *, frame_weight=None, cc=None, band: int = 1) -> Eliminated:
    """Reduce the Gauss-Newton system of -log L (weights w = 1/σ², wg = 1/σ_g²) onto
    θ, by the Woodbury form of the module docstring. ``gyro_resid`` (G, c) is ũ - u.
    ``frame_weight`` (T,) scales each frame's pixel rows (0 drops a frame: the bound
    for data up to a time)."""
    e, jac, a = lin.e, lin.jac, lin.a
    if frame_weight is not None:
        fw = frame_weight[:, None, None]
        e, jac, a = e * fw, jac * fw[..., None], a * fw[..., None]
    n_u = gyro_resid.size
    if lin.n_rest >= 0:
        htt, gt = place_blocks(jnp.einsum("tnci,tncj->nij", jac, jac), jnp.einsum("tnci,tnc->ni", jac, e),
                               e.shape[1], lin.n_rest)
        htt, gt = w * htt, w * gt
        phi = frame_coupling(a, jac, lin.n_rest)[1:]
    else:
        htt = w * jnp.einsum("tnci,tncj->ij", jac, jac)
        gt = w * jnp.einsum("tnci,tnc->i", jac, e)
        phi = jnp.einsum("tnci,tncj->tij", a, jac)[1:]
    bk = jnp.einsum("tnci,tncj->tij", a, a)[1:]
    ak = jnp.einsum("tnci,tnc->ti", a, e)[1:]
    rhs_u = w * apply_ct(lin, ak[..., None], n_u)[:, 0] + wg * gyro_resid.reshape(-1)
    hut = w * apply_ct(lin, phi, n_u)
    rho = w / wg
    cc = cct(lin, n_u, band) if cc is None else cc
    bh = _sym_sqrt(bk)  # (T-1, 3, 3)
    n_i = bk.shape[0]
    # K = I + ρ Bh CCᵀ Bh, blockwise.
    cc4 = cc.reshape(n_i, 3, n_i, 3)
    kmat = rho * jnp.einsum("iab,ibjc,jdc->iajd", bh, cc4, bh).reshape(3 * n_i, 3 * n_i)
    kmat = kmat + jnp.eye(3 * n_i, dtype=kmat.dtype)
    chol = jax.scipy.linalg.cho_factor(kmat, lower=True)

    def huu_inv(xm):
        z = jnp.einsum("kab,kbm->kam", bh, apply_c(lin, xm))
        z = jax.scipy.linalg.cho_solve(chol, z.reshape(3 * n_i, -1)).reshape(n_i, 3, -1)
        z = jnp.einsum("kab,kbm->kam", bh, z)
        return (xm - rho * apply_ct(lin, z, n_u)) / wg

    y = huu_inv(jnp.concatenate([hut, rhs_u[:, None]], axis=1))
    p = htt.shape[0]
    schur = htt - hut.T @ y[:, :p]
    schur = 0.5 * (schur + schur.T)
    rhs = gt - hut.T @ y[:, p]
    return Eliminated(schur, rhs, y, gt, rhs_u, chol[0], jnp.asarray(wg, kmat.dtype))


def huu_inverse_trace(el: Eliminated) -> Float[Array, ""]:
    """tr(H_uu⁻¹) = [n_u - tr(K⁻¹(K - I))]/wg = [n_u - 3(T-1) + tr K⁻¹]/wg."""
    n_k = el.chol.shape[0]
    linv = jax.scipy.linalg.solve_triangular(el.chol, jnp.eye(n_k, dtype=el.chol.dtype), lower=True)
    return (el.y.shape[0] - n_k + jnp.sum(linv**2)) / el.wg
