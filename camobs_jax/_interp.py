"""Polynomial interpolation weights shared by the batch fits (gyro rates between samples)."""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def lagrange_weights(nodes: Float[ArrayLike, " S"], t: Float[ArrayLike, " *M"]) -> Float[Array, "*M S"]:
    """Weights (M, S) of the Lagrange polynomial through ``nodes`` (S,) at each of ``t`` (M,)
    (or (S,) for a scalar ``t``): ``weights @ values`` interpolates."""
    cols = []
    size = nodes.shape[0]
    for i in range(size):
        w = jnp.ones_like(t)
        for m in range(size):
            if m != i:
                w = w * (t - nodes[m]) / (nodes[i] - nodes[m])
        cols.append(w)
    return jnp.stack(cols, axis=-1)
