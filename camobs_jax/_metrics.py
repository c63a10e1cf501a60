"""Per-trajectory metrics of an intrinsics estimate against the truth.

Computed on the device with fixed shapes, so they vmap over trajectories and only
a few numbers per run leave the accelerator. "Converged" uses a relative band:
every intrinsic within ``epsilon``·|truth| (the same band for fx, fy, u0, v0)."""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._errors import CamobsInputError
from ._options import check_bounds, param
from ._results import NAMES, RESULTS, as_result, result_index

# Every trajectory stores its result as an index into ``STATUS_NAMES`` (0 = successful).
STATUS_NAMES = NAMES
DIVERGE_BAND = 0.5   # d: the one divergence band of sweeps, experiments and metrics (50 %)

# Names and trailing shapes of the fields, in storage order (used by the sweep writer).
METRIC_FIELDS = {
    "converge_time": (),
    "converged": (),
    "final_error": (4,),
    "rms_error": (4,),
    "output_rms": (),
    "max_rel_error": (),
    "failed": (),
    "status": (),
}


def relative_error(estimate: Float[ArrayLike, "T 4"], truth: Float[ArrayLike, "T 4"]) -> Float[Array, "T 4"]:
    return jnp.abs(estimate - truth) / jnp.abs(truth)


def settle_time(ts: Float[ArrayLike, " T"], within: Bool[ArrayLike, " T"], hold: float = 0.0) -> Float[Array, ""]:
    """First time from which ``within`` holds at every later frame, and at least
    ``hold`` s before the end; inf if never (holding at the last frame alone does
    not count as "staying there")."""
    ok_from = jnp.flip(jnp.cumprod(jnp.flip(within.astype(jnp.int32)))).astype(bool)
    idx = jnp.argmax(ok_from)
    ok = ok_from[idx] & (idx < ts.shape[0] - 1) & (ts[idx] <= ts[-1] - hold + 1e-9)
    return jnp.where(ok, ts[idx], jnp.inf)


class MetricSpec(eqx.Module):
    """What the metrics measure: the band ``epsilon`` (relative), the settle time in
    s after which steady-state RMS values are taken, the relative error above which a
    run counts as diverged, and ``hold``: a run counts as converged only if it is in
    the band for at least ``hold`` s before the end (0 = the bare definition, under
    which a noisy run that wanders into the band at the last frame "converged")."""

    # Declared once (bounds, unit, doc): the sweep spec's [metrics] table takes these keys.
    epsilon: float = param(0.01, static=True, lo=0, lo_open=True,
                           doc='relative band for "converged" (every intrinsic within ε·truth, staying there)')
    settle: float = param(5.0, static=True, lo=0, unit="s", doc="time before the steady-state RMS metrics")
    diverge: float = param(DIVERGE_BAND, static=True, doc="the divergence band d (must exceed epsilon)")
    hold: float = param(0.0, static=True, lo=0, unit="s",
                        doc="converged only if inside the band at least this long before the end")

    def __check_init__(self):
        for f in dataclasses.fields(self):
            check_bounds(getattr(self, f.name), f.metadata["param"], f"[metrics] {f.name}")
        if not (self.diverge > self.epsilon):
            raise CamobsInputError(f"[metrics] diverge ({self.diverge!r}) must exceed epsilon ({self.epsilon!r})")


class TrajectoryMetrics(eqx.Module):
    """One run's summary (add leading batch axes under vmap).

    - ``converge_time``: first frame time from which every intrinsic stays within the
      ε band until the end of the run (and at least ``hold`` s before it); ``inf``
      when that never happens.
    - ``final_error``: estimate − truth at the last frame, px, order (fx, fy, u0, v0).
    - ``rms_error``: RMS of estimate − truth over frames with t ≥ settle, px.
    - ``output_rms``: RMS of the output error e = y − ŷ (eq 16) over observed rows of
      frames with t ≥ settle, px.
    - ``max_rel_error``: largest |relative error| of any intrinsic over the whole run.
    - ``failed``: the run's result was not successful (solver failure, a non-finite
      estimate or state, an invalid traced input, no scene), or at some frame with
      t ≥ settle fx or fy was off by more than a factor 1 + ``diverge`` (either way) or
      u0, v0 by more than ``diverge``·|truth| (``RESULTS.diverged``); ``status`` is the
      result's index in ``STATUS_NAMES``."""

    converge_time: Float[Array, ""]
    converged: Bool[Array, ""]
    final_error: Float[Array, "4"]
    rms_error: Float[Array, "4"]
    output_rms: Float[Array, ""]
    max_rel_error: Float[Array, ""]
    failed: Bool[Array, ""]
    status: Int[Array, ""]


def trajectory_metrics(
    ts: Float[ArrayLike, " T"],
    estimate: Float[ArrayLike, "T C"],
    truth: Float[ArrayLike, "T C"],
    output_error: Float[ArrayLike, "T M"],
    result: RESULTS | None = None,
    spec: MetricSpec = MetricSpec(),
    state: Float[ArrayLike, "T S"] | None = None,
) -> TrajectoryMetrics:
    """Metrics of one run; ``output_error`` may hold NaN for unobserved rows. ``state``
    (optional, e.g. the observer state) only enters the non-finite check: θ can blow
    up while 1/θ still reads as a finite (zero) focal length."""
    if ts.shape[0] < 2 or estimate.shape != (ts.shape[0], 4) or truth.shape != estimate.shape:
        raise CamobsInputError(
            f"trajectory_metrics needs ts (T,), estimate and truth (T, 4); got {ts.shape}, "
            f"{estimate.shape}, {truth.shape}")
    ts, estimate, truth, output_error = (jnp.asarray(a) for a in (ts, estimate, truth, output_error))
    err = estimate - truth
    rel = relative_error(estimate, truth)
    finite_t = jnp.all(jnp.isfinite(estimate), axis=-1)
    inside = jnp.all(rel <= spec.epsilon, axis=-1) & finite_t
    converge_time = settle_time(ts, inside, spec.hold)
    converged = jnp.isfinite(converge_time)

    after = ts >= ts[0] + spec.settle
    n_after = jnp.sum(after)
    # No frame after the settle time: no steady state to measure (NaN, not a fake 0).
    rms = jnp.sqrt(jnp.sum(jnp.where(after[:, None], err**2, 0.0), axis=0) / jnp.maximum(n_after, 1))
    rms = jnp.where(n_after > 0, rms, jnp.nan)
    seen = after[:, None] & ~jnp.isnan(output_error)
    n_seen = jnp.sum(seen)
    out_rms = jnp.sqrt(jnp.sum(jnp.where(seen, output_error**2, 0.0)) / jnp.maximum(n_seen, 1))
    out_rms = jnp.where(n_seen > 0, out_rms, jnp.nan)

    rel_max_t = jnp.max(jnp.where(jnp.isfinite(rel), rel, jnp.inf), axis=-1)
    max_rel = jnp.max(rel_max_t)
    # fx, fy are scales: a collapse towards 0 (θ1 or θ4 blowing up) is as bad as a blow-up,
    # so they must stay within a factor 1 + diverge of the truth; u0, v0 within diverge·|truth|.
    ratio = estimate[:, :2] / truth[:, :2]
    bad_t = (jnp.any((ratio > 1 + spec.diverge) | (ratio < 1 / (1 + spec.diverge)), axis=-1)
             | jnp.any(rel[:, 2:] > spec.diverge, axis=-1))
    # A transient excursion that recovers is not divergence: judge after the settle time
    # (the last frame if the run is shorter).
    steady = after | (jnp.arange(ts.shape[0]) == ts.shape[0] - 1)
    huge = jnp.any(steady & bad_t)
    all_finite = jnp.all(finite_t)
    if state is not None:
        all_finite = all_finite & jnp.all(jnp.isfinite(jnp.asarray(state)))
    res = RESULTS.successful if result is None else as_result(result)
    res = RESULTS.where((res == RESULTS.successful) & ~all_finite, RESULTS.non_finite, res)
    res = RESULTS.where((res == RESULTS.successful) & huge, RESULTS.diverged, res)
    status = result_index(res).astype(jnp.int32)
    return TrajectoryMetrics(converge_time, converged, err[-1], rms, out_rms, max_rel,
                             res != RESULTS.successful, status)


def solution_metrics(solution, truth, spec: MetricSpec = MetricSpec()) -> TrajectoryMetrics:
    """:func:`trajectory_metrics` of an ``ObserverSolution`` against a ``Truth``."""
    return trajectory_metrics(solution.ts, solution.intrinsics, truth.intrinsics, solution.output_error,
                              solution.result, spec, solution.state)
