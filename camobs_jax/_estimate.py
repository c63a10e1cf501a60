"""Intrinsics from a recording, by any method: the job behind ``camobs-jax estimate``.

One entry function, :func:`estimate`, for the batch fit (maximum likelihood), the
closed-form linear fit (eqs 14-15) and every registered online estimator
(``observer`` is the recommended one). It returns an :class:`Estimate` whose
``status`` (a :class:`~camobs_jax._results.RESULTS` name; ``result`` is the item)
says whether the numbers can be trusted: besides the solver's own code, an estimate
that is not finite, is implausible for the image, never moved from its start, or
still moves at the end is not ``successful``.

The job's checks speak result *names*, as RESULT.json does, so that the batch fit's
exported program (:mod:`camobs_jax._aot`) runs without importing diffrax."""

from __future__ import annotations

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np

from ._camera import INTRINSIC_NAMES
from ._errors import CamobsInputError
from ._estimators import KINDS, RECOMMENDED_KIND, Intrinsics
from ._recording import Recording
from ._result_names import NAMES
from ._scene import COLLINEAR_TOL, assumption_1_margin

METHODS = ("batch", "linear", "observer") + tuple(KINDS)
# An online estimate counts as still moving when it changes by more than this
# (relative) over the last WANDER_WINDOW seconds, and as unmoved below UNMOVED.
WANDER_TOL, WANDER_WINDOW, UNMOVED = 0.01, 1.0, 1e-9


@dataclasses.dataclass
class Estimate:
    """``intrinsics`` [fx, fy, u0, v0]; ``std`` (4,) or None when the method gives none;
    ``status`` a result name; ``details`` method-specific, JSON-ready."""

    method: str
    intrinsics: np.ndarray
    std: np.ndarray | None
    status: str
    details: dict

    @property
    def result(self):
        """The :class:`~camobs_jax._results.RESULTS` item of ``status``."""
        from ._results import result_from_name

        return result_from_name(self.status)

    @property
    def message(self) -> str:
        from ._results import RESULTS

        return RESULTS[self.result]

    @property
    def successful(self) -> bool:
        return self.status == "successful"


def plausibility(k, image_size) -> str:
    """``implausible`` unless f is within (0.05, 20) image widths and the principal
    point lies in the image; ``non_finite`` for NaN/inf."""
    k = np.asarray(k, float)
    w, h = image_size
    if not np.all(np.isfinite(k)):
        return "non_finite"
    ok = 0.05 * w < k[0] < 20 * w and 0.05 * w < k[1] < 20 * w and 0 <= k[2] <= w and 0 <= k[3] <= h
    return "successful" if ok else "implausible"


# An estimate "explains" the tracks when predicting every track from its first
# observation with it (and the gyro) leaves a residual within these bounds.
EXPLAIN_FACTOR, EXPLAIN_FLOOR = 10.0, 2.0   # × the tracks' own noise level; px


def track_noise(rec: Recording) -> float:
    """The tracks' noise level in px, from their second differences (a white error of
    std σ gives second differences of std σ√6; the motion itself adds ~0.1 px at 30 fps):
    a robust (median-absolute-deviation) estimate over every observed triple."""
    px, m = np.asarray(rec.pixels), np.asarray(rec.mask)
    ok = m[2:] & m[1:-1] & m[:-2]
    d2 = (px[2:] - 2 * px[1:-1] + px[:-2])[ok]
    if d2.size == 0:
        return float("nan")
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0))) / np.sqrt(6.0))


def explanation_rms(rec: Recording, k) -> float:
    """RMS (px) of the observed pixels minus those predicted from each track's first
    observation by intrinsics ``k`` and the gyro (eq 6 under the integrated rotation)."""
    from ._batch import ReprojectionModel, initial_bearings

    model = ReprojectionModel.from_tracks(rec)
    k = jnp.asarray(k, float)
    r = np.asarray(model.residuals(model.pack(k, initial_bearings(k, model))))
    return float(np.sqrt(np.sum(r**2) / max(int(model.n_observations), 1)))


def consistency(rec: Recording, k) -> tuple[str, float, float]:
    """``implausible`` when ``k`` does not explain the tracks: the residual of
    :func:`explanation_rms` exceeds ``EXPLAIN_FACTOR`` × the tracks' noise and
    ``EXPLAIN_FLOOR`` px. An estimate can be plausible for the image (an f of 4295 px
    is a telephoto lens) and still be wrong by 500 %: the data say so."""
    rms, noise = explanation_rms(rec, k), track_noise(rec)
    bad = not np.isfinite(rms) or rms > max(EXPLAIN_FACTOR * (noise if np.isfinite(noise) else 0.0), EXPLAIN_FLOOR)
    return ("implausible" if bad else "successful"), rms, noise


def _worst(*names: str) -> str:
    """The first result name that is not ``successful``."""
    return next((n for n in names if n != "successful"), "successful")


def _name(result) -> str:
    from ._results import result_name

    return result_name(result)


def settling(ts, ks, k0, std=None) -> str:
    """``not_converged`` when an online estimate never moved from its start ``k0`` or
    still changes by more than ``WANDER_TOL`` over the last ``WANDER_WINDOW`` s (and,
    for an estimator that reports its std, by more than 3 of them: a filter still
    moving within its own uncertainty is settling as it should)."""
    ts, ks, k0 = np.asarray(ts), np.asarray(ks), np.asarray(k0)
    if np.all(np.abs(ks[-1] - k0) <= UNMOVED * np.abs(k0)):
        return "not_converged"
    last = ts >= ts[-1] - WANDER_WINDOW
    if last.sum() >= 2:
        spread = ks[last].max(0) - ks[last].min(0)
        moving = spread > WANDER_TOL * np.abs(ks[-1])
        if std is not None and np.all(np.isfinite(std)):
            moving &= spread > 3 * np.asarray(std)
        if np.any(moving):
            return "not_converged"
    return "successful"


def start_frame(rec: Recording) -> tuple[int, np.ndarray]:
    """The first frame whose observed tracks satisfy Assumption 1 (N >= 4, not
    collinear), and those tracks: an online estimator follows them from there."""
    mask, px = np.asarray(rec.mask), np.asarray(rec.pixels)
    for k in range(mask.shape[0]):
        if mask[k].sum() >= 4 and assumption_1_margin(px[k][mask[k]]) >= COLLINEAR_TOL:
            return k, np.nonzero(mask[k])[0]
    raise CamobsInputError("no frame has 4 or more tracks that are not collinear (Assumption 1)")


def online_guess(rec: Recording) -> tuple[np.ndarray, str]:
    """The start of an online estimator: the linear estimate when plausible, else the
    generic guess (f = image width, principal point = image centre)."""
    from ._linear import calibrate_linear

    w, h = rec.image_size
    lin = calibrate_linear(rec, throw=False)
    if bool(lin.successful) and plausibility(lin.intrinsics, rec.image_size) == "successful":
        return np.asarray(lin.intrinsics, float), "linear"
    return np.array([w, w, w / 2, h / 2], float), "generic"


def _fields(k, std=None) -> dict:
    return {"intrinsics": np.asarray(k, float), "std": None if std is None else np.asarray(std, float)}


# The loss of ``estimate --method batch`` unless ``--loss`` says otherwise: real
# tracks include some that follow moving things or slip, and on clean data the Huber
# fit is within ~0.2 std of plain ML (tests/test_robust.py).
DEFAULT_BATCH_LOSS = "huber"


def _batch(rec, *, bias, initial, gyro_std=None, time_offset=False, loss=DEFAULT_BATCH_LOSS):
    options = {}
    if gyro_std is not None:
        options["gyro_std"] = float(gyro_std)
    raw = time_offset and rec.gyro_t is not None
    n_axes = 3 if rec.has_omega_z else 2
    if time_offset:
        options["estimate_time_offset"] = True
    if raw:   # the offset is resolved finer from the gyro at its own rate
        options.update(gyro_t=rec.gyro_t, gyro=rec.gyro[:, :n_axes])
    if options:
        from ._batch import calibrate_batch

        res = calibrate_batch(rec, estimate_gyro_bias=bias, initial_intrinsics=initial, throw=False, loss=loss,
                              **options)
        status = _name(res.result)
    else:
        res, status = _exported_batch(rec, bias=bias, initial=initial, loss=loss)
    k = np.asarray(res.intrinsics)
    # An implausible estimate says more (units, axes) than the solver's code for it.
    result = _worst(plausibility(k, rec.image_size), status)
    details = {"iterations": int(res.num_steps), "residual_rms": float(res.residual_rms),
               "residual_units": "px (reprojection)", "noise_std": float(res.noise_std),
               "covariance": np.asarray(res.covariance).tolist(),
               "initial": np.asarray(res.initial_intrinsics).tolist(), **_robust_details(rec, res, loss)}
    if gyro_std is not None:
        details["gyro_std"] = float(gyro_std)
    if time_offset:
        details["time_offset"] = float(res.time_offset)
        details["time_offset_std"] = float(res.time_offset_std)
        details["gyro_stream"] = (f"raw ({int(rec.gyro_t.shape[0])} samples)" if raw
                                  else "frame-rate (the tracks' omega)")
    if bias:
        details["gyro_bias"] = np.asarray(res.gyro_bias)[:n_axes].tolist()
        details["gyro_bias_std"] = np.asarray(res.gyro_bias_std)[:n_axes].tolist()
    return Estimate("batch", k, np.asarray(res.std), result, details)


def _robust_details(rec, res, loss) -> dict:
    """The loss, the rejected tracks (1-based file columns, as ``tracks_used``), each
    track's mean final weight over its observed frames (0 when rejected) and its
    median normalised residual |e|/σ̂ (the outlier test's statistic)."""
    mask = np.asarray(rec.mask)
    w = np.asarray(res.weights)
    n_obs = mask.sum(axis=0)
    mean_w = np.where(n_obs > 0, (w * mask).sum(axis=0) / np.maximum(n_obs, 1), 0.0)
    ids = np.asarray(rec.track_ids) + 1
    return {"loss": loss, "rejected_tracks": [int(i) for i in ids[np.asarray(res.rejected_tracks)]],
            "track_columns": [int(i) for i in ids], "track_weights": [float(v) for v in mean_w],
            "track_residual": [float(v) for v in np.asarray(res.track_residual)]}


def _exported_batch(rec, *, bias, initial, loss=DEFAULT_BATCH_LOSS):
    """``calibrate_batch`` on the frame-rate model as one exported program
    (:mod:`camobs_jax._aot`): a second ``estimate`` on same-shaped tracks skips its
    tracing, and imports neither optimistix nor diffrax. Returns the
    :class:`~camobs_jax._batch.BatchResult` fields (a namespace) and the result name.
    ``rec`` is validated already."""
    from ._aot import exported_call

    size, has_z, has_initial = rec.image_size, rec.has_omega_z, initial is not None

    def fit(ts, pixels, omega, mask, k0):   # traced only when no program is kept yet
        from ._batch import BatchResult, calibrate_batch
        from ._results import result_index

        r = Recording(ts, pixels, omega, mask, image_size=size, has_omega_z=has_z)
        res = calibrate_batch(r, estimate_gyro_bias=bias, initial_intrinsics=k0 if has_initial else None,
                              throw=False, loss=loss)
        out = {f.name: getattr(res, f.name) for f in dataclasses.fields(BatchResult)
               if f.name != "result" and getattr(res, f.name) is not None}
        out["result"] = result_index(res.result)
        return out

    k0 = np.zeros(4) if initial is None else np.asarray(initial, float)
    out = exported_call("calibrate_batch", fit, (rec.ts, rec.pixels, rec.omega, rec.mask, k0),
                        dict(image_size=size, has_omega_z=has_z, bias=bias, has_initial=has_initial, loss=loss))
    status = NAMES[int(out.pop("result"))]
    return types.SimpleNamespace(**out), status


def _linear(rec, *, bandwidth):
    from ._linear import DEFAULT_BANDWIDTH, calibrate_linear

    bandwidth = DEFAULT_BANDWIDTH if bandwidth is None else bandwidth
    res = calibrate_linear(rec, bandwidth=bandwidth, throw=False)
    k = np.asarray(res.intrinsics)
    result = _worst(plausibility(k, rec.image_size), _name(res.result))
    details = {"iterations": 0, "residual_rms": float(res.residual_rms),
               "residual_units": "px/s (filtered regression)",
               "principal_point_alt": np.asarray(res.principal_point_alt).tolist(), "bandwidth": float(bandwidth)}
    return Estimate("linear", k, None, result, details)


def _noise_options(opts, part, *, pixel_std, gyro_std, bias, given: bool):
    """The online estimator's noise model from the command line, or from the data:
    without ``pixel_std`` an estimator that has one gets :func:`track_noise` of the
    tracks (a median-absolute-deviation estimate from their second differences)."""
    keys = {f.name for f in dataclasses.fields(opts)}
    kind = type(opts).TAG
    for flag, value, key in (("--pixel-std", pixel_std, "pixel_std"), ("--gyro-std", gyro_std, "gyro_std"),
                             ("--bias", bias or None, "estimate_bias")):
        if value is not None and key not in keys:
            raise CamobsInputError(f"{flag} has no effect with the {kind!r} estimator (it has no noise model); "
                                   f"use --method ekf")
    for flag, value, lo_open in (("--pixel-std", pixel_std, True), ("--gyro-std", gyro_std, False)):
        if value is not None and not (np.isfinite(value) and (value > 0 if lo_open else value >= 0)):
            raise CamobsInputError(f"{flag} must be a finite number {'>' if lo_open else '>='} 0, got {value}")
    changes, sources = {}, {}
    per_track = getattr(opts, "pixel_std_per_track", None) is not None
    if "pixel_std" in keys:
        if pixel_std is not None:
            changes["pixel_std"], sources["pixel_std_source"] = float(pixel_std), "given"
            if per_track:   # the flag replaces the config's σ per track (else it would be ignored)
                changes["pixel_std_per_track"] = None
        elif per_track:
            sources["pixel_std_source"] = "config: pixel_std_per_track"
        elif not given:
            noise = track_noise(part)
            if not np.isfinite(noise) or noise <= 0:
                raise CamobsInputError("cannot estimate the pixel noise from these tracks; pass --pixel-std")
            changes["pixel_std"] = noise
            sources["pixel_std_source"] = "estimated: MAD of the tracks' second differences / sqrt(6)"
    if "gyro_std" in keys and gyro_std is not None:
        changes["gyro_std"] = float(gyro_std)
    if bias:
        changes["estimate_bias"] = True
    return dataclasses.replace(opts, **changes), sources


def _history(sol, has_std: bool) -> dict:
    ks, sd = np.asarray(sol.intrinsics), np.asarray(sol.std)
    out = {"t": np.asarray(sol.ts).tolist()}
    for i, name in enumerate(INTRINSIC_NAMES):
        out[name] = ks[:, i].tolist()
    if has_std:
        for i, name in enumerate(INTRINSIC_NAMES):
            out[f"std_{name}"] = sd[:, i].tolist()
    return out


def _online(rec, method, *, initial, options, pixel_std=None, gyro_std=None, bias=False):
    from ._solve import solve_observer

    kind = RECOMMENDED_KIND if method == "observer" else method
    start, sel = start_frame(rec)
    part = rec.select(slice(start, None), sel)
    if initial is None:
        guess, source = online_guess(rec)
    else:
        guess, source = np.asarray(initial, float), "given"
    opts = KINDS[kind]() if options is None else options
    opts, noise_sources = _noise_options(opts, part, pixel_std=pixel_std, gyro_std=gyro_std, bias=bias,
                                         given=options is not None)
    opts = dataclasses.replace(opts, initial=Intrinsics.of(guess.tolist()))
    est = opts.design(part)
    if est.joins_late_tracks:   # every track that is ever seen, from the start frame on
        sel = np.nonzero(np.asarray(rec.mask)[start:].any(axis=0))[0]
        part = rec.select(slice(start, None), sel)
        est = opts.design(part)
    sol = solve_observer(est, part, jnp.asarray(guess), substeps=opts.substeps, interpolation=opts.interpolation,
                         method=opts.driver, throw=False, save_state=bias)
    ks = np.asarray(sol.intrinsics)
    k = ks[-1]
    std = np.asarray(sol.std[-1])
    has_std = bool(np.all(np.isfinite(std)))
    # Tracks dropped by the estimator's gate are judged as outliers: left out of the
    # consistency check and of the output-error RMS (rows relative to a dropped point 1 too).
    dropped = None if sol.dropped is None else np.asarray(sol.dropped)
    kept = np.arange(part.n_points) if dropped is None else np.nonzero(~dropped[-1])[0]
    result = _worst(plausibility(k, rec.image_size), _name(sol.result),
                    settling(sol.ts, ks, guess, std if has_std else None))
    if result != "successful":
        explained = (result, np.nan, np.nan)
    elif kept.size == 0:
        explained = ("implausible", np.nan, np.nan)   # every track dropped
    else:
        explained = consistency(part.select(slice(None), kept), k)
    result = _worst(result, explained[0])
    err = np.asarray(sol.output_error)
    if dropped is not None:
        err = np.where(np.repeat(dropped[:, 1:] | dropped[:, :1], 2, axis=1), np.nan, err)
    rms = float(np.sqrt(np.nanmean(err**2))) if np.any(np.isfinite(err)) else float("nan")
    details = {"kind": kind, "iterations": int(sol.num_steps), "residual_rms": rms,
               "residual_units": "px (output error y - ŷ)", "initial": guess.tolist(),
               "initial_source": source, "start_time": float(part.ts[0]),
               "explanation_rms": explained[1], "track_noise": explained[2],
               "tracks_used": [int(rec.track_ids[i]) + 1 for i in sel], **noise_sources}
    if dropped is not None:   # the gate's verdict: track ids (as tracks_used) and when each was dropped
        gone = np.nonzero(dropped[-1])[0]
        details["tracks_dropped"] = [int(rec.track_ids[sel[i]]) + 1 for i in gone]
        details["tracks_dropped_at"] = [float(part.ts[int(np.argmax(dropped[:, i]))]) for i in gone]
    for key in ("pixel_std", "gyro_std", "gate_probability", "gate_px"):
        if getattr(opts, key, None) is not None:
            details[key] = float(getattr(opts, key))
    if bias:
        n_b = 3 if rec.has_omega_z else 2
        last = jax.tree_util.tree_map(lambda a: a[-1], sol.estimator_state)
        details["gyro_bias"] = np.asarray(est.bias(last))[:n_b].tolist()
        cov = np.asarray(last.cov)
        n = part.n_points
        details["gyro_bias_std"] = np.sqrt(np.diag(cov)[2 * n + 4 : 2 * n + 4 + n_b]).tolist()
    details["history"] = _history(sol, has_std)
    return Estimate(method, k, std if has_std else None, result, details)


def estimate(rec: Recording, method: str = "batch", *, initial=None, bias: bool = False,
             bandwidth: float | None = None, options=None, pixel_std: float | None = None,
             gyro_std: float | None = None, time_offset: bool = False, loss: str | None = None) -> Estimate:
    """Estimate [fx, fy, u0, v0] from a validated recording.

    ``method``: ``batch`` (maximum likelihood, ``calibrate_batch``; ``bias`` adds a
    constant gyro bias; ``gyro_std`` models white gyro noise of that std in rad/s per
    sample; ``time_offset`` estimates a camera-gyro time offset, from the raw gyro
    stream when the recording has one; ``loss`` ``huber`` (default), ``cauchy`` or
    ``linear`` (plain ML): see ``calibrate_batch``), ``linear`` (``calibrate_linear``; ``bandwidth`` its filter
    corner), ``observer`` (the recommended online estimator) or any ``[observer]``
    kind (``options`` its options; defaults otherwise). An online estimator with a
    noise model (``ekf``) takes ``pixel_std`` (px; default: estimated from the tracks'
    second differences, see :func:`track_noise`), ``gyro_std`` (rad/s per sample;
    default 0) and ``bias`` (a gyro bias in its state). ``initial`` is a start
    [fx, fy, u0, v0] (batch, online). Options that do not apply to the method are
    errors, not silently ignored."""
    if method not in METHODS:
        raise CamobsInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if pixel_std is not None and method in ("batch", "linear"):
        raise CamobsInputError("--pixel-std sets an online filter's noise model (--method ekf); the batch fit "
                               "estimates the pixel noise from its residuals")
    if gyro_std is not None and method == "linear":
        raise CamobsInputError("--gyro-std (gyro noise) is modelled by --method batch or ekf, not linear")
    if gyro_std is not None and method == "batch" and not (np.isfinite(gyro_std) and gyro_std >= 0):
        raise CamobsInputError(f"--gyro-std must be a finite number >= 0, got {gyro_std}")
    if loss is not None and method != "batch":
        raise CamobsInputError(f"--loss (a robust loss) applies to --method batch only, not {method}")
    if loss is not None and loss not in ("linear", "huber", "cauchy"):
        raise CamobsInputError(f"--loss must be linear, huber or cauchy, got {loss!r}")
    if time_offset and method != "batch":
        raise CamobsInputError("--time-offset (a camera-gyro time offset) is estimated by --method batch only")
    if bias and method == "linear":
        raise CamobsInputError("--bias (a gyro bias) is estimated by --method batch or ekf, not linear")
    if bandwidth is not None and method != "linear":
        raise CamobsInputError("--bandwidth is only available with --method linear")
    if bandwidth is not None and not (np.isfinite(bandwidth) and bandwidth > 0):
        raise CamobsInputError(f"--bandwidth must be a finite number > 0 rad/s, got {bandwidth}")
    if initial is not None:
        initial = np.asarray(initial, float)
        if initial.shape != (4,) or not np.all(np.isfinite(initial)) or np.any(initial[:2] <= 0):
            raise CamobsInputError(f"--initial must be 4 finite values FX FY U0 V0 with FX, FY > 0, "
                                   f"got {initial.tolist()}")
        if method == "linear":
            raise CamobsInputError("--initial has no effect with --method linear (it is closed form)")
    if method == "batch":
        return _batch(rec, bias=bias, initial=initial, gyro_std=gyro_std, time_offset=time_offset,
                      loss=DEFAULT_BATCH_LOSS if loss is None else loss)
    if method == "linear":
        return _linear(rec, bandwidth=bandwidth)
    return _online(rec, method, initial=initial, options=options, pixel_std=pixel_std, gyro_std=gyro_std,
                   bias=bias)
