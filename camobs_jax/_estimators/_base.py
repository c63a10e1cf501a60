"""The estimator interface: a value that the diffrax driver integrates."""

import abc

import equinox as eqx
from jaxtyping import Array, Bool, Float, PyTree


class AbstractEstimator(eqx.Module):
    """An online estimator of θ (eq 13) driven by pixels and gyro.

    Concrete estimators hold their gains as arrays, so they can be vmapped over
    like any other input. ``vector_field`` sees the measurement path evaluated at t.
    """

    @abc.abstractmethod
    def init(self, pixels0: Float[Array, "N 2"], theta0: Float[Array, "6"]) -> PyTree:
        """The estimator's state at the first frame."""

    @abc.abstractmethod
    def vector_field(
        self,
        t: Float[Array, ""],
        state: PyTree,
        pixels: Float[Array, "N 2"],
        omega: Float[Array, "2"],
        mask: Bool[Array, " N"],
    ) -> PyTree:
        """d state / dt."""

    @abc.abstractmethod
    def paper_state(self, state: PyTree) -> Float[Array, " 2N+4"]:
        """The estimate as the paper's state X̂ = (ŷ, θ̂) of eq 13."""

    def check(self, n_points: int) -> None:
        """Raise on invalid (concrete) gains; a no-op for traced values."""
