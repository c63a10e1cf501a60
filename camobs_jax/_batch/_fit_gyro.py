"""The fit with a gyro stream of its own: time offset, raw gyro, gyro noise (the
model of :mod:`camobs_jax._batch._gyro_model`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._camera import Pinhole
from .._imu import cayley
from .._recording import Recording
from .._results import judge
from ._constraints import basis, constrained_start, expand_covariance, full_basis, reduce
from ._covariance import _bias_std, _covariance_pieces, _info_inverse, _robust_covariance, _rot_std
from ._eliminate import cct, eliminate
from ._frame import initial_bearings, rotation_guess
from ._gyro_model import GyroReprojectionModel
from ._lm import LM_CONVERGED, LM_UNSETTLED, _lm_result, levenberg_marquardt
from ._losses import Linear, Loss
from ._normal import _jacobi_solve, _with_unit_diagonal, arrow_step, place_blocks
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


def _lm(model, x, u, w, wg, noisy: bool, max_steps: int, tol=1e-12, lam0: float = 1e-4, obs_w=None, basis=None):
    """Levenberg-Marquardt (:func:`~._lm.levenberg_marquardt`) on -log L
    (:mod:`camobs_jax._batch._gyro_model`). Without gyro noise over θ alone (u = the
    readings), on the per-track normal equations (:func:`~._normal.arrow_step`). With
    it over (θ, u): each linearisation eliminates u exactly (Schur complement,
    Woodbury form: :func:`~._eliminate.eliminate`) and the step damps the reduced
    system, S + λ·diag(S) (u is then solved given the θ step; its block is strongly
    convex through the gyro term). It stops when the predicted decrease of the damped
    Gauss-Newton model, times (1 + λ), is below ``tol``·cost (+ ``floor``, the cost
    of a 1e-9 px rms misfit: a step refused by rounding at the minimum ends the loop
    instead of raising λ without end). The state's ``z`` is (θ, u) and its
    ``system`` the reduced system at the solution (for the covariance); without
    gyro noise ``z`` is θ. ``obs_w`` (T, N) weights each observation's pixel rows
    (robust IRLS; 0 drops it). ``basis`` T (G × F): the shared parameters move as
    T φ (:mod:`._constraints`; None: all free)."""
    u_meas = model.measured_u()
    tf = None if basis is None else full_basis(basis, model.n_points)   # the shared parameters as T φ
    p = x.shape[0]
    floor = 0.5 * w * 1e-18 * model.n_observations
    q = None if obs_w is None else jnp.sqrt(obs_w)[..., None]

    if not noisy:
        def linearize(xx):
            loc = model.local_jacobian(xx, u)
            e = model.residuals(xx, u).reshape(model.pixels.shape)
            if q is not None:
                loc, e = loc * q[..., None], e * q
            blocks, gl = w * jnp.einsum("tnci,tncj->nij", loc, loc), w * jnp.einsum("tnci,tnc->ni", loc, e)
            return 0.5 * w * jnp.sum(e**2), (blocks, gl)

        return levenberg_marquardt(linearize, arrow_step(model.n_rest, basis=basis), x, max_steps=max_steps, rtol=tol,
                                   floor=floor, lam0=lam0)

    def linearize(z):
        xx, uu = z
        lin = model.linearize(xx, uu, structured=True)
        if q is not None:
            lin = lin._replace(e=lin.e * q, jac=lin.jac * q[..., None], a=lin.a * q[..., None])
        el = eliminate(lin, u_meas - uu, w, wg, cc=cct(lin, u.size, model.band), band=model.band)
        return 0.5 * w * jnp.sum(lin.e**2) + 0.5 * wg * jnp.sum((u_meas - uu) ** 2), el

    def solve(el, lam):
        # A rejected or never observed track's bearing has all-zero rows and
        # columns in S (weight 0): unit diagonal there, so the solve exists
        # (its step is 0); the raw S is kept for the covariance.
        s, rhs = (el.schur, el.rhs) if tf is None else (reduce(el.schur, tf), jnp.asarray(tf).T @ el.rhs)
        su = _with_unit_diagonal(s)
        dx = _jacobi_solve(su + lam * jnp.diag(jnp.diag(su)), rhs)
        dx = dx if tf is None else jnp.asarray(tf, dx.dtype) @ dx
        du = (el.y[:, p] - el.y[:, :p] @ dx).reshape(u.shape)
        return (dx, du), dx @ el.grad + du.reshape(-1) @ el.grad_u

    return levenberg_marquardt(linearize, solve, (x, u), max_steps=max_steps, rtol=tol, floor=floor, lam0=lam0)


@eqx.filter_jit
def _fit_general(model, k0, image_size, max_steps: int, pixel_std, gyro_std, noisy: bool,
                 estimate_gyro_std: bool, outer_steps: int, loss: Loss = Linear(),
                 rounds: int = DEFAULT_ROBUST_ROUNDS, reject: float = REJECT_MEDIAN, dist0=None, readout0=0.0,
                 square_pixels: bool = False, fix: tuple[str, ...] = ()):
    k_start = k_given = rotation_guess(model, image_size) if k0 is None else k0
    rejected0 = None
    if loss.robust:
        k_start, rejected0 = consensus_start(model.rotations0, model, image_size, k_start)
    k_start = constrained_start(k_start, k_given, square_pixels, fix)
    t = basis(model, square_pixels, fix)
    tf = None if t is None else full_basis(t, model.n_points)
    n_held = 0 if t is None else t.shape[0] - t.shape[1]
    dist0 = jnp.zeros(model.n_dist) if dist0 is None else jnp.asarray(dist0, float)
    x = model.pack(k_start, initial_bearings(k_start, model, model.lens(k_start, dist0)), dist=dist0,
                   readout=readout0)
    m_obs = model.n_observations
    u = model.measured_u()
    n = model.n_points
    shape = model.pixels.shape
    robust = loss.robust

    def fit(xx, wt, _rejected, final):
        # θ with the gyro as exact: the whole fit without gyro noise, the start with it.
        st = _lm(model, xx, u, 1.0, 1.0, False, max_steps, jnp.where(final, 1e-14, ROUND_RTOL), 1e-3,
                 obs_w=wt if robust else None, basis=t)
        return st.z, st.steps, st.code

    def bearing_parts(xx):
        jb = model.local_jacobian(xx)[..., 4:6]   # (T, N, 2, 2): track n's own columns
        e = model.residuals(xx).reshape(shape)
        return jnp.einsum("tnci,tncj->nij", jb, jb), jnp.einsum("tnci,tnc->ni", jb, e)

    x, rob, steps, conv = _irls(
        x, fit, lambda xx: model.residuals(xx).reshape(shape),
        lambda xx, rej: _refit_bearings(xx, rej, bearing_parts, n),
        model.mask, loss, rounds, reject, pixel_std, model.n_params - 2 * n - n_held, rejected0)
    inlier = (model.mask & ~rob.rejected[None, :]) if robust else model.mask
    n_free = model.n_params - n_held
    n_params = n_free - 2 * jnp.sum(~jnp.any(inlier, axis=0))
    m_in = 2 * jnp.sum(inlier)
    r = model.residuals(x)
    if robust:
        sigma2 = rob.scale**2
    else:
        sigma2 = (jnp.sum(r**2) / jnp.maximum(m_obs - n_free, 1) if pixel_std is None
                  else jnp.asarray(pixel_std, float) ** 2)
    if not noisy:
        loc = model.local_jacobian(x)

        def normal(j, w):
            h = place_blocks(jnp.einsum("tnci,tn,tncj->nij", j, w, j), None, n, model.n_rest)
            return h if tf is None else reduce(h, tf)

        if robust:
            cov = _robust_covariance(loc, r.reshape(shape), rob, loss, n_params, normal)
        else:
            cov = sigma2 * _info_inverse(normal(loc, model.mask.astype(loc.dtype)))
        cov = cov if tf is None else expand_covariance(cov, tf)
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
            st = _lm(model, x, u, 1.0 / sigma2, 1.0 / sg2, True, max_steps, obs_w=wt, basis=t)
            (xs, us), el = st.z, st.system
            cov, r_g = _covariance_pieces(el, tf)
            ssr_p = jnp.sum(model.residuals(xs, us) ** 2)
            ssr_g = jnp.sum((model.measured_u() - us) ** 2)
            s2 = ssr_p / jnp.maximum(m_obs - (n_p - n_held + n_u - r_g), 1.0) if (pixel_std is None and not robust) \
                else sigma2
            g2 = ssr_g / jnp.maximum(n_u - r_g, 1.0) if estimate_gyro_std else sg2
            return (xs, us, s2, g2, steps + st.steps, st.code, cov,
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
            rob = _robust_state(r.reshape(shape), model.mask, held, loss, reject, pixel_std,
                                model.n_params - 2 * n - n_held)
            w = jnp.where(held[None, :] | ~model.mask, 0.0, loss.weights(rob.norm))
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
