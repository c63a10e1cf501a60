"""Normal equations of the batch fits: the arrowhead structure (each bearing meets
only its own track) and Jacobi-scaled Cholesky solves."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _with_unit_diagonal(h):
    """1 on the diagonal of parameters with no information (a rejected or never
    observed track's bearing), so that the solve and the inverse exist; their
    rows and columns are 0 otherwise, so the rest is unchanged."""
    dg = jnp.diag(h)
    return h + jnp.diag(jnp.where(dg > 0, 0.0, 1.0))


def _jacobi_factor(a):
    """Cholesky factor of ``a`` in Jacobi scaling (unit diagonal; raw conditioning
    is ~1e10) and the scale d, a = D (L Lᵀ) D."""
    d = jnp.sqrt(jnp.abs(jnp.diag(a)))
    d = jnp.where(d > 0, d, 1.0)
    return jax.scipy.linalg.cho_factor(a / (d[:, None] * d[None, :])), d


def _jacobi_inverse(a):
    chol, d = _jacobi_factor(a)
    inv = jax.scipy.linalg.cho_solve(chol, jnp.eye(a.shape[0], dtype=a.dtype))
    return inv / (d[:, None] * d[None, :])


def _jacobi_solve(a, b):
    chol, d = _jacobi_factor(a)
    return jax.scipy.linalg.cho_solve(chol, b / d) / d


def flat_rhs(gl):
    """The P-vector over [fx, fy, u0, v0, a_1, b_1, ..., rest...] from per-track
    right-hand sides (N, L): the shared parameters summed over the tracks."""
    return jnp.concatenate([gl[:, :4].sum(0), gl[:, 4:6].reshape(-1), gl[:, 6:].sum(0)])


def place_blocks(blocks, gl, n: int, n_rest: int):
    """The P×P matrix (and P-vector) from per-track L×L blocks (N, L, L) over
    [fx, fy, u0, v0, a_n, b_n, rest...] (and (N, L)): the bearings of different tracks
    never meet, so their part is block diagonal. Built densely (no scatter)."""
    kk, kb, kz = blocks[:, :4, :4].sum(0), blocks[:, :4, 4:6], blocks[:, :4, 6:].sum(0)
    bb, bz, zz = blocks[:, 4:6, 4:6], blocks[:, 4:6, 6:], blocks[:, 6:, 6:].sum(0)
    hkb = jnp.transpose(kb, (1, 0, 2)).reshape(4, 2 * n)
    eye = jnp.eye(n, dtype=blocks.dtype)
    hbb = (bb[:, :, None, :] * eye[:, None, :, None]).reshape(2 * n, 2 * n)
    hbz = bz.reshape(2 * n, n_rest)
    h = jnp.concatenate([jnp.concatenate([kk, hkb, kz], axis=1),
                         jnp.concatenate([hkb.T, hbb, hbz], axis=1),
                         jnp.concatenate([kz.T, hbz.T, zz], axis=1)], axis=0)
    if gl is None:
        return h
    return h, flat_rhs(gl)


def arrow_solve(blocks, gl, lam, n_rest: int, basis=None):
    """The damped Gauss-Newton step (H + λ·diag(H)) dx = g for H, g =
    :func:`place_blocks` (blocks, gl), without forming H: each bearing meets only its
    own track (an arrowhead matrix), so the bearings are eliminated track by track
    (2×2 inverses) and the global parameters (intrinsics and the rest) solved from
    their Schur complement, Jacobi-scaled: O(N) instead of O(N³). Parameters with no
    information (a zero diagonal: a rejected or never observed track's bearing) get a
    unit diagonal, so their step is 0, as ``_with_unit_diagonal`` does for the dense
    form. The damping adds λ·(diag + 1e-30·max diag), as the dense solves.
    ``basis`` T (G × F): the global parameters move as T φ (:mod:`._constraints`),
    so the step is solved in φ and returned as T dφ."""
    size = blocks.shape[1]
    gi = np.array([0, 1, 2, 3] + list(range(6, size)))
    hgg = blocks[:, gi][:, :, gi].sum(0)
    hgl_full = hgl = blocks[:, gi, 4:6]
    hll = blocks[:, 4:6, 4:6]
    gg, gb = gl[:, gi].sum(0), gl[:, 4:6]
    if basis is not None:
        t = jnp.asarray(basis, hgg.dtype)
        hgg, hgl, gg = t.T @ hgg @ t, jnp.einsum("gf,ngi->nfi", t, hgl), t.T @ gg
    dgg, dll = jnp.diagonal(hgg), jnp.diagonal(hll, axis1=1, axis2=2)
    dmax = jnp.maximum(jnp.max(dgg, initial=0.0), jnp.max(dll))   # every global held: dgg is empty
    hgg = hgg + jnp.diag(jnp.where(dgg > 0, 0.0, 1.0) + lam * (dgg + 1e-30 * dmax))
    hll = hll + (jnp.where(dll > 0, 0.0, 1.0) + lam * (dll + 1e-30 * dmax))[:, :, None] * jnp.eye(2, dtype=hll.dtype)[None]
    det = hll[:, 0, 0] * hll[:, 1, 1] - hll[:, 0, 1] * hll[:, 1, 0]
    inv = jnp.stack([jnp.stack([hll[:, 1, 1], -hll[:, 0, 1]], -1),
                     jnp.stack([-hll[:, 1, 0], hll[:, 0, 0]], -1)], -2) / det[:, None, None]
    w = jnp.einsum("ngi,nij->ngj", hgl, inv)                # H_gl H_ll⁻¹ per track
    schur = hgg - jnp.einsum("ngj,nhj->gh", w, hgl)
    rhs = gg - jnp.einsum("ngj,nj->g", w, gb)
    dg = _jacobi_solve(schur, rhs)
    if basis is not None:
        dg = t @ dg
    db = jnp.einsum("nij,nj->ni", inv, gb - jnp.einsum("ngi,g->ni", hgl_full, dg))
    return jnp.concatenate([dg[:4], db.reshape(-1), dg[4:]])


def arrow_step(n_rest: int, live=None, basis=None):
    """``solve(system, λ) -> (dx, predicted)`` for :func:`~._lm.levenberg_marquardt`
    on per-track normal equations ``system = (blocks, gl)``: the step of
    :func:`arrow_solve` and its predicted decrease gᵀdx over the ``live`` parameters
    (all when None)."""

    def solve(system, lam):
        blocks, gl = system
        dx = arrow_solve(blocks, gl, lam, n_rest, basis)
        return dx, (dx if live is None else jnp.where(live, dx, 0.0)) @ flat_rhs(gl)

    return solve
