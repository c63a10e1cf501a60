"""Pinhole camera (eqs 5-7) and the intrinsic parameter vector θ of eq 13.

Intrinsics are carried as a flat vector ``[fx, fy, u0, v0]`` so that they vmap and
serialise trivially; ``intrinsic_matrix`` builds A of eq 7 from it.
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

INTRINSIC_NAMES = ("fx", "fy", "u0", "v0")
THETA_NAMES = ("1/fx", "u0/fx", "v0/fx", "1/fy", "u0/fy", "v0/fy")


def intrinsic_matrix(k: Float[ArrayLike, "4"]) -> Float[Array, "3 3"]:
    """A of eq 7 from ``k = [fx, fy, u0, v0]``."""
    fx, fy, u0, v0 = k[0], k[1], k[2], k[3]
    zero, one = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.array([[fx, zero, u0], [zero, fy, v0], [zero, zero, one]])


def project_components(k: Float[ArrayLike, "4 ..."], m):
    """Eq 6 on a ray given by its components ``m = (X, Y, Z)`` (arrays of one shape,
    e.g. tracks × frames with the frames minor: the structure-of-arrays form of the
    batch fit's kernels, where per-observation 3-vectors would leave XLA a minor
    dimension of 3 under vmap). Returns the pixel ``(u, v)``, the normalised
    coordinates ``(x, y) = (X/Z, Y/Z)`` (∂p/∂k = [[x, 0, 1, 0], [0, y, 0, 1]]) and
    ``(fx/Z, fy/Z)`` (∂u/∂m = fx/Z (1, 0, -x), ∂v/∂m = fy/Z (0, 1, -y))."""
    iz = 1.0 / m[2]
    x, y = m[0] * iz, m[1] * iz
    return (k[0] * x + k[2], k[1] * y + k[3]), (x, y), (k[0] * iz, k[1] * iz)


def project(k: Float[ArrayLike, "*#batch 4"], m: Float[ArrayLike, "*#batch 3"]) -> Float[Array, "*batch 2"]:
    """Pinhole projection p = A m / Z (eq 6); returns the inhomogeneous (px, py).

    Written out (A m / Z = (fx X/Z + u0, fy Y/Z + v0), :func:`project_components`) so
    that it broadcasts over any leading axes of ``k`` and ``m`` (give them the same
    rank)."""
    k, m = jnp.asarray(k), jnp.asarray(m)
    (u, v), _, _ = project_components(jnp.moveaxis(k, -1, 0), jnp.moveaxis(m, -1, 0))
    return jnp.stack([u, v], axis=-1)


def back_project(k: Float[ArrayLike, "4"], p: Float[ArrayLike, "2"]) -> Float[Array, "3"]:
    """The bearing A⁻¹ [px, py, 1] with Z = 1 (inverse of eq 6 up to depth)."""
    fx, fy, u0, v0 = k[0], k[1], k[2], k[3]
    return jnp.stack([(p[0] - u0) / fx, (p[1] - v0) / fy, jnp.ones_like(fx)])


def theta_from_intrinsics(k: Float[ArrayLike, "4"]) -> Float[Array, "6"]:
    """The constant part of the state, x_{2N-1}..x_{2N+4} of eq 13."""
    fx, fy, u0, v0 = k[..., 0], k[..., 1], k[..., 2], k[..., 3]
    return jnp.stack([1 / fx, u0 / fx, v0 / fx, 1 / fy, u0 / fy, v0 / fy], axis=-1)


def intrinsics_from_theta(
    theta: Float[ArrayLike, "*batch 6"],
) -> tuple[Float[Array, "*batch 4"], Float[Array, "*batch 2"]]:
    """Invert eq 13: ``[fx, fy, u0, v0]`` from the fx row of θ, and the redundant
    ``[u0, v0]`` from the fy row (u0 = θ5/θ4, v0 = θ6/θ4)."""
    t1, t2, t3, t4, t5, t6 = (theta[..., j] for j in range(6))
    k = jnp.stack([1 / t1, 1 / t4, t2 / t1, t3 / t1], axis=-1)
    alt = jnp.stack([t5 / t4, t6 / t4], axis=-1)
    return k, alt
