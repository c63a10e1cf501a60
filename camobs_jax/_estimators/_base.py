"""The estimator interface: a value that the diffrax driver integrates."""

import abc
from typing import no_type_check

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, PyTree

from .. import _paper
from .._options import Options, option, table

INTERPOLATIONS = ("linear", "cubic")


class AbstractEstimator(eqx.Module):
    """An online estimator of θ (eq 13) driven by pixels and gyro.

    Concrete estimators hold their gains as arrays, so they can be vmapped over
    like any other input. ``vector_field`` sees the measurement path evaluated at t.
    """

    @abc.abstractmethod
    def init(self, pixels0: Float[ArrayLike, "N 2"], theta0: Float[ArrayLike, "6"]) -> PyTree:
        """The estimator's state at the first frame."""

    @abc.abstractmethod
    def vector_field(
        self,
        t: Float[ArrayLike, ""],
        state: PyTree,
        pixels: Float[ArrayLike, "N 2"],
        omega: Float[ArrayLike, " W"],
        mask: Bool[ArrayLike, " N"],
    ) -> PyTree:
        """d state / dt."""

    @abc.abstractmethod
    def paper_state(self, state: PyTree) -> Float[Array, " 2*N+4"]:
        """The estimate as the paper's state X̂ = (ŷ, θ̂) of eq 13."""

    def check(self, n_points: int) -> None:
        """Raise on invalid (concrete) gains; a no-op for traced values."""

    def valid(self) -> Bool[Array, ""]:
        """The checks of :meth:`check` that also run on traced values (e.g. a gain
        built from a swept value): false makes the result ``RESULTS.invalid_input``."""
        return jnp.asarray(True)


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class Intrinsics(Options):
    """An intrinsics table ``{ fx, fy, u0, v0 }`` in px (default: eq 28's guess)."""

    fx: float = option(_paper.GUESS[0], lo=0, lo_open=True, unit="px", doc="focal length along x")
    fy: float = option(_paper.GUESS[1], lo=0, lo_open=True, unit="px", doc="focal length along y")
    u0: float = option(_paper.GUESS[2], unit="px", doc="principal point, x")
    v0: float = option(_paper.GUESS[3], unit="px", doc="principal point, y")

    @classmethod
    def of(cls, k) -> "Intrinsics":
        return cls(**{n: k[i] for i, n in enumerate(("fx", "fy", "u0", "v0"))})

    def array(self) -> Float[Array, "4"]:
        return jnp.stack([jnp.asarray(v, float) for v in (self.fx, self.fy, self.u0, self.v0)])


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class EstimatorOptions(Options):
    """What every online estimator kind shares: the initial intrinsics and how the
    drivers integrate it. A kind subclasses this (its ``TAG`` is the ``[observer]
    kind`` value), adds its own keys and implements :meth:`design`; it is then
    registered once in ``_estimators/__init__.py``."""

    initial: Intrinsics = option(Intrinsics(), doc="initial guess { fx, fy, u0, v0 } (px)")
    substeps: int = option(10, lo=1, traced=False, doc="RK4 steps per frame interval")
    interpolation: str = option("linear", choices=INTERPOLATIONS, traced=False,
                                doc="samples between frames: linear (causal) or cubic (Catmull-Rom)")
    driver: str = option("scan", choices=("scan", "diffrax"), traced=False,
                         doc="scan: lax.scan RK4 (fast); diffrax: diffeqsolve, the reference (same steps)")

    def design(self, rec) -> AbstractEstimator:
        """The estimator for recording ``rec`` (gains may use its first frame and gyro)."""
        raise NotImplementedError

    def check_points(self, n_points: int, where: str) -> None:
        """Checks that need the number of points (e.g. 2N-2 output gains)."""
