"""The frame-rate fit: the structured Levenberg-Marquardt with the robust rounds,
and its result."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._imu import cayley
from .._recording import Recording
from .._results import judge
from ._covariance import _bias_std, _info_inverse, _robust_covariance, _rot_std
from ._frame import ReprojectionModel, _frame_kernel, _frame_lm, initial_bearings, rotation_guess
from ._lm import _lm_result
from ._losses import Linear, Loss
from ._normal import place_blocks
from ._result import BatchResult
from ._robust import DEFAULT_ROBUST_ROUNDS, REJECT_MEDIAN, ROUND_RTOL, _irls, consensus_start


@eqx.filter_jit
def _build_model(tracks: Recording, n_bias: int, substeps: int, n_rot: int = 0) -> ReprojectionModel:
    # Jitted: op by op, the rate interpolation and rotation chain cost ~0.15 s a call.
    return ReprojectionModel.from_tracks(tracks, n_bias, substeps, n_rot)


@eqx.filter_jit
def _fit(model: ReprojectionModel, k0, image_size, max_steps: int, rtol: float, atol: float, pixel_std=None,
         loss: Loss = Linear(), rounds: int = DEFAULT_ROBUST_ROUNDS, reject: float = REJECT_MEDIAN):
    k_start = rotation_guess(model, image_size) if k0 is None else k0
    nb = model.n_gyro
    rejected0 = None
    if loss.robust:
        k_start, rejected0 = consensus_start(model.rotations0, model, image_size, k_start)
    x0 = model.pack(k_start, initial_bearings(k_start, model))

    kernel = _frame_kernel(model)
    unit = model.mask.T.astype(x0.dtype)

    x, rob, steps, conv = _irls(
        x0, lambda xx, wt, rej, final: _frame_lm(model, xx, wt, max_steps, jnp.where(final, rtol, ROUND_RTOL), atol,
                                                 rejected=rej),
        lambda xx: kernel(xx, unit)[3], None,
        model.mask, loss, rounds, reject, pixel_std, 4 + nb, rejected0)
    return _frame_result(model, x, k_start, rob, loss, pixel_std, steps, _lm_result(conv))


def _frame_result(model: ReprojectionModel, x, k_start, rob, loss: Loss, pixel_std, steps, code):
    """The frame-rate fit's :class:`BatchResult` at ``x`` (either solver): σ̂ and the
    covariance (Gauss-Newton for the linear loss, the sandwich over the inliers for a
    robust one), ``code`` the solver's result before :func:`judge`."""
    n, nb = model.n_points, model.n_gyro
    kernel = _frame_kernel(model)

    def normal_matrix(w):
        return place_blocks(kernel(x, w.T)[1], None, n, nb)

    e = kernel(x, model.mask.T.astype(x.dtype))[3]
    inlier = model.mask & ~rob.rejected[None, :]
    m = 2 * jnp.sum(inlier)
    ssr = jnp.sum(jnp.where(inlier[..., None], e, 0.0) ** 2)
    if not loss.robust:
        dof = jnp.maximum(m - model.n_params, 1)
        sigma2 = ssr / dof if pixel_std is None else jnp.asarray(pixel_std, float) ** 2
        cov = sigma2 * _info_inverse(normal_matrix(model.mask.astype(x.dtype)))
    else:
        sigma2 = rob.scale**2
        n_params = 4 + nb + 2 * jnp.sum(jnp.any(inlier, axis=0))
        cov = _robust_covariance(None, e, rob, loss, n_params, lambda _, w: normal_matrix(w))
    k, bearings, bias = model.unpack(x)
    phi = model.imu_phi(x)
    zero = jnp.zeros((), x.dtype)
    std = jnp.sqrt(jnp.diag(cov)[:4])
    return BatchResult(
        intrinsics=k, covariance=cov[:4, :4], std=std, bearings=bearings,
        gyro_bias=bias, full_covariance=cov, residuals=e,
        residual_rms=jnp.sqrt(ssr / jnp.maximum(m, 1)), noise_std=jnp.sqrt(sigma2),
        num_steps=steps, result=judge(code, k, std), initial_intrinsics=k_start,
        gyro_bias_std=_bias_std(cov, 4 + 2 * n, model.n_bias), time_offset=zero,
        time_offset_std=zero, gyro_std=zero, gyro_rates=(model.omega - bias[None, :]) @ cayley(phi).T,
        imu_rotation=cayley(phi), imu_rotation_std=_rot_std(cov, 4 + 2 * n + model.n_bias, model.n_rot),
        weights=rob.weights, rejected_tracks=rob.rejected, track_residual=rob.track_stat,
    )
