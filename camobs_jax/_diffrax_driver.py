"""The diffrax driver: measurements + estimator -> ObserverSolution.

Samples become a continuous path by interpolation between frames ("linear":
piecewise linear, causal; "quadratic": on [t_k, t_{k+1}] the parabola through the
samples k-1, k, k+1, causal, linear on the first interval; "cubic": Catmull-Rom,
one frame of look-ahead). The default solver is RK4 stepping exactly onto every
frame time with ``substeps`` equal steps per frame interval (``diffrax.StepTo``),
and saving at frame times.

An estimator with a discrete update (``has_update``, a continuous-discrete filter)
is solved interval by interval: a ``lax.scan`` over the frame intervals, each one
``diffeqsolve`` from t_k to t_{k+1} on the same step grid, then ``update`` at
t_{k+1} with frame k+1's samples. Without an update it is one solve, as before.

``method="scan"`` integrates the same scheme (RK4, the same step and stage times,
the same path and masks) as a ``lax.scan`` over frames (``_scan_driver.py``): the same
answer to round-off, 1.6-2.2x faster on CPU (benchmarks/bench_observer.py), and
what the sweeps use."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PyTree

from ._errors import CamobsInputError
from ._estimators import AbstractEstimator
from ._recording import Recording, is_traced, validate_recording
from ._regressor import output_from_pixels, split_state
from ._results import RESULTS, judge, raise_if_failed
from ._rk4 import RK4
from ._scan_driver import check_interpolation, quadratic_weights, scan_states
from ._scene import check_assumption_1

METHODS = ("diffrax", "scan")


class FramePath(eqx.Module):
    """Frame samples as a function of time (pixels, ω, mask)."""

    ts: Float[Array, " T"]
    pixels: Float[Array, "T N 2"]
    omega: Float[Array, "T W"]
    mask: Bool[Array, "T N"]
    kind: str = eqx.field(static=True, default="linear")

    def evaluate(self, t):
        n_frames = self.ts.shape[0]
        k = jnp.clip(jnp.searchsorted(self.ts, t, side="right") - 1, 0, n_frames - 2)
        t0, t1 = self.ts[k], self.ts[k + 1]
        s = (t - t0) / (t1 - t0)
        mask = self.mask[k] & self.mask[k + 1]
        if self.kind == "linear":
            pixels = (1 - s) * self.pixels[k] + s * self.pixels[k + 1]
            omega = (1 - s) * self.omega[k] + s * self.omega[k + 1]
        elif self.kind == "quadratic":
            km = jnp.maximum(k - 1, 0)
            wm, wa, wb = quadratic_weights(s, t1 - t0, t0 - self.ts[km], k == 0)
            pixels = wm * self.pixels[km] + wa * self.pixels[k] + wb * self.pixels[k + 1]
            omega = wm * self.omega[km] + wa * self.omega[k] + wb * self.omega[k + 1]
        else:
            pixels = self._hermite(self.pixels, k, s)
            omega = self._hermite(self.omega, k, s)
        return pixels, omega, mask

    def _hermite(self, x, k, s):
        n = self.ts.shape[0]
        km, kp = jnp.maximum(k - 1, 0), jnp.minimum(k + 2, n - 1)
        h = self.ts[k + 1] - self.ts[k]
        m0 = (x[k + 1] - x[km]) / (self.ts[k + 1] - self.ts[km]) * h
        m1 = (x[kp] - x[k]) / (self.ts[kp] - self.ts[k]) * h
        s2, s3 = s * s, s * s * s
        return ((2 * s3 - 3 * s2 + 1) * x[k] + (s3 - 2 * s2 + s) * m0
                + (-2 * s3 + 3 * s2) * x[k + 1] + (s3 - s2) * m1)


class ObserverSolution(eqx.Module):
    """Result of :func:`solve_observer`; every array is indexed by frame first.

    ``std`` is the estimator's own standard deviation of (fx, fy, u0, v0)
    (``intrinsics_std``; NaN for estimators that report none). ``estimator_state``
    is the estimator's whole state per frame with ``save_state=True``, else None.
    ``dropped`` says, per frame, which tracks the estimator's gate has dropped for
    good (None for an estimator without a gate).
    D = 2N + 4 (the paper's state, eq 13), R = 2N - 2 (its output y)."""

    ts: Float[Array, " T"]
    state: Float[Array, "T D"]
    theta: Float[Array, "T 6"]
    intrinsics: Float[Array, "T 4"]
    principal_point_alt: Float[Array, "T 2"]
    output_error: Float[Array, "T R"]
    result: RESULTS
    num_steps: Int[Array, ""]
    std: Float[Array, "T 4"]
    estimator_state: PyTree = None
    dropped: Bool[Array, "T N"] | None = None

    @property
    def successful(self) -> Bool[Array, "*batch"]:
        """The solve succeeded and every estimate is finite (``result`` says which failed)."""
        return self.result == RESULTS.successful


def _vector_field(t, state, args):
    estimator, path = args
    pixels, omega, mask = path.evaluate(t)
    return estimator.vector_field(t, state, pixels, omega, mask)


def step_grid(ts: Float[ArrayLike, " T"], substeps: int) -> Float[Array, " S"]:
    """Every frame time, with ``substeps`` equal steps in each interval."""
    return jnp.concatenate([_interval_steps(ts, substeps).reshape(-1), ts[-1:]])


def _interval_steps(ts, substeps: int) -> Float[Array, "I K"]:
    """The step start times inside each frame interval, (T-1, substeps)."""
    frac = jnp.arange(substeps) / substeps
    return ts[:-1, None] + (ts[1:] - ts[:-1])[:, None] * frac[None, :]


def _saver(estimator, save_state):
    """What is kept per frame: the paper's state, the reported std, [the state], the
    dropped tracks (None without a gate), whether the estimator explains the data so far."""
    return lambda y: (estimator.paper_state(y), estimator.intrinsics_std(y), y if save_state else None,
                      estimator.dropped_tracks(y), estimator.explains(y))


def _passes(estimator, ts, run):
    """``run(estimator, n_frames) -> (saved, result, num_steps)``, once, or for a
    two-pass estimator (``relinearise_time`` t_r > 0) twice: the second pass linearised
    about the first's intrinsics at the frame nearest t_r, frame i. Frames before i keep
    the first pass's values (each estimate then uses only data up to its own time), the
    others the second pass's, ``dropped`` included; the first failure and the steps of
    both passes are reported. The first pass is needed up to frame i only, so it runs
    the frames up to i (``n_frames`` = i + 1; None: all) and holds its state after.
    The two passes are traced one after the other: as a ``lax.scan`` of length 2 (one
    traced body) the solve ran at half the speed on CPU. Only estimators with an update
    relinearise."""
    t_r = estimator.relinearise_time() if estimator.has_update else 0.0
    if not t_r:
        return run(estimator, None)
    i = jnp.argmin(jnp.abs(ts - (ts[0] + t_r)))
    first = run(estimator.with_reference(jnp.zeros(4, ts.dtype), -jnp.inf), i + 1)   # -inf: no reference
    k = split_state(first[0][0][i])[2]
    second = run(estimator.with_reference(k, ts[i]), None)
    (s0, r0, n0), (s1, r1, n1) = first, second
    before = jnp.arange(ts.shape[0]) < i
    saved = jax.tree_util.tree_map(
        lambda a, b: jnp.where(before.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), s0, s1)
    enum = r0._enumeration   # diffrax's RESULTS or ours, whichever ``run`` returns
    return saved, enum.where(r0 == enum.successful, r1, r0), n0 + n1


@eqx.filter_jit
def _solve(estimator, meas, intrinsics0, pixels0, solver, substeps, interpolation, adjoint, save_state):
    path = FramePath(meas.ts, meas.pixels, meas.omega, meas.mask, interpolation)
    if estimator.has_update:
        def run(est, n_frames):
            y0 = est.init(pixels0, meas.mask[0], intrinsics0)
            return _solve_intervals(est, meas, path, y0, solver, substeps, adjoint, _saver(est, save_state),
                                    n_frames)

        saved, result, num_steps = _passes(estimator, meas.ts, run)
        return _solution(estimator, meas, *saved, result, num_steps)
    y0 = estimator.init(pixels0, meas.mask[0], intrinsics0)
    grid = step_grid(meas.ts, substeps)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        solver,
        t0=meas.ts[0],
        t1=meas.ts[-1],
        dt0=None,
        y0=y0,
        args=(estimator, path),
        saveat=diffrax.SaveAt(ts=meas.ts),
        stepsize_controller=diffrax.StepTo(grid),
        max_steps=grid.shape[0],
        adjoint=adjoint,
        throw=False,
    )
    saved = jax.vmap(_saver(estimator, save_state))(sol.ys)
    return _solution(estimator, meas, *saved, sol.result, sol.stats["num_steps"])


def _solve_intervals(estimator, meas, path, y0, solver, substeps, adjoint, save, n_frames=None):
    """One diffeqsolve per frame interval (the grid of ``step_grid``), each followed
    by the discrete update at its end frame, as a ``lax.scan`` over the intervals;
    with ``n_frames``, only the frames before it (the state then held)."""
    ts = meas.ts
    grids = jnp.concatenate([_interval_steps(ts, substeps), ts[1:, None]], axis=1)  # rows of step_grid
    term = diffrax.ODETerm(_vector_field)

    def interval(carry, xs):
        grid, pixels, mask, k = xs

        def advance(carry):
            y, result, num_steps = carry
            sol = diffrax.diffeqsolve(
                term, solver, t0=grid[0], t1=grid[-1], dt0=None, y0=y, args=(estimator, path),
                saveat=diffrax.SaveAt(t1=True), stepsize_controller=diffrax.StepTo(grid),
                max_steps=substeps, adjoint=adjoint, throw=False,
            )
            y = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
            y = estimator.update(grid[-1], y, pixels, mask)
            # keep the first failure
            result = diffrax.RESULTS.where(result == diffrax.RESULTS.successful, sol.result, result)
            return y, result, num_steps + sol.stats["num_steps"]

        carry = advance(carry) if n_frames is None else jax.lax.cond(k < n_frames, advance, lambda c: c, carry)
        return carry, save(carry[0])

    init = (y0, diffrax.RESULTS.successful, jnp.asarray(0))
    xs = (grids, meas.pixels[1:], meas.mask[1:], jnp.arange(1, ts.shape[0]))
    (_, result, num_steps), ys = jax.lax.scan(interval, init, xs)
    saved = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), save(y0), ys)
    return saved, result, num_steps


@eqx.filter_jit
def _solve_scan(estimator, meas, intrinsics0, pixels0, substeps, interpolation, save_state):
    def run(est, n_frames):
        y0 = est.init(pixels0, meas.mask[0], intrinsics0)
        saved = scan_states(est, meas, y0, substeps=substeps, interpolation=interpolation,
                            save=_saver(est, save_state), n_frames=n_frames)
        n = meas.ts.shape[0] if n_frames is None else jnp.minimum(n_frames, meas.ts.shape[0])
        return saved, RESULTS.successful, jnp.asarray((n - 1) * substeps)

    saved, result, num_steps = _passes(estimator, meas.ts, run)
    return _solution(estimator, meas, *saved, result, num_steps)


def _solution(estimator, meas, state, std, full, dropped, explained, result, num_steps) -> "ObserverSolution":
    y_hat, theta, k, alt = split_state(state)
    rows = jnp.repeat(meas.mask[:, 1:] & meas.mask[:, :1], 2, axis=1)
    y_meas = jax.vmap(output_from_pixels)(meas.pixels)
    err = jnp.where(rows, y_meas - y_hat, jnp.nan)
    result = judge(result, k, state)
    result = RESULTS.where((result == RESULTS.successful) & ~explained[-1], RESULTS.model_mismatch, result)
    result = RESULTS.where(estimator.valid(), result, RESULTS.invalid_input)
    return ObserverSolution(meas.ts, state, theta, k, alt, err, result, num_steps, std, full, dropped)


def solve_observer(
    estimator: AbstractEstimator,
    measurements: Recording,
    initial_intrinsics: Float[ArrayLike, "*batch K"],
    *,
    solver: diffrax.AbstractSolver = RK4(),
    substeps: int = 10,
    interpolation: str = "linear",
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
    throw: bool = True,
    method: str = "diffrax",
    save_state: bool = False,
    initial_pixels: Float[ArrayLike, "N 2"] | None = None,
) -> ObserverSolution:
    """Run an online estimator over recorded or simulated measurements.

    ``initial_intrinsics`` is ``[fx, fy, u0, v0]`` (eq 28 in the paper's runs), passed
    to ``estimator.init`` with the first frame's pixels and mask. An estimator with a
    discrete update (``has_update``) is updated at every frame t_1..t_{T-1}; both
    methods do that identically. ``save_state=True`` also returns the estimator's
    whole state per frame (``estimator_state``). ``initial_pixels`` replaces the first
    frame's pixels the estimator starts from (a start with an output error; the
    paper's starts from the measured ones). vmap-friendly over
    every array argument (gains, measurements, initial guess). For gradients use
    ``adjoint=diffrax.ForwardMode()`` (forward mode) or check reverse mode against
    finite differences (see docs).

    ``method="scan"`` runs the same RK4 scheme as a ``lax.scan`` over frames (see
    ``_scan_driver.py``; same answer to round-off, faster, for any estimator). It
    integrates with classic RK4 only (``solver`` must be ``RK4``); ``adjoint`` does not
    apply (JAX differentiates the scan directly, forward or reverse).

    ``result`` is a :class:`~camobs_jax._results.RESULTS`: the solver's code, or
    ``non_finite`` when an estimate is not finite, or ``invalid_input`` when the
    estimator's traced checks (``valid``) fail. With ``throw`` (concrete calls only)
    an unsuccessful result raises ``EstimationError``."""
    if method not in METHODS:
        raise CamobsInputError(f"method must be one of {METHODS}, got {method!r}")
    check_interpolation(interpolation)
    if substeps < 1:
        raise CamobsInputError(f"substeps must be >= 1, got {substeps}")
    estimator.check(measurements.n_points)
    k0 = jnp.asarray(initial_intrinsics, float)
    if k0.shape[-1:] != (4,):
        raise CamobsInputError(f"initial_intrinsics must be [fx, fy, u0, v0], got shape {k0.shape}")
    p0 = measurements.pixels[0] if initial_pixels is None else jnp.asarray(initial_pixels, float)
    if p0.shape != measurements.pixels.shape[-2:]:
        raise CamobsInputError(f"initial_pixels must have shape {measurements.pixels.shape[-2:]}, got {p0.shape}")
    concrete = not is_traced(measurements, k0)
    if concrete:   # clear errors, not NaNs
        validate_recording(measurements, min_frames=3)
        seen0 = np.asarray(measurements.mask[0])
        check_assumption_1(np.asarray(measurements.pixels[0])[seen0],
                           what=f"tracks seen in the first frame ({int(seen0.sum())} of {seen0.size})")
    if method == "scan":
        if type(solver) is not RK4:
            raise CamobsInputError(
                f"method='scan' integrates with classic RK4 only, got solver={type(solver).__name__}")
        sol = _solve_scan(estimator, measurements, k0, p0, substeps, interpolation, save_state)
    else:
        sol = _solve(estimator, measurements, k0, p0, solver, substeps, interpolation, adjoint, save_state)
    if throw and concrete:
        raise_if_failed(sol.result, "solve_observer")
    return sol
