"""The diffrax driver: measurements + estimator -> ObserverSolution.

Samples become a continuous path by interpolation between frames ("linear":
piecewise linear, causal; "cubic": Catmull-Rom, one frame of look-ahead). The
default solver is RK4 stepping exactly onto every frame time with ``substeps``
equal steps per frame interval (``diffrax.StepTo``), and saving at frame times.

``method="scan"`` integrates the same scheme (RK4, the same step and stage times,
the same path and masks) as a ``lax.scan`` over frames (``_scan.py``): the same
answer to round-off, 1.6-2.2x faster on CPU (benchmarks/bench_observer.py), and
what the sweeps use."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._camera import theta_from_intrinsics
from ._errors import CamobsInputError
from ._estimators import AbstractEstimator
from ._recording import Recording, is_traced, validate_recording
from ._regressor import output_from_pixels, split_state
from ._results import RESULTS, judge, raise_if_failed
from ._scan import scan_states
from ._scene import check_assumption_1
from ._solvers import RK4

METHODS = ("diffrax", "scan")


class FramePath(eqx.Module):
    """Frame samples as a function of time (pixels, ω, mask)."""

    ts: Float[Array, " T"]
    pixels: Float[Array, "T N 2"]
    omega: Float[Array, "T 3"]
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
    """Result of :func:`solve_observer`; every array is indexed by frame first."""

    ts: Float[Array, " T"]
    state: Float[Array, "T S"]
    theta: Float[Array, "T 6"]
    intrinsics: Float[Array, "T 4"]
    principal_point_alt: Float[Array, "T 2"]
    output_error: Float[Array, "T M"]
    result: RESULTS
    num_steps: Int[Array, ""]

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
    frac = jnp.arange(substeps) / substeps
    inner = ts[:-1, None] + (ts[1:] - ts[:-1])[:, None] * frac[None, :]
    return jnp.concatenate([inner.reshape(-1), ts[-1:]])


@eqx.filter_jit
def _solve(estimator, meas, theta0, solver, substeps, interpolation, adjoint):
    path = FramePath(meas.ts, meas.pixels, meas.omega, meas.mask, interpolation)
    y0 = estimator.init(meas.pixels[0], theta0)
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
    return _solution(estimator, meas, sol.ys, sol.result, sol.stats["num_steps"])


@eqx.filter_jit
def _solve_scan(estimator, meas, theta0, substeps, interpolation):
    y0 = estimator.init(meas.pixels[0], theta0)
    ys = scan_states(estimator, meas, y0, substeps=substeps, interpolation=interpolation)
    num_steps = jnp.asarray((meas.ts.shape[0] - 1) * substeps)
    return _solution(estimator, meas, ys, RESULTS.successful, num_steps)


def _solution(estimator, meas, ys, result, num_steps) -> "ObserverSolution":
    state = jax.vmap(estimator.paper_state)(ys)
    y_hat, theta, k, alt = split_state(state)
    rows = jnp.repeat(meas.mask[:, 1:] & meas.mask[:, :1], 2, axis=1)
    y_meas = jax.vmap(output_from_pixels)(meas.pixels)
    err = jnp.where(rows, y_meas - y_hat, jnp.nan)
    result = judge(result, k, state)
    result = RESULTS.where(estimator.valid(), result, RESULTS.invalid_input)
    return ObserverSolution(meas.ts, state, theta, k, alt, err, result, num_steps)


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
) -> ObserverSolution:
    """Run an online estimator over recorded or simulated measurements.

    ``initial_intrinsics`` is ``[fx, fy, u0, v0]`` (eq 28 in the paper's runs); the
    output states start from the first frame's measured pixels. vmap-friendly over
    every array argument (gains, measurements, initial guess). For gradients use
    ``adjoint=diffrax.ForwardMode()`` (forward mode) or check reverse mode against
    finite differences (see docs).

    ``method="scan"`` runs the same RK4 scheme as a ``lax.scan`` over frames (see
    ``_scan.py``; same answer to round-off, faster, for any estimator). It
    integrates with classic RK4 only (``solver`` must be ``RK4``); ``adjoint`` does not
    apply (JAX differentiates the scan directly, forward or reverse).

    ``result`` is a :class:`~camobs_jax._results.RESULTS`: the solver's code, or
    ``non_finite`` when an estimate is not finite, or ``invalid_input`` when the
    estimator's traced checks (``valid``) fail. With ``throw`` (concrete calls only)
    an unsuccessful result raises ``EstimationError``."""
    if method not in METHODS:
        raise CamobsInputError(f"method must be one of {METHODS}, got {method!r}")
    if interpolation not in ("linear", "cubic"):
        raise CamobsInputError(f"interpolation must be 'linear' or 'cubic', got {interpolation!r}")
    if substeps < 1:
        raise CamobsInputError(f"substeps must be >= 1, got {substeps}")
    estimator.check(measurements.n_points)
    k0 = jnp.asarray(initial_intrinsics, float)
    if k0.shape[-1:] != (4,):
        raise CamobsInputError(f"initial_intrinsics must be [fx, fy, u0, v0], got shape {k0.shape}")
    concrete = not is_traced(measurements, k0)
    if concrete:   # clear errors, not NaNs
        validate_recording(measurements, min_frames=3)
        seen0 = np.asarray(measurements.mask[0])
        check_assumption_1(np.asarray(measurements.pixels[0])[seen0],
                           what=f"tracks seen in the first frame ({int(seen0.sum())} of {seen0.size})")
    theta0 = theta_from_intrinsics(k0)
    if method == "scan":
        if type(solver) is not RK4:
            raise CamobsInputError(
                f"method='scan' integrates with classic RK4 only, got solver={type(solver).__name__}")
        sol = _solve_scan(estimator, measurements, theta0, substeps, interpolation)
    else:
        sol = _solve(estimator, measurements, theta0, solver, substeps, interpolation, adjoint)
    if throw and concrete:
        raise_if_failed(sol.result, "solve_observer")
    return sol
