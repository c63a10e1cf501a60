"""The observer's state map (eq 13) and the linear regression of its dynamics
(eqs 14-15). This is the one module that knows the paper's state ordering:
output x_{2i-3} = p_ix - p_1x, x_{2i-2} = p_iy - p_1y (i = 2..N), then θ."""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._camera import intrinsics_from_theta, theta_from_intrinsics


def output_from_pixels(pixels: Float[ArrayLike, "N 2"]) -> Float[Array, " 2*N-2"]:
    """y = (x_1..x_{2N-2}) of eq 13-14: pixels of points 2..N relative to point 1."""
    return (pixels[1:] - pixels[0][None, :]).reshape(-1)


def state_from_pixels(
    pixels: Float[ArrayLike, "N 2"], k: Float[ArrayLike, "4"]
) -> Float[Array, " 2*N+4"]:
    """The full state X of eq 13 from pixels and intrinsics ``[fx, fy, u0, v0]``."""
    return jnp.concatenate([output_from_pixels(pixels), theta_from_intrinsics(k)])


def split_state(state: Float[ArrayLike, "*batch S"]):
    """Eq 13 backwards: ``(y, θ, [fx, fy, u0, v0], [u0', v0'])`` where the primed
    principal point is the second estimate from the fy row (θ5/θ4, θ6/θ4)."""
    y, theta = state[..., :-6], state[..., -6:]
    k, alt = intrinsics_from_theta(theta)
    return y, theta, k, alt


def regressor(
    pixels: Float[ArrayLike, "N 2"], omega: Float[ArrayLike, " W"]
) -> Float[Array, "2*N-2 6"]:
    """W(p, ω) with ẏ = W θ: eq 15's first 2N-2 rows of T ω rewritten as linear in θ.

    Rows for point i (Δ = p_i - p_1, Π = p_ix p_iy - p_1x p_1y, S = p_i + p_1):
    ``[-Δx Sx ωy, 2Δx ωy, 0, Π ωx, -Δy ωx, -Δx ωx]`` and
    ``[-Π ωy, Δy ωy, Δx ωy, Sy Δy ωx, 0, -2Δy ωx]``.
    """
    p1, pi = pixels[0], pixels[1:]
    dx, dy = pi[:, 0] - p1[0], pi[:, 1] - p1[1]
    sx, sy = pi[:, 0] + p1[0], pi[:, 1] + p1[1]
    prod = pi[:, 0] * pi[:, 1] - p1[0] * p1[1]
    wx, wy = omega[0], omega[1]
    zero = jnp.zeros_like(dx)
    row_x = jnp.stack(
        [-dx * sx * wy, 2 * dx * wy, zero, prod * wx, -dy * wx, -dx * wx], axis=-1
    )
    row_y = jnp.stack(
        [-prod * wy, dy * wy, dx * wy, sy * dy * wx, zero, -2 * dy * wx], axis=-1
    )
    return jnp.stack([row_x, row_y], axis=1).reshape(-1, 6)


def transition_matrix(
    state: Float[ArrayLike, " S"], pixels: Float[ArrayLike, "N 2"]
) -> Float[Array, "2*N+4 2"]:
    """T of eq 15 as printed, so that Ẋ = T [ωx, ωy] (eq 14).

    With ``state`` built from measured y and θ̂ this is also α(X̂, Y) of eq 18
    (with the typo fixed: the last term of α_{2i-3,1} uses x̂_{2N+3})."""
    n = pixels.shape[0]
    x = state
    th = x[2 * n - 2 :]
    p1, pi = pixels[0], pixels[1:]
    xr = x[: 2 * n - 2].reshape(n - 1, 2)
    ax, ay = xr[:, 0], xr[:, 1]  # x_{2i-3}, x_{2i-2}
    prod = pi[:, 0] * pi[:, 1] - p1[0] * p1[1]
    t_x1 = prod * th[3] - ax * th[5] - ay * th[4]
    t_x2 = -ax * th[0] * (pi[:, 0] + p1[0]) + 2 * ax * th[1]
    t_y1 = (pi[:, 1] + p1[1]) * ay * th[3] - 2 * ay * th[5]
    t_y2 = -prod * th[0] + ay * th[1] + ax * th[2]
    rows = jnp.stack(
        [jnp.stack([t_x1, t_x2], -1), jnp.stack([t_y1, t_y2], -1)], axis=1
    ).reshape(-1, 2)
    return jnp.concatenate([rows, jnp.zeros((6, 2), rows.dtype)])
