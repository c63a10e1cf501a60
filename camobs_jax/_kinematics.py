"""Rigid-body point kinematics (eq 2, 4), the image Jacobian (eq 9) and the
pan-tilt pixel dynamics (eq 11)."""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def point_velocity(
    m: Float[ArrayLike, "3"], v: Float[ArrayLike, "3"], omega: Float[ArrayLike, "3"]
) -> Float[Array, "3"]:
    """ṁ = -v - ω × m, written out as eq 4."""
    x, y, z = m[0], m[1], m[2]
    wx, wy, wz = omega[0], omega[1], omega[2]
    return jnp.stack(
        [
            -v[0] - wy * z + wz * y,
            -v[1] - wz * x + wx * z,
            -v[2] - wx * y + wy * x,
        ]
    )


def image_jacobian(
    k: Float[ArrayLike, "4"], p: Float[ArrayLike, "2"], depth: Float[ArrayLike, ""]
) -> Float[Array, "2 6"]:
    """J(A, p, Z) of eq 9 (the paper prints its transpose): ṗ = J [v; ω]."""
    fx, fy, u0, v0 = k[0], k[1], k[2], k[3]
    dx, dy = p[0] - u0, p[1] - v0
    zero = jnp.zeros_like(dx)
    row_x = jnp.stack(
        [-fx / depth, zero, dx / depth, dx * dy / fy, -(fx + dx**2 / fx), fx / fy * dy]
    )
    row_y = jnp.stack(
        [zero, -fy / depth, dy / depth, fy + dy**2 / fy, -dx * dy / fx, -fy / fx * dx]
    )
    return jnp.stack([row_x, row_y])


def pan_tilt_pixel_velocity(
    k: Float[ArrayLike, "4"], p: Float[ArrayLike, "2"], omega: Float[ArrayLike, " W"]
) -> Float[Array, "2"]:
    """ṗ for v = 0, ω = (ωx, ωy, 0) (eq 10-11); independent of depth."""
    fx, fy, u0, v0 = k[0], k[1], k[2], k[3]
    dx, dy = p[0] - u0, p[1] - v0
    wx, wy = omega[0], omega[1]
    return jnp.stack(
        [
            dx * dy / fy * wx - (fx + dx**2 / fx) * wy,
            (fy + dy**2 / fy) * wx - dx * dy / fx * wy,
        ]
    )


def skew(w: Float[ArrayLike, "3"]) -> Float[Array, "3 3"]:
    """[w]×, so that skew(w) @ m = w × m."""
    zero = jnp.zeros_like(w[0])
    return jnp.array(
        [[zero, -w[2], w[1]], [w[2], zero, -w[0]], [-w[1], w[0], zero]]
    )


def rotation_from_quaternion(q: Float[ArrayLike, "4"]) -> Float[Array, "3 3"]:
    """Rotation matrix of a unit quaternion ``[w, x, y, z]``."""
    q = q / jnp.linalg.norm(q)
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_rate(q: Float[ArrayLike, "4"], omega: Float[ArrayLike, "3"]) -> Float[Array, "4"]:
    """q̇ for Q(q)' = -[ω]× Q(q): camera-frame coordinates of static points
    rotate with the opposite of the camera's body rate (eq 2 with v = 0)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    a, b, c = -omega[0], -omega[1], -omega[2]
    # q̇ = ½ (0, ν) ⊗ q, ν = -ω: the spatial-frame quaternion rate.
    return 0.5 * jnp.stack(
        [
            -a * x - b * y - c * z,
            a * w + b * z - c * y,
            -a * z + b * w + c * x,
            a * y - b * x + c * w,
        ]
    )


def rotate_vectors(phi: Float[ArrayLike, "*batch 3"], v: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 3"]:
    """exp([φ]×) v by Rodrigues' formula, v + a φ×v + b φ×(φ×v) with a = sin θ/θ and
    b = (1 - cos θ)/θ², θ = |φ| (their series below 1e-4 rad, where the closed form
    loses digits; finite gradients at φ = 0)."""
    phi, v = jnp.asarray(phi), jnp.asarray(v)
    t2 = jnp.sum(phi * phi, axis=-1, keepdims=True)
    small = t2 < 1e-8
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / t2s)
    pv = jnp.cross(phi, v)
    return v + a * pv + b * jnp.cross(phi, pv)
