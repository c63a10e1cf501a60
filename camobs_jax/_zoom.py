r"""Zoom: intrinsics that change during a recording, fitted in batch as a
piecewise-constant fx(t), fy(t), u0(t), v0(t) (issue 18, item 5).

The paper's experiment 3 (eq 29, Figs 7-8) changes the intrinsics during the run
and lets the observer follow them online. A zoom lens does the same in steps: the
focal length holds, moves for a fraction of a second, and holds again. Here the
batch fit of :func:`~camobs_jax.calibrate_batch` (maximum likelihood on the
reprojection error, eqs 5-7 with the gyro's rotations) is run on each constant
stretch:

- **Segments.** The recording is cut at transitions: given (``breakpoints`` ± a
  ``guard``), or detected (below). Each segment is fitted by ``calibrate_batch``
  on the whole recording with every frame outside the segment masked out, so all
  fits have one shape: one compiled program for every window and segment.
- **Status.** Each segment's fit is judged as :func:`~camobs_jax.estimate` judges
  one: the solver's code, then the adequacy check (:mod:`camobs_jax._adequacy`: do
  the constant intrinsics explain the segment's tracks to their own noise?), then
  identification (every intrinsic's std at most ``IDENTIFIED_FRACTION`` of its
  value). The zoom fit is ``successful`` only when every segment is. A change left
  inside a segment (a breakpoint missed, or none given) leaves a misfit of the
  size of the change's pixel motion, and the adequacy check calls it
  ``model_mismatch``.
- **Detection.** Windows of ``window`` s every ``stride`` s are fitted the same
  way. A window whose fit does not explain its tracks holds a change; so do two
  consecutive explained windows whose fx or fy differ by more than ``change_z``
  combined std. The transition is then the span between the end of the last
  explained window before the change and the start of the first after it (their
  overlap when they overlap): it holds the change, to within the stride.
- **fx(t).** Each segment's estimate and std hold over its frames; across a
  transition the values and stds are interpolated linearly between the segments
  around it and the frames are flagged ``in_transition`` (not estimated there)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._adequacy import Adequacy, adequacy
from ._errors import CamobsInputError
from ._recording import MIN_FRAMES, Recording

# calibrate_batch options a zoom fit passes through (the rest change what a segment's
# parameters are, and the adequacy check would count them wrong).
BATCH_OPTIONS = ("pixel_std", "estimate_gyro_bias", "loss", "max_steps")
# Two explained windows differ when an intrinsic moves by more than this many
# combined std: overlapping windows share frames, so this is conservative.
CHANGE_Z = 5.0
DEFAULT_WINDOW = 1.0   # s
DEFAULT_GUARD = 0.25   # s, each side of a given breakpoint
# Frame times are compared to segment bounds with this slack (s): a frame on a bound is in.
_SLACK = 1e-9


@dataclasses.dataclass(frozen=True)
class ZoomSegment:
    """One constant stretch: ``start``, ``stop`` (s) the first and last frame fitted,
    ``n_frames``; ``intrinsics`` [fx, fy, u0, v0] and ``std`` (px); ``status``
    (``successful``, the solver's code, ``model_mismatch`` or ``not_identified``);
    ``adequacy`` the verdict on its residuals; ``after_transition`` /
    ``before_transition`` whether a transition borders it; ``batch`` the
    :class:`~camobs_jax.BatchResult`."""

    start: float
    stop: float
    n_frames: int
    intrinsics: np.ndarray
    std: np.ndarray
    status: str
    adequacy: Adequacy
    after_transition: bool
    before_transition: bool
    batch: object = dataclasses.field(repr=False)

    def to_dict(self) -> dict:
        return {"start": self.start, "stop": self.stop, "n_frames": self.n_frames,
                "intrinsics": self.intrinsics.tolist(), "std": self.std.tolist(), "status": self.status,
                "after_transition": self.after_transition, "before_transition": self.before_transition,
                "adequacy": {"status": self.adequacy.status, "ratio": self.adequacy.ratio,
                             "threshold": self.adequacy.threshold, "noise_std": self.adequacy.noise_std,
                             "reasons": list(self.adequacy.reasons)}}


@dataclasses.dataclass(frozen=True)
class ZoomWindow:
    """A detection window: ``start``, ``stop`` (s), its constant fit's ``intrinsics``
    and ``std``, its ``status`` (as a segment's), and ``transition`` whether it is
    reported as holding a change (unexplained, or bordering a significant jump)."""

    start: float
    stop: float
    intrinsics: np.ndarray
    std: np.ndarray
    status: str
    transition: bool

    def to_dict(self) -> dict:
        return {"start": self.start, "stop": self.stop, "intrinsics": self.intrinsics.tolist(),
                "std": self.std.tolist(), "status": self.status, "transition": self.transition}


@dataclasses.dataclass(frozen=True)
class ZoomResult:
    """Result of :func:`calibrate_zoom`. ``status`` ``successful`` when every
    segment's is (else the first segment's that is not, or ``model_mismatch`` when
    no segment is left); ``ts`` (T,) the frame times; ``intrinsics`` (T, 4) and
    ``std`` (T, 4) [fx, fy, u0, v0](t) in px (see the module docstring for the
    transitions); ``in_transition`` (T,) the frames no segment fits; ``transitions``
    (K, 2) each transition's [start, stop] (s); ``segments`` and, when detected,
    ``windows``; ``reasons`` why it is not successful (empty when it is)."""

    status: str
    ts: np.ndarray
    intrinsics: np.ndarray
    std: np.ndarray
    in_transition: np.ndarray
    transitions: np.ndarray
    segments: tuple[ZoomSegment, ...]
    windows: tuple[ZoomWindow, ...] = ()
    reasons: tuple[str, ...] = ()

    @property
    def successful(self) -> bool:
        return self.status == "successful"

    @property
    def transition_times(self) -> np.ndarray:
        """(K,) the centre of each transition (s)."""
        return self.transitions.mean(axis=1) if len(self.transitions) else np.zeros(0)

    fx = property(lambda self: self.intrinsics[:, 0], doc="(T,) fx(t), px")
    fy = property(lambda self: self.intrinsics[:, 1], doc="(T,) fy(t), px")
    u0 = property(lambda self: self.intrinsics[:, 2], doc="(T,) u0(t), px")
    v0 = property(lambda self: self.intrinsics[:, 3], doc="(T,) v0(t), px")
    fx_std = property(lambda self: self.std[:, 0], doc="(T,) std of fx(t), px")
    fy_std = property(lambda self: self.std[:, 1], doc="(T,) std of fy(t), px")
    u0_std = property(lambda self: self.std[:, 2], doc="(T,) std of u0(t), px")
    v0_std = property(lambda self: self.std[:, 3], doc="(T,) std of v0(t), px")

    def to_dict(self) -> dict:
        return {"status": self.status, "reasons": list(self.reasons),
                "transitions": self.transitions.tolist(), "transition_times": self.transition_times.tolist(),
                "segments": [s.to_dict() for s in self.segments], "windows": [w.to_dict() for w in self.windows],
                "ts": self.ts.tolist(), "intrinsics": self.intrinsics.tolist(), "std": self.std.tolist(),
                "in_transition": self.in_transition.tolist()}


def _fit_one(rec: Recording, frames: Bool[Array, " T"], options: dict):
    from . import calibrate_batch

    return calibrate_batch(eqx.tree_at(lambda x: x.mask, rec, rec.mask & frames[:, None]), throw=False, **options)


# One program per recording shape: the frames a fit uses are a mask, not a slice, so
# every window and segment of a recording runs the same compiled fit.
_fit_jit = eqx.filter_jit(_fit_one)


def _fit_masks(rec: Recording, masks: np.ndarray, options: dict) -> list:
    """``calibrate_batch`` on ``rec`` with the frames outside each mask left out."""
    return [_fit_jit(rec, jnp.asarray(m), options) for m in masks]


def _judge(r, rec_mask: np.ndarray, frames: np.ndarray, options: dict) -> tuple[str, Adequacy, list]:
    """The fit ``r`` of the ``frames``: its status as :func:`estimate` would give it
    (solver, adequacy, identification), its adequacy, and why not successful."""
    from ._estimate import IDENTIFIED_FRACTION
    from ._results import result_name

    mask = rec_mask & frames[:, None]
    observed = int(np.sum(mask.any(axis=0)))
    n_bias = int(np.sum(np.asarray(r.gyro_bias_std) > 0)) if options.get("estimate_gyro_bias") else 0
    robust = options.get("loss", "linear") != "linear"
    ad = adequacy(np.asarray(r.residuals), mask, n_params=4 + 2 * observed + n_bias,
                  pixel_std=options.get("pixel_std"),
                  rejected=None if r.rejected_tracks is None else np.asarray(r.rejected_tracks), robust=robust)
    k, s = np.asarray(r.intrinsics), np.asarray(r.std)
    code = result_name(r.result)
    if code != "successful":
        return code, ad, [f"the solver's result is {code}"]
    if not ad.successful:
        return "model_mismatch", ad, ["constant intrinsics do not explain its tracks: " + "; ".join(ad.reasons)]
    bad = [n for n, v, e in zip(("fx", "fy", "u0", "v0"), k, s) if not (np.isfinite(e) and e <= IDENTIFIED_FRACTION * abs(v))]
    if bad:
        return "not_identified", ad, [f"not identified (std above {100 * IDENTIFIED_FRACTION:g} % of the value): "
                                      + ", ".join(bad)]
    return "successful", ad, []


def _frames(ts: np.ndarray, start: float, stop: float) -> np.ndarray:
    return (ts >= start - _SLACK) & (ts <= stop + _SLACK)


def _check_options(options: dict) -> dict:
    unknown = sorted(set(options) - set(BATCH_OPTIONS))
    if unknown:
        raise CamobsInputError(f"calibrate_zoom passes only {', '.join(BATCH_OPTIONS)} to calibrate_batch, got "
                               f"{', '.join(unknown)}")
    return {k: v for k, v in options.items() if v is not None}


def _check_positive(name: str, value, unit: str = "s") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CamobsInputError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise CamobsInputError(f"{name} must be a finite number > 0 ({unit}), got {value!r}")
    return v


def _given_transitions(ts: np.ndarray, breakpoints, guard: float) -> np.ndarray:
    b = np.asarray(breakpoints, float).reshape(-1) if len(breakpoints) else np.zeros(0)
    if not np.all(np.isfinite(b)):
        raise CamobsInputError(f"breakpoints must be finite times (s), got {list(breakpoints)!r}")
    if np.any(np.diff(b) <= 0):
        k = int(np.nonzero(np.diff(b) <= 0)[0][0])
        raise CamobsInputError(f"breakpoints must be strictly increasing: {b[k + 1]:g} s follows {b[k]:g} s")
    out = (b <= ts[0]) | (b >= ts[-1])
    if np.any(out):
        raise CamobsInputError(f"breakpoint {b[out][0]:g} s is outside the recording ({ts[0]:g} to {ts[-1]:g} s)")
    return np.stack([b - guard, b + guard], axis=1) if b.size else np.zeros((0, 2))


def _segments_between(ts: np.ndarray, transitions: np.ndarray) -> list[tuple[float, float]]:
    """The stretches of frames outside every transition (open intervals: a frame on a
    transition's bound belongs to the segment), as (first frame time, last)."""
    inside = np.zeros(ts.shape, bool)
    for a, b in transitions:
        inside |= (ts > a + _SLACK) & (ts < b - _SLACK)
    spans, start = [], None
    for k, t in enumerate(ts):
        if not inside[k] and start is None:
            start = t
        if start is not None and (inside[k] or k == len(ts) - 1):
            stop = ts[k - 1] if inside[k] else t
            spans.append((float(start), float(stop)))
            start = None
    return spans


def _detect(rec: Recording, ts: np.ndarray, window: float, stride: float, change_z: float, options: dict):
    """Fit constant intrinsics on windows; return the windows and the transitions."""
    starts = list(np.arange(ts[0], ts[-1] - window + _SLACK, stride))
    if not starts or starts[-1] + window < ts[-1] - _SLACK:
        starts.append(ts[-1] - window)   # the last window ends with the recording
    masks = np.stack([_frames(ts, s, s + window) for s in starts])
    res = _fit_masks(rec, masks, options)
    rec_mask = np.asarray(rec.mask)
    fits = []
    for i, s in enumerate(starts):
        status, _, _ = _judge(res[i], rec_mask, masks[i], options)
        fits.append((float(s), float(s + window), np.asarray(res[i].intrinsics), np.asarray(res[i].std), status))
    good = [i for i, f in enumerate(fits) if f[4] == "successful"]
    flagged = {i for i, f in enumerate(fits) if f[4] != "successful"}
    transitions = []
    if not good:
        return [ZoomWindow(*f, transition=True) for f in fits], np.array([[ts[0], ts[-1]]])
    if good[0] > 0:   # the recording starts inside a change
        transitions.append((ts[0], fits[good[0]][0]))
    for a, b in zip(good[:-1], good[1:]):
        ka, sa, kb, sb = fits[a][2], fits[a][3], fits[b][2], fits[b][3]
        z = np.abs(kb[:2] - ka[:2]) / np.sqrt(sa[:2] ** 2 + sb[:2] ** 2)
        if np.max(z) > change_z:
            end_a, start_b = fits[a][1], fits[b][0]
            transitions.append((min(end_a, start_b), max(end_a, start_b)))
            flagged |= {a, b} if end_a > start_b else set()
    if good[-1] < len(fits) - 1:   # ... or ends inside one
        transitions.append((fits[good[-1]][1], ts[-1]))
    windows = [ZoomWindow(*f, transition=i in flagged) for i, f in enumerate(fits)]
    return windows, np.array(transitions, float).reshape(-1, 2)


def calibrate_zoom(
    recording: Recording,
    *,
    breakpoints: Sequence[float | int] | Float[np.ndarray, " K"] | None = None,
    guard: float = DEFAULT_GUARD,
    window: float = DEFAULT_WINDOW,
    stride: float | None = None,
    change_z: float = CHANGE_Z,
    **batch_options,
) -> ZoomResult:
    """Piecewise-constant intrinsics [fx, fy, u0, v0](t) of a zooming recording, by
    :func:`~camobs_jax.calibrate_batch` on each constant segment (module docstring).

    - ``breakpoints`` (K,) s, strictly increasing, inside the recording: the
      transitions are [b - ``guard``, b + ``guard``] and their frames are left out;
      ``[]`` fits the whole recording as one constant segment. ``None`` (default)
      detects them from windowed fits: ``window`` s long (default 1 s), every
      ``stride`` s (default half the window), a change where a window's fit does
      not explain its tracks or fx or fy jump by more than ``change_z`` combined std
      between explained windows.
    - ``batch_options``: ``pixel_std``, ``estimate_gyro_bias``, ``loss``,
      ``max_steps``, passed to every ``calibrate_batch``.

    Every segment needs at least ``MIN_FRAMES`` frames (given breakpoints: else an
    error; detected: a shorter stretch is reported as part of the transition). The
    status is ``successful`` only when every segment's fit is (the adequacy check
    and identification, as :func:`~camobs_jax.estimate`). Bad input raises
    :class:`~camobs_jax.CamobsInputError`."""
    if not isinstance(recording, Recording):
        raise CamobsInputError(f"calibrate_zoom needs a Recording, got {type(recording).__name__}")
    options = _check_options(batch_options)
    ts = np.asarray(recording.ts, float)
    if ts.shape[0] < 2 * MIN_FRAMES:
        raise CamobsInputError(f"a zoom fit needs at least {2 * MIN_FRAMES} frames (two segments of {MIN_FRAMES}), "
                               f"got {ts.shape[0]}")
    rec_mask = np.asarray(recording.mask)
    windows: list[ZoomWindow] = []
    if breakpoints is not None:
        guard = float(guard)
        if not (math.isfinite(guard) and guard >= 0):
            raise CamobsInputError(f"guard must be a finite number >= 0 (s), got {guard!r}")
        transitions = _given_transitions(ts, list(np.atleast_1d(np.asarray(breakpoints, float))), guard)
        spans = _segments_between(ts, transitions)
        for j, (a, b) in enumerate(spans):
            n = int(_frames(ts, a, b).sum())
            if n < MIN_FRAMES:
                raise CamobsInputError(
                    f"segment {j + 1} ({a:g} to {b:g} s) has {n} frames; a fit needs at least {MIN_FRAMES}: move "
                    "the breakpoints apart or away from the recording's ends, or lower guard")
    else:
        window = _check_positive("window", window)
        stride = window / 2 if stride is None else _check_positive("stride", stride)
        change_z = _check_positive("change_z", change_z, "std")
        if stride > window:
            raise CamobsInputError(f"stride ({stride:g} s) must not exceed window ({window:g} s): frames between "
                                   "windows would go unjudged")
        n_w = int(_frames(ts, ts[0], ts[0] + window).sum())
        if n_w < MIN_FRAMES:
            raise CamobsInputError(f"window = {window:g} s holds {n_w} frames; a fit needs at least {MIN_FRAMES}: "
                                   "lengthen it")
        if window > ts[-1] - ts[0]:
            raise CamobsInputError(f"window = {window:g} s is longer than the recording ({ts[-1] - ts[0]:g} s)")
        windows, transitions = _detect(recording, ts, window, stride, change_z, options)
        spans = [(a, b) for a, b in _segments_between(ts, transitions) if _frames(ts, a, b).sum() >= MIN_FRAMES]
    return _assemble(recording, ts, rec_mask, spans, transitions, windows, options)


def _assemble(rec, ts, rec_mask, spans, transitions, windows, options) -> ZoomResult:
    """Fit the segments, judge them, and lay the intrinsics out on the frame times."""
    masks = np.stack([_frames(ts, a, b) for a, b in spans]) if spans else np.zeros((0, ts.size), bool)
    segments, reasons = [], []
    dt = float(np.median(np.diff(ts)))
    if spans:
        res = _fit_masks(rec, masks, options)
        for j, (a, b) in enumerate(spans):
            status, ad, why = _judge(res[j], rec_mask, masks[j], options)
            reasons += [f"segment {j + 1} ({a:g} to {b:g} s): {w}" for w in why]
            segments.append(ZoomSegment(
                a, b, int(masks[j].sum()), np.asarray(res[j].intrinsics), np.asarray(res[j].std), status, ad,
                after_transition=_borders(transitions[:, 1], a, dt), before_transition=_borders(-transitions[:, 0], -b, dt),
                batch=res[j]))
    in_transition = ~masks.any(axis=0)
    if segments:
        knots_t = np.concatenate([[s.start, s.stop] for s in segments])
        ks = np.stack([np.interp(ts, knots_t, np.repeat([s.intrinsics[i] for s in segments], 2)) for i in range(4)], 1)
        ss = np.stack([np.interp(ts, knots_t, np.repeat([s.std[i] for s in segments], 2)) for i in range(4)], 1)
        status = next((s.status for s in segments if s.status != "successful"), "successful")
    else:
        ks = ss = np.full((ts.size, 4), np.nan)
        status = "model_mismatch"
        reasons.append("no stretch of the recording is explained by constant intrinsics")
    return ZoomResult(status, ts, ks, ss, in_transition, transitions, tuple(segments), tuple(windows), tuple(reasons))


def _borders(ends: np.ndarray, t: float, dt: float) -> bool:
    """Whether a transition ending at one of ``ends`` is followed by a frame at ``t``
    within one frame interval (the first frame after it): time reversed for the end."""
    return bool(np.any((t - ends >= -_SLACK) & (t - ends <= dt + _SLACK)))
