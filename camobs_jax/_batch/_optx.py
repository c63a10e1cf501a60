"""The reference solver: optimistix's Levenberg-Marquardt on the frame-rate model."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._fit_frame import _frame_result
from ._frame import ReprojectionModel, _frame_kernel, initial_bearings, rotation_guess
from ._losses import Linear
from ._robust import REJECT_MEDIAN, _robust_state


def _residual_fn(z, args):
    model, x0, scale = args
    return model.residuals(x0 + scale * z)


@eqx.filter_jit
def _fit_optimistix(model: ReprojectionModel, k0, image_size, max_steps: int, rtol: float, atol: float,
                    pixel_std=None):
    """The reference solver (``solver="optimistix"``, linear loss, frame-rate model):
    ``optx.LevenbergMarquardt`` on ``model.residuals`` in Jacobi-scaled variables
    (unit Jacobian columns at the start, so that its isotropic damping treats fx,
    bearings and bias alike), dense Jacobian; the covariance as :func:`_fit`'s."""
    import optimistix as optx

    k_start = rotation_guess(model, image_size) if k0 is None else k0
    x0 = model.pack(k_start, initial_bearings(k_start, model))
    col = jnp.sqrt(jnp.sum(model.jacobian(x0) ** 2, axis=0))
    scale = 1.0 / jnp.where(col > 0, col, 1.0)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    sol = optx.least_squares(_residual_fn, solver, jnp.zeros_like(x0), args=(model, x0, scale),
                             max_steps=max_steps, throw=False)
    x = x0 + scale * sol.value
    e = _frame_kernel(model)(x, model.mask.T.astype(x.dtype))[3]
    rob = _robust_state(e, model.mask, jnp.zeros(model.n_points, bool), Linear(), REJECT_MEDIAN, pixel_std,
                        4 + model.n_bias)
    return _frame_result(model, x, k_start, rob, Linear(), pixel_std, sol.stats["num_steps"], sol.result)
