"""Robust fitting: iteratively reweighted least squares with a per-track outlier
test, and the consensus start over random subsets of tracks."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from ._frame import ReprojectionModel, _frame_lm, frame_parts, initial_bearings, rotation_guess
from ._lm import LM_CONVERGED, LM_UNSETTLED
from ._losses import Loss

# The median of |e|/σ for a 2-D Gaussian residual of std σ per coordinate (Rayleigh):
# σ̂ = median |e| / RAYLEIGH_MEDIAN is consistent for σ (1.4826·MAD is for 1-D data).
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
# A track is an outlier when the median of its normalised residuals |e|/σ̂ exceeds
# this: 3.0 is the 98.9 % point of an inlier's, so an inlier track of n frames is
# rejected only if half its frames lie in that 1.1 % tail (~1e-4 at n = 5).
REJECT_MEDIAN = 3.0
DEFAULT_ROBUST_ROUNDS = 4
# Relative tolerance of the fits whose result only seeds the next IRLS round (the
# weights move more than this between rounds); the last round uses ``rtol``.
ROUND_RTOL = 1e-6


def masked_median(v: Float[ArrayLike, "T N"], mask: Bool[ArrayLike, "T N"], axis: int | None = None):
    """The lower median of ``v`` over the finite ``mask`` entries (over all, or along
    ``axis``; NaN where there are none; NaN and ±inf entries are ignored): the smallest entry with at least half of them
    at or below it, by bisection on the count (40 halvings, to 1e-12 of the range,
    then the largest entry below the bound).
    Under vmap on the CPU this is several times faster than a sort (``nanmedian``)."""
    v = jnp.asarray(v)
    mask = jnp.asarray(mask) & jnp.isfinite(v)
    big = jnp.finfo(v.dtype).max
    lo = jnp.min(jnp.where(mask, v, big), axis=axis)
    hi = jnp.max(jnp.where(mask, v, -big), axis=axis)
    need = jnp.ceil(jnp.sum(mask, axis=axis) / 2.0)
    expand = (lambda a: a) if axis is None else (lambda a: jnp.expand_dims(a, axis))

    def halve(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        ok = jnp.sum(mask & (v <= expand(mid)), axis=axis) >= need
        return jnp.where(ok, lo, mid), jnp.where(ok, mid, hi)

    lo, hi = jax.lax.fori_loop(0, 40, halve, (lo, hi))
    med = jnp.max(jnp.where(mask & (v <= expand(hi)), v, -big), axis=axis)
    return jnp.where(need > 0, med, jnp.nan)


class _Robust(NamedTuple):
    weights: Array    # (T, N) IRLS weights, 0 where missing or rejected
    rejected: Array   # (N,) bool
    scale: Array      # σ̂ (px)
    track_stat: Array  # (N,) median |e|/σ̂ per track (0 for a track never observed)
    norm: Array       # (T, N) |e|/σ̂


def _robust_state(e, mask, rejected, loss: Loss, reject: float, pixel_std, n_fixed: int,
                  statistic: bool = True):
    """Scale, weights and outlier test from residuals ``e`` (T, N, 2). σ̂ is the
    median residual norm over the observations of the tracks not in ``rejected``
    (/RAYLEIGH_MEDIAN, times √(m/(m - P)) for the fitted parameters), or
    ``pixel_std``; the test uses it on every track, the weights exclude the
    rejected ones. Without ``statistic`` the per-track medians are not computed
    (``track_stat`` is 0): the test "median > threshold" is decided by counting
    (fewer than half the frames at or below the threshold), which is the same."""
    norm = jnp.sqrt(jnp.sum(e**2, axis=-1))
    active = mask & ~rejected[None, :]
    if pixel_std is None:
        med = masked_median(norm, active)
        m = 2.0 * jnp.sum(active)
        p = n_fixed + 2.0 * jnp.sum(jnp.any(active, axis=0))
        s = med / RAYLEIGH_MEDIAN * jnp.sqrt(m / jnp.maximum(m - p, 1.0))
        # Noise-free data: keep the weights defined (residuals at round-off).
        s = jnp.maximum(jnp.where(jnp.isfinite(s), s, 1.0), 1e-12)
    else:
        s = jnp.asarray(pixel_std, norm.dtype)
    r = norm / s
    rt, mt = r.T, mask.T   # frames minor: reduced along the fast axis
    if statistic:
        stat = masked_median(rt, mt, axis=1)
        stat = jnp.where(jnp.isfinite(stat), stat, 0.0)
    else:
        stat = jnp.zeros(r.shape[1], r.dtype)
    n_obs = jnp.sum(mt, axis=1)
    above = (jnp.sum(mt & (rt <= reject), axis=1) < jnp.ceil(n_obs / 2.0)) & (n_obs > 0)
    new_rejected = above if loss.robust else jnp.zeros_like(rejected)
    w = jnp.where(mask & ~new_rejected[None, :], loss.weights(r), 0.0)
    return _Robust(w, new_rejected, s, stat, r)


def _irls(x, fit, resid, refit, mask, loss: Loss, rounds: int, reject: float, pixel_std, n_fixed: int,
          rejected0=None):
    """Plain ML from ``x`` (over the tracks not in ``rejected0``, the consensus
    start's outliers, when given), then (robust losses) ``rounds`` rounds of: weights, scale
    and outlier test from the residuals, a weighted fit warm-started at the last
    one, and the bearings of rejected tracks refitted alone (so that the test of the
    next round sees them at their own best fit, and a track can come back).
    ``fit(x, w, rejected, final) -> (x, steps, code)`` (an :func:`_lm_code`; ``final``
    false: a fit whose result only seeds the next round, to a looser tolerance),
    ``resid(x) -> e (T, N, 2)``,
    ``refit(x, rejected) -> x``, or None where ``fit`` refits the rejected tracks'
    bearings itself (:func:`_frame_lm`). Returns ``(x, robust state at x with the rejected
    set the last fit used, steps, the last fit's code)``."""
    n = mask.shape[1]
    none = jnp.zeros(n, bool) if rejected0 is None else rejected0
    x, steps, conv = fit(x, (mask & ~none[None, :]).astype(x.dtype), none, jnp.asarray(not loss.robust))
    if not loss.robust:
        return x, _robust_state(resid(x), mask, none, loss, reject, pixel_std, n_fixed), steps, conv

    def body(carry, i):
        x, rejected, steps, _ = carry
        rob = _robust_state(resid(x), mask, rejected, loss, reject, pixel_std, n_fixed, statistic=False)
        x, st, cv = fit(x, rob.weights, rob.rejected, i == rounds - 1)
        x = x if refit is None else refit(x, rob.rejected)
        return (x, rob.rejected, steps + st, cv), None

    (x, rejected, steps, conv), _ = jax.lax.scan(body, (x, none, steps, conv), jnp.arange(rounds))
    rob = _robust_state(resid(x), mask, rejected, loss, reject, pixel_std, n_fixed)
    # Report the rejected set the last fit used; the test at x differs only if the
    # rounds had not settled: then the fit is not converged (LM_UNSETTLED).
    w = jnp.where(rejected[None, :], 0.0, jnp.where(mask, loss.weights(rob.norm), 0.0))
    conv = jnp.where((conv == LM_CONVERGED) & jnp.any(rob.rejected != rejected), LM_UNSETTLED, conv)
    return x, rob._replace(weights=w, rejected=rejected), steps, conv


def _refit_bearings(x, rejected, parts, n: int, iterations: int = 2):
    """Gauss-Newton on the bearings of the ``rejected`` tracks alone (intrinsics and
    every other track held): each is a 2-unknown problem of its own. ``parts(x) ->
    (h (N, 2, 2), g (N, 2))``, each track's Gauss-Newton matrix and right-hand side
    in its bearing (unit weights)."""

    def one(x, _):
        h, g = parts(x)
        dg = jnp.diagonal(h, axis1=1, axis2=2)
        h = h + jnp.eye(2, dtype=h.dtype)[None] * jnp.where(dg > 0, 1e-12 * dg, 1.0)[:, None, :]
        det = h[:, 0, 0] * h[:, 1, 1] - h[:, 0, 1] * h[:, 1, 0]
        d = jnp.stack([h[:, 1, 1] * g[:, 0] - h[:, 0, 1] * g[:, 1],
                       h[:, 0, 0] * g[:, 1] - h[:, 1, 0] * g[:, 0]], axis=-1) / det[:, None]
        d = jnp.where(rejected[:, None] & jnp.isfinite(d), d, 0.0)
        return x.at[4 : 4 + 2 * n].add(d.reshape(-1)), None

    return jax.lax.scan(one, x, None, length=iterations)[0]


# ---------------------------------------------------------------------------------
# The robust start: a consensus over random subsets of tracks

# Subsets drawn (plus the fit of every track), and tracks in each. With a third of
# the tracks on a moving object, 5 tracks are all static with probability
# 0.67^5 = 0.13, and 128 draws miss every such subset with probability 2e-8 (at half
# the tracks, 0.017). Below CONSENSUS_MIN_TRACKS there is nothing to vote with.
CONSENSUS_SUBSETS, CONSENSUS_SIZE, CONSENSUS_MIN_TRACKS = 128, 5, 10
CONSENSUS_STEPS = 30
CONSENSUS_BATCH = 8


def _subset_model(rotations, pixels, mask, ref, ts) -> ReprojectionModel:
    """A frame-rate model of some tracks with the rotations given (no gyro parameters)."""
    return ReprojectionModel(ts, jnp.zeros((ts.shape[0], 3), ts.dtype), pixels, mask, ref,
                             jnp.zeros((3, 1, 1), ts.dtype), rotations, 0)


def consensus_start(rotations: Float[Array, "T 3 3"], model, image_size, k_all: Float[Array, "4"]):
    """A start for the robust fit that does not trust every track (least median of
    squares over tracks). Each of ``CONSENSUS_SUBSETS`` random subsets of
    ``CONSENSUS_SIZE`` tracks (drawn in proportion to their observations, with a
    fixed key: the start is reproducible) is fitted from its own closed-form start
    (``CONSENSUS_STEPS`` Levenberg-Marquardt steps, the gyro as given at the start's
    rotations); its intrinsics are scored on every track, each track's bearing
    refitted, by the median over tracks of each track's median residual norm; the
    fit of all tracks from ``k_all`` is a candidate too. Returns the best
    intrinsics and the tracks whose median residual exceeds ``REJECT_MEDIAN`` times
    the best score's scale (the robust rounds start without them, and can take them
    back). With fewer than ``CONSENSUS_MIN_TRACKS`` tracks: ``k_all`` and none."""
    n = model.pixels.shape[1]
    if n < CONSENSUS_MIN_TRACKS:
        return k_all, jnp.zeros(n, bool)
    ts, pixels, mask, ref = model.ts, model.pixels, model.mask, model.ref
    full = _subset_model(rotations, pixels, mask, ref, ts)
    unit = mask.astype(pixels.dtype)

    def parts(xx):
        e, loc = frame_parts(full, xx)
        jb = loc[..., 4:6]
        return jnp.einsum("tnci,tncj->nij", jb, jb), jnp.einsum("tnci,tnc->ni", jb, e)

    def score(k):
        x = full.pack(k, initial_bearings(k, full))
        x = _refit_bearings(x, jnp.ones(n, bool), parts, n, iterations=3)
        e = full.residuals(x).reshape(pixels.shape)
        per_track = masked_median(jnp.sqrt(jnp.sum(e**2, axis=-1)).T, mask.T, axis=1)
        per_track = jnp.where(jnp.isfinite(per_track), per_track, jnp.inf)
        total = masked_median(per_track[None, :], jnp.any(mask, axis=0)[None, :])
        return jnp.where(jnp.isfinite(total) & jnp.all(jnp.isfinite(k)) & (k[0] > 0) & (k[1] > 0), total,
                         jnp.inf), per_track

    def subset_fit(ids):
        sub = _subset_model(rotations, pixels[:, ids], mask[:, ids], ref[ids], ts)
        k0 = rotation_guess(sub, image_size)
        x0 = sub.pack(k0, initial_bearings(k0, sub))
        x, _, _ = _frame_lm(sub, x0, sub.mask.astype(x0.dtype), CONSENSUS_STEPS, 1e-6, 1e-9)
        return x[:4]

    x0 = full.pack(k_all, initial_bearings(k_all, full))
    k_full = _frame_lm(full, x0, unit, CONSENSUS_STEPS, 1e-6, 1e-9)[0][:4]
    obs = jnp.sum(mask, axis=0).astype(pixels.dtype)
    keys = jax.random.split(jax.random.PRNGKey(0), CONSENSUS_SUBSETS)
    ids = jax.vmap(lambda kk: jax.random.choice(kk, n, (CONSENSUS_SIZE,), replace=False, p=obs / jnp.sum(obs)))(keys)
    # In batches of CONSENSUS_BATCH: vmapped whole, the scoring holds a (T, N, 2, 6)
    # local Jacobian per candidate (1.5 GB at 400 tracks x 301 frames).
    ks = jnp.concatenate([k_full[None], jax.lax.map(subset_fit, ids, batch_size=CONSENSUS_BATCH)])
    totals, per_track = jax.lax.map(score, ks, batch_size=CONSENSUS_BATCH)
    best = jnp.argmin(totals)
    scale = totals[best] / RAYLEIGH_MEDIAN
    rejected = per_track[best] > REJECT_MEDIAN * jnp.maximum(scale, 1e-12)
    # Keep at least half the tracks in: the rounds decide about the rest.
    return ks[best], rejected & (jnp.sum(rejected) <= n // 2)
