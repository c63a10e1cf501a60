"""The fit with a gyro stream of its own: time offset, raw gyro, gyro noise (the
model of :mod:`camobs_jax._batch._gyro_model`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from .._camera import Pinhole
from .._imu import cayley
from .._recording import Recording
from .._results import judge
from ._covariance import _bias_std, _covariance_pieces, _info_inverse, _robust_covariance, _rot_std
from ._eliminate import cct, eliminate
from ._frame import initial_bearings, rotation_guess
from ._gyro_model import GyroReprojectionModel
from ._lm import LM_CONVERGED, LM_UNSETTLED, _lm_code, _lm_result
from ._losses import robust_weights
from ._normal import _jacobi_solve, _with_unit_diagonal, arrow_solve, place_blocks
from ._result import BatchResult
from ._robust import (
    DEFAULT_ROBUST_ROUNDS,
    REJECT_MEDIAN,
    ROUND_RTOL,
    _irls,
    _refit_bearings,
    _robust_state,
    consensus_start,
)


class _LMState(eqx.Module):
    x: Array
    u: Array
    lam: Array
    cost: Array
    steps: Array
    converged: Array
    failed: Array
    schur: Array
    y_theta: Array
    chol: Array


def _lm(model, x, u, w, wg, noisy: bool, max_steps: int, tol=1e-12, lam0: float = 1e-4, obs_w=None):
    """Levenberg-Marquardt on -log L (:mod:`camobs_jax._batch._gyro_model`). Without gyro noise
    over θ alone (u = the readings), damping λ·diag(H). With it over (θ, u): each step
    eliminates u exactly (Schur complement, Woodbury form) and damps the reduced
    system, S + λ·diag(S) (u is then solved given the θ step; its block is strongly
    convex through the gyro term). It stops when the predicted decrease of the damped
    Gauss-Newton model, times (1 + λ), is below ``tol``·cost (a minimum to that
    accuracy: converged), and fails when λ overflows 1e14 or a step is not finite
    (``converged``/``failed``; :func:`_lm_code`). The state
    keeps the last reduced system (S, Y_θ, K's factor) for the covariance.
    ``obs_w`` (T, N) weights each observation's pixel rows (robust IRLS; 0 drops it)."""
    u_meas = model.measured_u()
    p = x.shape[0]
    floor = 0.5 * w * 1e-18 * model.n_observations
    sw = None if obs_w is None else jnp.repeat(jnp.sqrt(obs_w).reshape(-1), 2)

    def weighted(r):
        return r if sw is None else r * sw

    def cost_of(xx, uu):
        r = weighted(model.residuals(xx, uu))
        c = 0.5 * w * jnp.sum(r**2)
        return c + 0.5 * wg * jnp.sum((u_meas - uu) ** 2) if noisy else c

    def step(st: _LMState):
        if noisy:
            lin = model.linearize(st.x, st.u, structured=True)
            if obs_w is not None:
                q = jnp.sqrt(obs_w)[..., None]
                lin = lin._replace(e=lin.e * q, jac=lin.jac * q[..., None], a=lin.a * q[..., None])
            el = eliminate(lin, u_meas - st.u, w, wg, cc=cct(lin, u.size, model.band), band=model.band)
            # A rejected or never observed track's bearing has all-zero rows and
            # columns in S (weight 0): unit diagonal there, so the solve exists
            # (its step is 0); the raw S is kept for the covariance.
            sch = el.schur
            su = _with_unit_diagonal(sch)
            dx = _jacobi_solve(su + st.lam * jnp.diag(jnp.diag(su)), el.rhs)
            du = (el.y[:, p] - el.y[:, :p] @ dx).reshape(st.u.shape)
            predicted = dx @ el.grad + du.reshape(-1) @ el.grad_u
            keep = (sch, el.y[:, :p], el.chol)
        else:
            loc = model.local_jacobian(st.x, st.u)
            e = model.residuals(st.x, st.u).reshape(model.pixels.shape)
            if obs_w is not None:
                q = jnp.sqrt(obs_w)[..., None]
                loc, e = loc * q[..., None], e * q
            blocks, gl = w * jnp.einsum("tnci,tncj->nij", loc, loc), w * jnp.einsum("tnci,tnc->ni", loc, e)
            dx = arrow_solve(blocks, gl, st.lam, model.n_rest)
            g = jnp.concatenate([gl[:, :4].sum(0), gl[:, 4:6].reshape(-1), gl[:, 6:].sum(0)])
            du = jnp.zeros_like(st.u)
            predicted = dx @ g
            keep = (st.schur, st.y_theta, st.chol)
        xn, un = st.x + dx, st.u + du
        cn = cost_of(xn, un)
        ok = jnp.isfinite(cn) & (cn <= st.cost)
        # A step rejected by rounding at the minimum ends the loop here instead of
        # raising λ without end; ``floor`` is the cost of a 1e-9 px rms misfit (the
        # round-off level of noise-free data).
        # λ overflowing (or a non-finite step) is a failure, not a minimum.
        converged = (1.0 + st.lam) * predicted <= tol * st.cost + floor
        failed = ~converged & ((st.lam > 1e14) | ~jnp.all(jnp.isfinite(dx)) | ~jnp.all(jnp.isfinite(du)))
        return _LMState(jnp.where(ok, xn, st.x), jnp.where(ok, un, st.u),
                        jnp.where(ok, jnp.maximum(st.lam / 5, 1e-12), st.lam * 8), jnp.where(ok, cn, st.cost),
                        st.steps + 1, converged, failed, *keep)

    n_k = 3 * (model.ts.shape[0] - 1) if noisy else 1
    st = _LMState(x, u, jnp.asarray(lam0), cost_of(x, u), jnp.asarray(0), jnp.asarray(False), jnp.asarray(False),
                  jnp.zeros((p, p), x.dtype), jnp.zeros((u.size if noisy else 1, p), x.dtype),
                  jnp.zeros((n_k, n_k), x.dtype))
    return jax.lax.while_loop(lambda s: ~(s.converged | s.failed) & (s.steps < max_steps), step, st)


@eqx.filter_jit
def _fit_general(model, k0, image_size, max_steps: int, pixel_std, gyro_std, noisy: bool,
                 estimate_gyro_std: bool, outer_steps: int, loss: str = "linear", c: float = 1.0,
                 rounds: int = DEFAULT_ROBUST_ROUNDS, reject: float = REJECT_MEDIAN, dist0=None, readout0=0.0):
    k_start = rotation_guess(model, image_size) if k0 is None else k0
    rejected0 = None
    if loss != "linear":
        k_start, rejected0 = consensus_start(model.rotations0, model, image_size, k_start)
    dist0 = jnp.zeros(model.n_dist) if dist0 is None else jnp.asarray(dist0, float)
    x = model.pack(k_start, initial_bearings(k_start, model, model.lens(k_start, dist0)), dist=dist0,
                   readout=readout0)
    m_obs = model.n_observations
    u = model.measured_u()
    n = model.n_points
    shape = model.pixels.shape
    robust = loss != "linear"

    def fit(xx, wt, _rejected, final):
        # θ with the gyro as exact: the whole fit without gyro noise, the start with it.
        st = _lm(model, xx, u, 1.0, 1.0, False, max_steps, jnp.where(final, 1e-14, ROUND_RTOL), 1e-3,
                 obs_w=wt if robust else None)
        return st.x, st.steps, _lm_code(st.converged, st.failed)

    def bearing_parts(xx):
        jb = model.local_jacobian(xx)[..., 4:6]   # (T, N, 2, 2): track n's own columns
        e = model.residuals(xx).reshape(shape)
        return jnp.einsum("tnci,tncj->nij", jb, jb), jnp.einsum("tnci,tnc->ni", jb, e)

    x, rob, steps, conv = _irls(
        x, fit, lambda xx: model.residuals(xx).reshape(shape),
        lambda xx, rej: _refit_bearings(xx, rej, bearing_parts, n),
        model.mask, loss, c, rounds, reject, pixel_std, model.n_params - 2 * n, rejected0)
    inlier = (model.mask & ~rob.rejected[None, :]) if robust else model.mask
    n_params = model.n_params - 2 * jnp.sum(~jnp.any(inlier, axis=0))
    m_in = 2 * jnp.sum(inlier)
    r = model.residuals(x)
    if robust:
        sigma2 = rob.scale**2
    else:
        sigma2 = (jnp.sum(r**2) / jnp.maximum(m_obs - model.n_params, 1) if pixel_std is None
                  else jnp.asarray(pixel_std, float) ** 2)
    if not noisy:
        loc = model.local_jacobian(x)

        def normal(j, w):
            return place_blocks(jnp.einsum("tnci,tn,tncj->nij", j, w, j), None, n, model.n_rest)

        if robust:
            cov = _robust_covariance(loc, r.reshape(shape), rob, loss, c, n_params, normal)
        else:
            cov = sigma2 * _info_inverse(normal(loc, model.mask.astype(loc.dtype)))
        sg2 = jnp.zeros((), x.dtype)
    else:
        sg2 = jnp.asarray(gyro_std, float) ** 2
        n_u, n_p = u.size, x.shape[0]
        # Variance components (Helmert / Förstner): fit at (σ², σ_g²), then set each to
        # SSR/(m - r) of its group (r its redundancy share), ``outer_steps`` times; the
        # result is that of the last fit, its covariance at the weights it used. With a
        # robust loss the pixel weights are the final IRLS weights (held) over σ̂², σ̂
        # the robust scale (not re-estimated: weighted residuals understate it).
        wt = rob.weights if robust else None
        n_outer = outer_steps if ((pixel_std is None and not robust) or estimate_gyro_std) else 1

        def outer(carry, _):
            x, u, sigma2, sg2, steps, _, _, _ = carry
            st = _lm(model, x, u, 1.0 / sigma2, 1.0 / sg2, True, max_steps, obs_w=wt)
            cov, r_g = _covariance_pieces(st, 1.0 / sg2)
            ssr_p = jnp.sum(model.residuals(st.x, st.u) ** 2)
            ssr_g = jnp.sum((model.measured_u() - st.u) ** 2)
            s2 = ssr_p / jnp.maximum(m_obs - (n_p + n_u - r_g), 1.0) if (pixel_std is None and not robust) \
                else sigma2
            g2 = ssr_g / jnp.maximum(n_u - r_g, 1.0) if estimate_gyro_std else sg2
            return (st.x, st.u, s2, g2, steps + st.steps, _lm_code(st.converged, st.failed), cov,
                    (sigma2, sg2)), None

        p = model.n_params
        carry = (x, u, sigma2, sg2, steps, conv, jnp.zeros((p, p), x.dtype), (sigma2, sg2))
        carry, _ = jax.lax.scan(outer, carry, None, length=n_outer)
        irls_code = conv
        x, u, _, _, steps, conv, cov, (sigma2, sg2) = carry
        conv = jnp.where((irls_code == LM_UNSETTLED) & (conv == LM_CONVERGED), LM_UNSETTLED, conv)
        r = model.residuals(x, u)
        if robust:   # the weights at the final θ, u (the rejected set held)
            held = rob.rejected
            rob = _robust_state(r.reshape(shape), model.mask, held, loss, c, reject, pixel_std, model.n_params - 2 * n)
            w = jnp.where(held[None, :] | ~model.mask, 0.0, robust_weights(rob.norm, loss, c))
            rob = rob._replace(weights=w, rejected=held)
    ssr = jnp.sum(jnp.where(inlier[..., None], r.reshape(shape), 0.0) ** 2)
    k, ab, bias, offset = model.unpack(x)
    phi = model.imu_phi(x)
    std = jnp.sqrt(jnp.diag(cov)[:4])
    result = judge(_lm_result(conv), k, std)
    zero = jnp.zeros((), x.dtype)
    var = jnp.diag(cov)
    i_dist = model.index("dist")
    return BatchResult(
        intrinsics=k, covariance=cov[:4, :4], std=std,
        bearings=model.bearings_at_reference(x, u), gyro_bias=bias, full_covariance=cov,
        residuals=r.reshape(shape), residual_rms=jnp.sqrt(ssr / jnp.maximum(m_in, 1)),
        noise_std=jnp.sqrt(sigma2), num_steps=steps, result=result, initial_intrinsics=k_start,
        gyro_bias_std=_bias_std(cov, 4 + 2 * n, model.n_bias), time_offset=offset,
        time_offset_std=jnp.sqrt(var[model.index("offset")]) if model.estimate_offset else zero,
        gyro_std=jnp.sqrt(sg2),
        gyro_rates=model.body_rates(u, bias, phi), weights=rob.weights, rejected_tracks=rob.rejected,
        track_residual=rob.track_stat, imu_rotation=cayley(phi),
        imu_rotation_std=_rot_std(cov, 4 + 2 * n + model.n_bias, model.n_rot),
        distortion=model.distortion(x), distortion_std=jnp.sqrt(var[i_dist : i_dist + model.n_dist]),
        readout=model.readout(x),
        readout_std=jnp.sqrt(var[model.index("readout")]) if model.estimate_readout else zero,
        distortion_model=model.lens.name,
    )


@eqx.filter_jit
def _build_general(tracks: Recording, stream, n_bias: int, estimate_offset: bool, substeps, offset0, n_rot=0,
                   lens=Pinhole, estimate_readout: bool = False):
    return GyroReprojectionModel.build(tracks.ts, tracks.pixels, tracks.mask, stream, n_bias=n_bias,
                                       estimate_offset=estimate_offset, substeps=substeps, offset0=offset0,
                                       n_rot=n_rot, lens=lens, estimate_readout=estimate_readout,
                                       height=float(tracks.image_size[1]))
