"""Convergence numbers used by the paper's claims: stated as numbers, not words."""

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


def relative_error(estimate: Float[Array, "T 4"], truth: Float[Array, "T 4"]) -> Float[Array, "T 4"]:
    return jnp.abs(estimate - truth) / jnp.abs(truth)


def settle_time(ts: Float[Array, " T"], within: Bool[Array, " T"]) -> Float[Array, ""]:
    """First time from which ``within`` holds at every later frame; inf if never
    (holding at the last frame alone does not count)."""
    ok_from = jnp.flip(jnp.cumprod(jnp.flip(within.astype(jnp.int32)))).astype(bool)
    idx = jnp.argmax(ok_from)
    return jnp.where(ok_from[idx] & (idx < ts.shape[0] - 1), ts[idx], jnp.inf)
