"""The estimator interface: a value that the drivers integrate (and update).

An estimator is continuous-time between frames (``vector_field``, integrated by the
diffrax driver of ``_diffrax_driver.py`` or the ``lax.scan`` driver of ``_scan_driver.py``) and may
have a discrete step at every frame time after the first (``update``): a
continuous-discrete filter. Frame 0 is consumed by ``init``."""

import abc
import dataclasses
from typing import ClassVar, no_type_check

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, PyTree

from .. import _paper
from .._errors import CamobsInputError
from .._options import Options, check_bounds, fail, option, param, require, table

INTERPOLATIONS = ("linear", "cubic", "quadratic")


# A gated track that fails this many tested frames in a row is dropped (a sixth of a second at 30 fps).
DEFAULT_DROP_AFTER = 5


def drop_after_field(doc: str):
    """The ``drop_after`` field of a gated estimator (its doc says what is gated)."""
    return param(DEFAULT_DROP_AFTER, static=True, lo=0, why="0: never drop", doc=doc)


def declared_ok(estimator) -> Bool[Array, ""]:
    """Every field of ``estimator`` declared with :func:`~camobs_jax._options.param`
    within its bounds (:func:`~camobs_jax._options.check_bounds`: a concrete value that
    is not raises, naming the field and the bound; traced values give the boolean)."""
    name = type(estimator).__name__
    ok = True
    for f in dataclasses.fields(estimator):
        meta = f.metadata.get("param")
        value = getattr(estimator, f.name)
        if meta is None or value is None or isinstance(f.default, bool):
            continue
        if isinstance(f.default, int) and (not isinstance(value, int) or isinstance(value, bool)):
            raise CamobsInputError(f"{name} {f.name} must be an integer, got {value!r}")
        ok = ok & check_bounds(value, meta, f"{name} {f.name}")
    return jnp.asarray(ok)


def _counts(n_points: int) -> dict:
    """The names of a declared shape that count tracks (other names are free)."""
    return {"N": n_points, "2N-2": 2 * n_points - 2}


def _fits(shape: tuple, declared: tuple, n_points: int) -> bool:
    counts = _counts(n_points)
    return len(shape) == len(declared) and all(
        n == counts[d] if d in counts else isinstance(d, str) or n == d for d, n in zip(declared, shape))


def _shape_text(shapes: tuple, n_points: int) -> str:
    counts = _counts(n_points)

    def one(shape):
        if shape == ():
            return "a number"
        named = [f"{d} = {counts[d]}" for d in shape if d in counts]
        return (" x ".join(str(counts.get(d, d)) for d in shape) + " values"
                + (f" ({', '.join(named)})" if named else ""))

    return " or ".join(one(s) for s in shapes)


def check_shapes(estimator, n_points: int) -> None:
    """Every concrete field declared with ``param`` has one of its shapes for N =
    ``n_points`` tracks (traced values are shaped by their tracing: not checked here)."""
    for f in dataclasses.fields(estimator):
        meta = f.metadata.get("param")
        value = getattr(estimator, f.name)
        if meta is None or meta["shapes"] is None or value is None or isinstance(value, jax.core.Tracer):
            continue
        if not any(_fits(np.shape(value), s, n_points) for s in meta["shapes"]):
            raise CamobsInputError(f"{type(estimator).__name__} {f.name} must be "
                                   f"{_shape_text(meta['shapes'], n_points)}, got shape {np.shape(value)}")


def _counted_keys(opts):
    """(key, declared shape, value) of every key of an option table (and its flattened
    variants) whose shape counts tracks."""
    for f in dataclasses.fields(opts):
        value = getattr(opts, f.name)
        spec = f.metadata.get("variants")
        if spec is not None and spec.flatten:
            yield from _counted_keys(value)
        elif value is not None and set(f.metadata.get("shape") or ()) & set(_counts(0)):
            yield f.name, f.metadata["shape"], value


def require_spd(matrix: Float[Array, "M M"], label: str) -> Bool[Array, ""]:
    """``matrix`` symmetric (to 1e-10) and positive definite, for both paths
    (:func:`~camobs_jax._options.require`); non-finite entries fail ``declared_ok`` first."""
    transpose = jnp.swapaxes(matrix, -1, -2)
    half = 0.5 * (matrix + transpose)
    smallest = jnp.min(jnp.linalg.eigvalsh(jnp.where(jnp.isfinite(half), half, 0.0)))
    return jnp.asarray(require(jnp.allclose(matrix, transpose, rtol=1e-10, atol=1e-300), f"{label} must be symmetric")
                       & require(smallest > 0, lambda: f"{label} must be positive definite (smallest eigenvalue "
                                                       f"{float(smallest):.3e})"))


def count_gate_failures(tested: Bool[Array, " N"], passed: Bool[Array, " N"], fails: Float[Array, " N"],
                        dropped: Bool[Array, " N"], drop_after: int) -> tuple[Float[Array, " N"], Bool[Array, " N"]]:
    """Every gate's bookkeeping: consecutive failures (an untested frame, e.g. a missing
    track, neither counts nor resets) and tracks dropped for good after ``drop_after``
    of them (0: never)."""
    fails = jnp.where(tested, jnp.where(passed, 0.0, fails + 1.0), fails)
    if drop_after > 0:
        dropped = dropped | (fails >= drop_after)
    return fails, dropped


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
    - ``dropped_tracks(state)``: which tracks a gate has dropped for good (None for
      an estimator without one).
    - ``relinearise_time()`` and ``with_reference(k, t)``: an estimator with an update
      that runs twice, the second time linearised about the first pass's intrinsics
      at t_r (0: one pass, the default).
    """

    has_update: ClassVar[bool] = False
    # Whether a track first seen after frame 0 can join the estimate (else only the
    # tracks of the first frame are followed).
    joins_late_tracks: ClassVar[bool] = False

    @abc.abstractmethod
    def init(
        self,
        pixels0: Float[ArrayLike, "N 2"],
        mask0: Bool[ArrayLike, " N"],
        intrinsics0: Float[ArrayLike, "4"],
    ) -> PyTree:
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

    def dropped_tracks(self, state: PyTree) -> Bool[Array, " N"] | None:
        """The tracks dropped by the estimator's gate (None: it has no gate)."""
        return None

    def explains(self, state: PyTree) -> Bool[Array, ""]:
        """Whether the estimator's own statistics say its model explains the data so far
        (a filter's innovations against the noise it was told); False makes the
        result ``RESULTS.model_mismatch``. Without such statistics: True."""
        return jnp.asarray(True)

    def relinearise_time(self) -> float:
        """Two-pass estimators: the time t_r (s after the first frame) up to which a
        second pass is linearised about the first pass's intrinsics at t_r (see
        :meth:`with_reference`); 0: one pass."""
        return 0.0

    def with_reference(self, intrinsics: Float[ArrayLike, "4"], until: Float[ArrayLike, ""]) -> "AbstractEstimator":
        """The second pass's estimator (only called when :meth:`relinearise_time` > 0)."""
        raise NotImplementedError

    @abc.abstractmethod
    def paper_state(self, state: PyTree) -> Float[Array, " D"]:
        """The estimate as the paper's state X̂ = (ŷ, θ̂) of eq 13 (D = 2N + 4)."""

    def check(self, n_points: int) -> None:
        """Raise on invalid concrete values (:meth:`valid`) and shapes for N = ``n_points``
        tracks (:func:`check_shapes`); traced values pass here."""
        check_shapes(self, n_points)
        self.valid()

    def valid(self) -> Bool[Array, ""]:
        """The estimator's checks, one function for both paths: the fields declared with
        ``param`` within their bounds (:func:`declared_ok`) and :meth:`requirements`. A
        concrete value that fails raises ``CamobsInputError`` naming it; on traced values
        (e.g. a gain built from a swept value) false makes the result
        ``RESULTS.invalid_input``."""
        return declared_ok(self) & self.requirements()

    def requirements(self) -> Bool[Array, ""]:
        """Checks beyond the declared bounds, written with ``require`` (both paths)."""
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
                                doc="samples between frames: linear (causal), quadratic (causal, curvature-corrected) or cubic (Catmull-Rom)")
    driver: str = option("scan", choices=("scan", "diffrax"), traced=False,
                         doc="scan: lax.scan RK4 (fast); diffrax: diffeqsolve, the reference (same steps)")
    start_offset: float = option(0.0, unit="px",
                                 doc="start from the first frame's pixels moved by ±this (signs alternate by "
                                     "point and axis): a real initial output error")

    def initial_pixels(self, rec) -> Float[Array, "N 2"]:
        """The pixels the estimator starts from: the first frame's, moved by
        ``start_offset`` with sign (-1)^(i + a) for point i, axis a (traced: runs that
        differ only in it share one compiled program; 0 leaves the pixels exact)."""
        p0 = rec.pixels[0]
        n = p0.shape[0]
        sign = jnp.where((jnp.arange(n)[:, None] + jnp.arange(2)[None, :]) % 2 == 0, 1.0, -1.0)
        return p0 + self.start_offset * sign

    def design(self, rec) -> AbstractEstimator:
        """The estimator for recording ``rec`` (gains may use its first frame and gyro)."""
        raise NotImplementedError

    def build(self, rec) -> AbstractEstimator:
        """What this table describes, as every option table has it: the estimator
        :meth:`design` makes for recording ``rec``."""
        return self.design(rec)

    def estimator_values(self) -> dict:
        """The keys this table takes from its estimator (``keys_of``), by the estimator's
        field names: what :meth:`design` passes through unchanged."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if "of" in f.metadata}

    def check_points(self, n_points: int, where: str) -> None:
        """The keys whose declared shape counts tracks (``"N"``, ``"2N-2"``: per-track
        noise, 2N-2 output gains) against N = ``n_points`` points."""
        for key, shape, value in _counted_keys(self):
            if not _fits(np.shape(value), shape, n_points):
                fail(where, key, f"must be {_shape_text((shape,), n_points)}, got shape {np.shape(value)}")

    # --- the tunable-parameters protocol (``camobs-jax tune``) ---

    def tunable(self, rec) -> dict[str, Float[Array, "..."]]:
        """The gains a gradient tuner may move, as unconstrained arrays (logs of positive
        values, an unconstrained Cholesky factor ...), at the values these options give
        for recording ``rec`` (a representative recording: data-dependent designs, such
        as the Gramian gains, are evaluated on it). Empty: nothing to tune."""
        return {}

    def with_tunable(self, params: dict) -> "EstimatorOptions":
        """Options with the gains of ``params`` (the keys of :meth:`tunable`; values may be
        traced), expressed in this kind's own keys, so ``as_doc`` writes a runnable
        config. ``opts.with_tunable(opts.tunable(rec))`` designs the same estimator for
        ``rec`` (for data-dependent designs: for that recording)."""
        if params:
            raise NotImplementedError(f"[observer] kind = {self.TAG!r} has no tunable parameters")
        return self
