"""Rigid-body point kinematics (eq 2, 4), the image Jacobian (eq 9), the pan-tilt
pixel dynamics (eq 11), and the quaternion algebra and rate integration of the
rotations (eq 2 with v = 0)."""

import jax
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


def quaternion_rate(q: Float[ArrayLike, "4 ..."], omega: Float[ArrayLike, "3 ..."]) -> Float[Array, "4 ..."]:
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


# ---------------------------------------------------------------------------------
# Quaternion algebra and rate integration (the batch fits and the bound). A
# quaternion [w, x, y, z] has its components on the first axis, so that an array
# (4, *I) of them keeps the intervals minor (vectorised along them; a minor axis of
# 4 under vmap is several times slower on the CPU).


def quaternion_multiply(p: Float[ArrayLike, "4 ..."], q: Float[ArrayLike, "4 ..."]) -> Float[Array, "4 ..."]:
    """Hamilton product p ⊗ q, components on the first axis (broadcasting)."""
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return jnp.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quaternion_increments(rates: Float[ArrayLike, "3 R ..."], h: Float[ArrayLike, " ..."]) -> Float[Array, "4 ..."]:
    """Each interval's rotation increment φ, φ' = :func:`quaternion_rate` (φ, ω) from
    φ = 1, by RK4 with S = (R - 1)/2 steps of length ``h``, from the body rates at
    the stage times t + j h/2, j = 0..2S (``rates``, axis first). Normalised after
    every step (the ODE is linear: the scale does not change the direction)."""
    one = jnp.ones_like(h)
    q = jnp.stack([one, 0 * one, 0 * one, 0 * one])
    h = jnp.asarray(h)[None]   # against the components axis
    for j in range(((rates.shape[1] - 1) // 2)):
        w0, wm, w1 = rates[:, 2 * j], rates[:, 2 * j + 1], rates[:, 2 * j + 2]
        k1 = quaternion_rate(q, w0)
        k2 = quaternion_rate(q + 0.5 * h * k1, wm)
        k3 = quaternion_rate(q + 0.5 * h * k2, wm)
        k4 = quaternion_rate(q + h * k3, w1)
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = q / jnp.sqrt(jnp.sum(q**2, axis=0, keepdims=True))
    return q


def chain_rotations(phis: Float[ArrayLike, "I 4"]) -> Float[Array, "T 3 3"]:
    """Q_0 = I, Q_{k+1} = Φ_k Q_k from the increments' quaternions (T = I + 1): later
    increments multiply on the left, one product per frame in sequence."""
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0], dtype=phis.dtype)

    def step(q, phi):
        q = quaternion_multiply(phi, q)
        return q, q

    _, qs = jax.lax.scan(step, q0, phis)
    return jax.vmap(rotation_from_quaternion)(jnp.concatenate([q0[None], qs]))
