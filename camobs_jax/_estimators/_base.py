"""The estimator interface: a value that the drivers integrate (and update).

An estimator is continuous-time between frames (``vector_field``, integrated by the
diffrax driver of ``_solve.py`` or the ``lax.scan`` driver of ``_scan.py``) and may
have a discrete step at every frame time after the first (``update``): a
continuous-discrete filter. Frame 0 is consumed by ``init``."""

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, PyTree


class AbstractEstimator(eqx.Module):
    """An online estimator of the intrinsics driven by pixels and gyro.

    Concrete estimators hold their gains (or noise levels) as arrays, so they can be
    vmapped over like any other input.

    - ``init(pixels0, mask0, intrinsics0)``: the state at the first frame, from that
      frame's pixels, which of them are observed, and the initial guess
      ``[fx, fy, u0, v0]`` (eq 28 in the paper's runs).
    - ``vector_field(t, state, pixels, omega, mask)``: d state / dt, with the
      measurement path evaluated at t. ``omega`` is what the measurements carry:
      (ωx, ωy) or (ωx, ωy, ωz); every estimator accepts both.
    - ``update(t, state, pixels, mask)``: the discrete step at a frame time t_k
      (k >= 1) with that frame's samples; only called when the class sets
      ``has_update = True`` (the continuous observers do not, and their drivers'
      code paths are those of a plain ODE solve).
    - ``intrinsics_std(state)``: the estimator's own standard deviation of
      (fx, fy, u0, v0), NaN where it has none.
    - ``paper_state(state)``: the estimate as the paper's state X̂ = (ŷ, θ̂) of eq 13.
    """

    has_update: ClassVar[bool] = False

    @abc.abstractmethod
    def init(
        self,
        pixels0: Float[Array, "N 2"],
        mask0: Bool[Array, " N"],
        intrinsics0: Float[Array, "4"],
    ) -> PyTree:
        """The estimator's state at the first frame."""

    @abc.abstractmethod
    def vector_field(
        self,
        t: Float[Array, ""],
        state: PyTree,
        pixels: Float[Array, "N 2"],
        omega: Float[Array, " W"],
        mask: Bool[Array, " N"],
    ) -> PyTree:
        """d state / dt."""

    def update(
        self,
        t: Float[Array, ""],
        state: PyTree,
        pixels: Float[Array, "N 2"],
        mask: Bool[Array, " N"],
    ) -> PyTree:
        """The discrete step at frame time t (only used when ``has_update``)."""
        return state

    def intrinsics_std(self, state: PyTree) -> Float[Array, "4"]:
        """The reported standard deviation of (fx, fy, u0, v0); NaN: none."""
        return jnp.full(4, jnp.nan)

    @abc.abstractmethod
    def paper_state(self, state: PyTree) -> Float[Array, " D"]:
        """The estimate as the paper's state X̂ = (ŷ, θ̂) of eq 13 (D = 2N + 4)."""

    def check(self, n_points: int) -> None:
        """Raise on invalid (concrete) gains; a no-op for traced values."""
