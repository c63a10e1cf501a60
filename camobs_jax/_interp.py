"""Polynomial interpolation of sampled rates, written once for the batch fits, the
bound and the linear fit: the Lagrange basis, and the gyro rates at the RK4 stage
times of each frame interval (at the frame times, or from a stream of its own).

The rates are interpolated by the quintic through the ``STENCIL`` = 6 samples nearest
each point (error O(h⁶): the rotations of the paper's motion at 30 fps are then exact
to ~1e-11 rad, where a cubic leaves 2e-8 rad and linear interpolation 1e-5 rad)."""

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

# Samples per interpolating polynomial of the gyro rates (degree STENCIL - 1).
STENCIL = 6


def lagrange_basis(nodes: Sequence, t: Float[ArrayLike, "*M"]) -> list[Float[Array, "*M"]]:
    """The Lagrange basis through ``nodes`` at ``t``: one weight per node (``t``
    broadcast against each node, so a node may be an array: one stencil per column,
    the structure-of-arrays form of :func:`frame_stage_rates`)."""
    out = []
    for i in range(len(nodes)):
        w = jnp.ones_like(t)
        for m in range(len(nodes)):
            if m != i:
                w = w * (t - nodes[m]) * (1.0 / (nodes[i] - nodes[m]))
        out.append(w)
    return out


def lagrange_weights(nodes: Float[ArrayLike, " S"], t: Float[ArrayLike, " *M"]) -> Float[Array, "*M S"]:
    """Weights (M, S) of the Lagrange polynomial through ``nodes`` (S,) at each of ``t`` (M,)
    (or (S,) for a scalar ``t``): ``weights @ values`` interpolates."""
    return jnp.stack(lagrange_basis([nodes[i] for i in range(nodes.shape[0])], t), axis=-1)


def stage_fractions(substeps: int) -> Float[Array, " R"]:
    """The RK4 stage points j/(2S), j = 0..2S, of an interval with S steps."""
    return jnp.arange(2 * substeps + 1) / (2 * substeps)


def frame_stage_rates(ts: Float[ArrayLike, " T"], omega: Float[ArrayLike, "T 3"], substeps: int):
    """ω at the RK4 stage times t_k + j h_k/(2S) of every frame interval from the
    samples at the frame times themselves, as 3 arrays (ωx, ωy, ωz), each (R, T-1)
    with the intervals minor (vectorised along them), by the quintic through the 6
    samples nearest the interval (one-sided at the ends)."""
    n = ts.shape[0]
    size = min(STENCIL, n)
    om_t = jnp.transpose(omega)
    if size == STENCIL:
        # Interval k reads samples start_k + i, start_k = clip(k - 2, 0, n - 6): a slice
        # of the samples padded by 2 at each end (static, where a gather under vmap is
        # several times slower on the CPU).
        def window(v, i):
            return jnp.pad(v[..., i : i + n - 5], [(0, 0)] * (v.ndim - 1) + [(2, 2)], mode="edge")
    else:
        k = jnp.arange(n - 1)
        start = jnp.clip(k - (size // 2 - 1), 0, n - size)

        def window(v, i):
            return v[..., start + i]

    om = [window(om_t, i) for i in range(size)]                      # size × (3, T-1)
    t_eval = ts[None, :-1] + (ts[1:] - ts[:-1])[None, :] * stage_fractions(substeps)[:, None]   # (R, T-1)
    basis = lagrange_basis([window(ts, i)[None, :] for i in range(size)], t_eval)
    return [sum(w * o[a][None, :] for w, o in zip(basis, om)) for a in range(3)]


def _stencil_start(gt, t):
    """First sample of the ``STENCIL`` around each time ``t`` (held inside the stream)."""
    n_s = gt.shape[0]
    size = min(STENCIL, n_s)
    return jnp.clip(jnp.searchsorted(gt, t, side="right") - size // 2, 0, n_s - size), size


def rates_at(gt: Float[Array, " G"], rates: Float[Array, "G 3"], t: Float[Array, "*M"]) -> Float[Array, "*M 3"]:
    """The rates at times ``t`` (any shape) by the Lagrange polynomial through the
    ``STENCIL`` samples around each (as :func:`stage_weights`)."""
    t = jnp.clip(t, gt[0], gt[-1])   # held at the ends, as stage_weights
    st, size = _stencil_start(gt, t)
    idx = st[..., None] + jnp.arange(size).reshape((1,) * st.ndim + (size,))
    flat_nodes, flat_t = gt[idx].reshape(-1, size), t.reshape(-1)
    lw = jax.vmap(lagrange_weights)(flat_nodes, flat_t).reshape(idx.shape)
    return jnp.einsum("...s,...sa->...a", lw, rates[idx])


def stage_weights(ts, gt, delta, substeps: int, window: int):
    """For each frame interval: the window start ``w0`` (T-1,) and the weights
    (T-1, 2S+1, W) that give the rates at its RK4 stage times t_k + δ + j h_k/(2S)
    from the window's samples of a stream at times ``gt``. Differentiable in δ."""
    n_s = gt.shape[0]
    tau = ts[:-1, None] + delta + (ts[1:] - ts[:-1])[:, None] * stage_fractions(substeps)[None, :]
    # Beyond the stream the rate is held at its end sample: a degree-5 polynomial
    # extrapolated even ten samples out multiplies the gyro's noise by ~1e3.
    tau = jnp.clip(tau, gt[0], gt[-1])
    st, size = _stencil_start(gt, tau)
    nodes = gt[st[..., None] + jnp.arange(size)[None, None, :]]
    lw = jax.vmap(jax.vmap(lagrange_weights))(nodes, tau)  # (T-1, 2S+1, size)
    w0 = jnp.clip(st[:, 0], 0, n_s - window)
    off = st - w0[:, None]
    onehot = (off[..., None, None] + jnp.arange(size)[None, None, :, None]) == jnp.arange(window)[None, None, None, :]  # (T-1,2S+1,size,W)
    wts = jnp.einsum("kjs,kjsw->kjw", lw, onehot.astype(lw.dtype))
    return w0, wts
