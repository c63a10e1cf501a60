"""Linear least squares on the paper's regression ẏ = W(p, ω) θ (eqs 14-15).

Derivatives are not taken from raw frame differences. Both sides are filtered by
the same stable filter F(s) = λ s / (s + λ) (a derivative low-passed at λ rad/s):

    F[y] = λ/(s+λ)[ẏ] = λ/(s+λ)[W] θ     (θ is constant, so it passes the filter).

Implemented on samples without differentiating anything: with g(t) = y(t) - y(t_s)
and G(t) = ∫_{t_s}^t W dt (trapezoid) from the start t_s of a segment in which the
pair is tracked, g = G θ holds exactly, so the same discrete first-order low-pass
H (pole exp(-λ h)) applied to both gives the filtered regression

    λ (g - H[g])  =  λ (G - H[G]) θ,

whose only approximation is the quadrature of W (piecewise cubic through the
frames, so noise-free data give θ to ~1e-8 relative at 30 fps). Pairs (r, i) of tracks play the
roles of point 1 and point i of eq 13 (any pair obeys eq 15), so tracks that drop
out, including track 1, only remove rows; a segment restarts when a pair is lost.
With a measured ωz, eq 11's roll terms add (fx/fy) Δy ωz and -(fy/fx) Δx ωz, which
are linear in two extra unknowns (fx/fy, fy/fx) estimated alongside θ.

The result is a cheap closed form. It is biased by pixel noise (W is built from
noisy pixels) and seeds or cross-checks :func:`calibrate_batch`."""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._camera import intrinsics_from_theta
from ._errors import CamobsInputError
from ._interp import lagrange_weights as _lagrange_weights
from ._recording import Recording, is_traced
from ._regressor import regressor
from ._results import RESULTS, judge, raise_if_failed

DEFAULT_BANDWIDTH = 2.0  # λ, rad/s; see the docstring of calibrate_linear
# Tikhonov weight on the Jacobi-scaled unknowns: keeps unexcited columns (ωz = 0) at 0.
RIDGE = 1e-10


def pair_indices(n_tracks: int) -> np.ndarray:
    """Track pairs (r, i) used as (reference, point): all pairs up to 8 tracks, else
    each track with the next 4 (cyclically), 4N pairs."""
    if n_tracks <= 8:
        return np.array(list(itertools.combinations(range(n_tracks), 2)), dtype=int)
    return np.array([(i, (i + s) % n_tracks) for s in range(1, 5) for i in range(n_tracks)], dtype=int)


class LinearResult(eqx.Module):
    """Result of :func:`calibrate_linear`: ``intrinsics`` [fx, fy, u0, v0] (u0, v0
    from the fx row of θ), ``theta`` (6,), ``principal_point_alt`` (u0, v0) from the
    fy row, ``roll_ratios`` (fx/fy, fy/fx) estimated from ωz (0 without ωz),
    ``residual_rms`` of the filtered regression (px/s), ``num_rows`` used, ``result``
    (:class:`~camobs_jax._results.RESULTS`: lineax's code, ``non_finite`` for a
    non-finite θ, ``implausible`` for 1/fx or 1/fy <= 0), ``valid`` (θ finite with
    1/fx, 1/fy > 0)."""

    intrinsics: Float[Array, "4"]
    theta: Float[Array, "6"]
    principal_point_alt: Float[Array, "2"]
    roll_ratios: Float[Array, "2"]
    residual_rms: Float[Array, ""]
    num_rows: Int[Array, ""]
    result: RESULTS
    valid: Bool[Array, ""]

    @property
    def successful(self) -> Bool[Array, "*batch"]:
        return self.result == RESULTS.successful


def _pair_regressor(pixels, omega, pairs, with_roll: bool):
    """W (P, 2, C) and y (P, 2) of every pair at one frame."""
    pts = pixels[pairs]  # (P, 2, 2): (reference, point)
    w = jax.vmap(lambda p: regressor(p, omega[:2]))(pts)
    y = pts[:, 1] - pts[:, 0]
    if with_roll:
        zero = jnp.zeros_like(y[:, 0])
        roll = jnp.stack(
            [jnp.stack([y[:, 1] * omega[2], zero], -1), jnp.stack([zero, -y[:, 0] * omega[2]], -1)],
            axis=1,
        )
        w = jnp.concatenate([w, roll], axis=-1)
    return w, y


# 3-point Gauss-Legendre on [0, 1]: exact for the cubic rule below.
_GAUSS_X = np.array([0.5 - np.sqrt(0.15), 0.5, 0.5 + np.sqrt(0.15)])
_GAUSS_W = np.array([5.0, 8.0, 5.0]) / 18.0


def interval_integrals(ts, w, valid):
    """∫ W dt over every frame interval (T-1, ...): the cubic through frames
    j-1..j+2 (one-sided at the ends) where the pair is tracked in all four (error
    O(h⁵) per interval), else the trapezoid (O(h³)); ``valid`` (T, P)."""
    n = ts.shape[0]
    j = jnp.arange(n - 1)
    h = ts[1:] - ts[:-1]
    trap = 0.5 * h[:, None, None, None] * (w[:-1] + w[1:])
    if n < 4:
        return trap
    idx = jnp.clip(j - 1, 0, n - 4)[:, None] + jnp.arange(4)[None, :]
    t_eval = ts[:-1, None] + h[:, None] * _GAUSS_X[None, :]
    basis = jax.vmap(_lagrange_weights)(ts[idx], t_eval)  # (T-1, 3, 4)
    quad = h[:, None] * jnp.einsum("g,kgi->ki", _GAUSS_W, basis)  # (T-1, 4)
    cubic = jnp.einsum("ki,kipac->kpac", quad, w[idx])
    ok = jnp.all(valid[idx], axis=1)  # (T-1, P): tracked at all four stencil frames
    return jnp.where(ok[:, :, None, None], cubic, trap)


def filtered_regression(tracks: Recording, bandwidth, pairs: Int[ArrayLike, "P 2"]):
    """Rows (lhs (T-1, P, 2), rhs (T-1, P, 2, C), weight (T-1, P)) of the filtered
    regression in the module docstring, one per frame after the first."""
    with_roll = tracks.has_omega_z
    w, y = jax.vmap(lambda p, o: _pair_regressor(p, o, jnp.asarray(pairs), with_roll))(
        tracks.pixels, tracks.omega)
    valid = tracks.mask[:, pairs[:, 0]] & tracks.mask[:, pairs[:, 1]]  # (T, P)
    integrals = interval_integrals(tracks.ts, w, valid)
    lam = jnp.asarray(bandwidth, float)
    alpha = jnp.exp(-lam * jnp.diff(tracks.ts))

    def step(carry, inp):
        y_start, g_int, g_f, big_f, v_prev = carry
        i_k, y_k, v_k, a = inp
        go = (v_k & v_prev)[:, None]
        # A pair lost for a frame restarts its segment: g = G θ holds within one.
        g_int = jnp.where(go[..., None], g_int + i_k, 0.0)
        y_start = jnp.where(go, y_start, y_k)
        g = y_k - y_start
        g_f = jnp.where(go, a * g_f + (1 - a) * g, 0.0)
        big_f = jnp.where(go[..., None], a * big_f + (1 - a) * g_int, 0.0)
        out = (lam * (g - g_f), lam * (g_int - big_f), go[:, 0])
        return (y_start, g_int, g_f, big_f, v_k), out

    init = (y[0], jnp.zeros_like(w[0]), jnp.zeros_like(y[0]), jnp.zeros_like(w[0]), valid[0])
    _, (lhs, rhs, weight) = jax.lax.scan(step, init, (integrals, y[1:], valid[1:], alpha))
    return lhs, rhs, weight


@eqx.filter_jit
def _linear(tracks: Recording, bandwidth, pairs: Int[ArrayLike, "P 2"]):
    lhs, rhs, weight = filtered_regression(tracks, bandwidth, pairs)
    n_cols = rhs.shape[-1]
    wt = weight.astype(float)[..., None]
    a = (rhs * wt[..., None]).reshape(-1, n_cols)
    b = (lhs * wt).reshape(-1)
    # Jacobi scaling: θ's columns differ by ~1e5 in raw pixels (cond ~1e9).
    d = jnp.sqrt(jnp.sum(a**2, axis=0))
    d = jnp.where(d > 0, d, 1.0)
    a_aug = jnp.concatenate([a / d[None, :], np.sqrt(RIDGE) * jnp.eye(n_cols)])
    b_aug = jnp.concatenate([b, jnp.zeros(n_cols)])
    sol = lx.linear_solve(lx.MatrixLinearOperator(a_aug), b_aug, lx.QR(), throw=False)
    params = sol.value / d
    theta = params[:6]
    k, alt = intrinsics_from_theta(theta)
    roll = params[6:8] if n_cols == 8 else jnp.zeros(2)
    n_rows = 2 * jnp.sum(weight)
    rms = jnp.sqrt(jnp.sum((a @ params - b) ** 2) / jnp.maximum(n_rows, 1))
    valid = jnp.all(jnp.isfinite(theta)) & (theta[0] > 0) & (theta[3] > 0)
    result = judge(sol.result, theta, k)
    result = RESULTS.where((result == RESULTS.successful) & ~valid, RESULTS.implausible, result)
    return LinearResult(k, theta, alt, roll, rms, n_rows, result, valid)


def calibrate_linear(tracks: Recording, *, bandwidth: float | Float[ArrayLike, ""] = DEFAULT_BANDWIDTH,
                     throw: bool = True) -> LinearResult:
    """Closed-form intrinsics from the filtered regression of eq 14-15 (module
    docstring), solved by ``lineax.QR`` after Jacobi column scaling.

    ``bandwidth`` λ (rad/s) is the filter's corner: low λ averages pixel noise
    (the left side carries ~λσ of noise per row), high λ shortens the memory over
    which W is integrated. The default 2 rad/s sits just above the paper's rates
    (0.8, 1.6 rad/s). Jit/vmap friendly (``eqx.filter_vmap``); check
    ``result.successful``. With ``throw`` (concrete calls only) an unsuccessful
    result raises ``EstimationError``."""
    if not isinstance(bandwidth, jax.core.Tracer) and not (np.isfinite(bandwidth) and float(bandwidth) > 0):
        raise CamobsInputError(f"bandwidth λ must be a finite number > 0 rad/s, got {bandwidth!r}")
    res = _linear(tracks, bandwidth, pair_indices(tracks.n_points))
    if throw and not is_traced(tracks, bandwidth):
        raise_if_failed(res.result, "calibrate_linear")
    return res
