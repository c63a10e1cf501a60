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
import sys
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
    explanation: str = ""

    @property
    def result(self):
        """The :class:`~camobs_jax._results.RESULTS` item of ``status``."""
        from ._results import result_from_name

        return result_from_name(self.status)

    @property
    def message(self) -> str:
        """The status's meaning, then what this estimate's checks found (for a
        ``model_mismatch``, the likely causes in the order of the evidence)."""
        from ._results import RESULTS

        text = RESULTS[self.result]
        return f"{text}. {self.explanation}" if self.explanation else text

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


def implausible_reason(k, image_size) -> str:
    """Which bound of :func:`plausibility` the estimate breaks, in words (empty when none)."""
    k = np.asarray(k, float)
    w, h = image_size
    out = []
    for name, f in zip(("fx", "fy"), k[:2]):
        if f <= 0:
            out.append(f"{name} = {f:.4g} is not positive: the tracks turn against the gyro about that axis, so a gyro "
                       "axis's sign (or an image axis) is flipped; rerun with imu_rotation auto (--imu-rotation auto)")
        elif not 0.05 * w < f < 20 * w:
            out.append(f"{name} = {f:.4g} px is {f / w:.3g} image widths")
    for name, c, size in (("u0", k[2], w), ("v0", k[3], h)):
        if not 0 <= c <= size:
            out.append(f"{name} = {c:.4g} px is outside the image (0 to {size:g})")
    return "; ".join(out)


def track_noise(rec: Recording) -> float:
    """The tracks' noise level in px, from their second differences (a white error of
    std σ gives second differences of std σ√6; the motion itself adds ~0.1 px at 30 fps):
    a robust (median-absolute-deviation) estimate over every observed triple. The
    EKF's pixel noise when none is given (the adequacy check uses the residuals'
    second differences instead, which the motion does not reach)."""
    px, m = np.asarray(rec.pixels), np.asarray(rec.mask)
    ok = m[2:] & m[1:-1] & m[:-2]
    d2 = (px[2:] - 2 * px[1:-1] + px[:-2])[ok]
    if d2.size == 0:
        return float("nan")
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0))) / np.sqrt(6.0))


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
    from ._aot import exported_module_call

    w, h = rec.image_size

    def fit(r):   # traced only when no program is kept (lineax is not imported then)
        from ._linear import calibrate_linear

        res = calibrate_linear(r, throw=False)
        return res.intrinsics, res.successful

    lin = exported_module_call("calibrate_linear", fit, (rec,))
    if bool(lin[1]) and plausibility(lin[0], rec.image_size) == "successful":
        return np.asarray(lin[0], float), "linear"
    return np.array([w, w, w / 2, h / 2], float), "generic"


def _fields(k, std=None) -> dict:
    return {"intrinsics": np.asarray(k, float), "std": None if std is None else np.asarray(std, float)}


# The loss of ``estimate --method batch`` unless ``--loss`` says otherwise: real
# tracks include some that follow moving things or slip, and on clean data the Huber
# fit is within ~0.2 std of plain ML (tests/test_robust.py).
DEFAULT_BATCH_LOSS = "huber"


def _robust_details(rec, res, loss) -> dict:
    """The loss, the rejected tracks (1-based file columns, as ``tracks_used``), each
    track's mean final weight over its observed frames (0 when rejected) and its
    median normalised residual |e|/σ̂ (the outlier test's statistic)."""
    mask = np.asarray(rec.mask)
    w = np.asarray(res.weights)
    n_obs = mask.sum(axis=0)
    mean_w = np.where(n_obs > 0, (w * mask).sum(axis=0) / np.maximum(n_obs, 1), 0.0)
    ids = np.asarray(rec.track_ids) + 1
    stat = np.asarray(res.track_residual)
    rejected = np.asarray(res.rejected_tracks)
    reasons = {str(int(ids[i])): f"median |e|/sigma = {stat[i]:.3g}, above the outlier test's threshold (3)"
               for i in np.nonzero(rejected)[0]}
    return {"loss": loss, "rejected_tracks": [int(i) for i in ids[rejected]], "rejected_reasons": reasons,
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
        # Arrays only: the static fields (distortion_model) are known without the program.
        out = {f.name: getattr(res, f.name) for f in dataclasses.fields(BatchResult)
               if f.name != "result" and not f.metadata.get("static") and getattr(res, f.name) is not None}
        out["result"] = result_index(res.result)
        return out

    k0 = np.zeros(4) if initial is None else np.asarray(initial, float)
    out = exported_call("calibrate_batch", fit, (rec.ts, rec.pixels, rec.omega, rec.mask, k0),
                        dict(image_size=size, has_omega_z=has_z, bias=bias, has_initial=has_initial, loss=loss))
    status = NAMES[int(out.pop("result"))]
    return types.SimpleNamespace(**out, distortion_model="none"), status


def _noise_options(opts, part, *, pixel_std, gyro_std, bias, given: bool):
    """The online estimator's noise model from the command line, or from the data:
    without ``pixel_std`` an estimator that has one gets :func:`track_noise` of the
    tracks (a median-absolute-deviation estimate from their second differences)."""
    keys = {f.name for f in dataclasses.fields(opts)}
    kind = type(opts).TAG
    # Errors name the arguments (``pixel_std=``); the command line words them as its flags.
    for flag, value, key in (("pixel_std=", pixel_std, "pixel_std"), ("gyro_std=", gyro_std, "gyro_std"),
                             ("bias=True", bias or None, "estimate_bias")):
        if value is not None and key not in keys:
            raise CamobsInputError(f"{flag} has no effect with the {kind!r} estimator (it has no noise model); "
                                   f"use method='ekf'")
    for flag, value, lo_open in (("pixel_std=", pixel_std, True), ("gyro_std=", gyro_std, False)):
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
                raise CamobsInputError("cannot estimate the pixel noise from these tracks; give pixel_std=")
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


# A parameter whose std exceeds this fraction of its value is not identified by the
# recording (fx 310 ± 3594 is no calibration); for the principal point the fraction
# is of its value too (u0 390 ± 20 px).
IDENTIFIED_FRACTION = 0.05
# Nuisance parameters count as identified below these stds (they do not feed the status).
NUISANCE_STD = {"gyro_bias": 0.01, "time_offset": 0.01, "imu_rotation": 0.05, "readout": 0.002}   # rad/s, s, rad, s
# A distortion coefficient is identified when one std of it moves the farthest tracked
# point by at most this (px): its effect where the data are (reported, not a status).
DISTORTION_EDGE_PX = 0.5


@dataclasses.dataclass
class _Fitted:
    """What the adequacy check needs from a method: the recording as fitted (gyro
    in the camera frame), the residuals (T, N, 2), the parameters fitted to them,
    the tracks left out by the method (rejected, gated), whether the fit was robust,
    the camera-frame gyro bias it used (for the diagnosis), what it modelled, and the
    pixel noise it assumed (None: estimate it)."""

    rec: Recording
    residuals: np.ndarray
    n_params: int
    rejected: np.ndarray | None = None
    robust: bool = False
    bias: np.ndarray | None = None
    modelled: frozenset = frozenset()
    pixel_std: float | None = None
    gyro_std: float | None = None   # assumed by the method, not in its residuals (an online filter's)


def _batch(rec, *, bias, initial, gyro_std=None, time_offset=False, loss=DEFAULT_BATCH_LOSS, imu=None,
           refine_imu=False, pixel_std=None, distortion="none", rolling_shutter=False, initial_distortion=None,
           sync=None, square_pixels=False, fix=(), initial_readout=None):
    from ._imu import describe

    options = {}
    if square_pixels:
        options["square_pixels"] = True
    if fix:
        options["fix"] = tuple(fix)
    if initial_readout is not None:
        options["initial_readout"] = float(initial_readout)
    shutter = rolling_shutter or "readout" in fix
    if gyro_std is not None:
        options["gyro_std"] = gyro_std if isinstance(gyro_std, str) else float(gyro_std)
    if distortion != "none":
        options["distortion"] = distortion
    if initial_distortion is not None:
        options["initial_distortion"] = initial_distortion
    if rolling_shutter:
        options["estimate_readout"] = True
    raw = (time_offset or shutter) and rec.gyro_t is not None
    n_axes = 3 if rec.has_omega_z else 2
    if time_offset:
        options["estimate_time_offset"] = True
    if raw:   # the offset is resolved finer from the gyro at its own rate
        options.update(gyro_t=rec.gyro_t, gyro=rec.gyro[:, :n_axes])
    if sync is None and raw and time_offset:
        sync = _coarse_sync(rec)
    if sync is not None and sync.get("used") and time_offset:
        options["initial_time_offset"] = sync["offset"]
    if initial is None and sync is not None and sync.get("used"):
        initial = _sync_start(rec, sync, imu)
        if initial is not None:
            sync["start"] = initial.tolist()
    if imu is not None:
        options["imu_rotation"] = imu
    if refine_imu:
        options["estimate_imu_rotation"] = True
    if pixel_std is not None:
        options["pixel_std"] = float(pixel_std)
    if options or bias:
        from ._batch import calibrate_batch
        from ._limits import check_budget, estimate_batch_bytes

        n_gyro = 0 if rec.gyro_t is None else int(rec.gyro_t.shape[0])
        check_budget(f"the batch fit with a gyro model ({rec.n_points} tracks x {rec.n_frames} frames, "
                     f"{n_gyro} gyro samples)", estimate_batch_bytes(rec.n_frames, rec.n_points, n_gyro,
                                                                     gyro_model=True),
                     "keep fewer tracks (when tracking: max_output_tracks=200, `camobs-jax track "
                     "--max-output-tracks 200`) or frames")

        res = calibrate_batch(rec, estimate_gyro_bias=bias, initial_intrinsics=initial, throw=False, loss=loss,
                              **options)
        status = _name(res.result)
    else:
        res, status = _exported_batch(rec, bias=bias, initial=initial, loss=loss)
    k = np.asarray(res.intrinsics)
    details = {"iterations": int(res.num_steps), "residual_rms": float(res.residual_rms),
               "residual_units": "px (reprojection)", "noise_std": float(res.noise_std),
               "covariance": np.asarray(res.covariance).tolist(),
               "initial": np.asarray(res.initial_intrinsics).tolist(), **_robust_details(rec, res, loss)}
    if gyro_std is not None:
        details["gyro_std"] = float(res.gyro_std)
    if sync is not None:
        details["coarse_sync"] = sync
    if time_offset:
        details["time_offset"] = float(res.time_offset)
        details["time_offset_std"] = float(res.time_offset_std)
        details["gyro_stream"] = (f"raw ({int(rec.gyro_t.shape[0])} samples)" if raw
                                  else "frame-rate (the tracks' omega)")
    if bias:
        details["gyro_bias"] = np.asarray(res.gyro_bias)[:n_axes].tolist()
        details["gyro_bias_std"] = np.asarray(res.gyro_bias_std)[:n_axes].tolist()
    r_ci = np.eye(3) if res.imu_rotation is None else np.asarray(res.imu_rotation)
    if imu is not None or refine_imu:
        details["imu_rotation"] = r_ci.tolist()
        details["imu_rotation_description"] = describe(r_ci)
    if refine_imu:
        details["imu_rotation_std"] = np.asarray(res.imu_rotation_std).tolist()
    n = rec.n_points
    n_params = 4 + 2 * n + (n_axes if bias else 0) + (3 if refine_imu else 0) + int(bool(time_offset))
    if distortion != "none":
        details["distortion"] = _distortion_details(res, n_params, distortion, rec)
        if "distortion" not in fix:
            n_params += len(details["distortion"]["coefficients"])
    if shutter:
        details["readout"] = float(res.readout)
        details["readout_std"] = float(res.readout_std)
        details["readout_direction"] = "top to bottom"
        n_params += int(rolling_shutter)
    if square_pixels or fix:
        details["constraints"] = {"square_pixels": bool(square_pixels), "fixed": list(fix)}
        n_params -= (2 * int("focal_length" in fix) + 2 * int("principal_point" in fix)
                     + int(bool(square_pixels) and "focal_length" not in fix))
    from ._imu import rotate_gyro

    fitted_rec = rec if np.allclose(r_ci, np.eye(3)) else rotate_gyro(rec, r_ci)
    if raw and time_offset:
        # The diagnosis's frame-rate model then sees the rotations the fit used.
        fitted_rec = _aligned(fitted_rec, float(res.time_offset))
    cam_bias = None if not bias else r_ci @ np.asarray(res.gyro_bias)
    modelled = {"bias"} if bias else set()
    if time_offset:
        modelled.add("time_offset")
    if gyro_std is not None and gyro_std != 0:
        modelled.add("gyro_noise")
    if distortion != "none":
        modelled.add("distortion")
    if shutter:
        modelled.add("rolling_shutter")
    fitted = _Fitted(fitted_rec, np.asarray(res.residuals), n_params, np.asarray(res.rejected_tracks),
                     loss != "linear", cam_bias, frozenset(modelled), pixel_std)
    return Estimate("batch", k, np.asarray(res.std), status, details), fitted


def _check_fix(fix, method, distortion, initial_distortion, rolling_shutter, initial_readout, square_pixels):
    """``fix`` / ``square_pixels`` as ``estimate`` takes them: batch only, the readout
    either started (``rolling_shutter``) or held; the rest as ``calibrate_batch``
    checks it (:func:`~camobs_jax._batch._constraints.check_fix`)."""
    if initial_readout is not None and not (np.isfinite(initial_readout) and initial_readout > 0):
        raise CamobsInputError(f"initial_readout= must be a finite number > 0 (s), got {initial_readout}")
    if not fix and not square_pixels:
        # Importing _batch here would load optimistix and diffrax into the command line's
        # fast path (its kept programs run without them).
        fix = ()
    else:
        from ._batch._constraints import check_fix

        if method != "batch":
            raise CamobsInputError("fix= and square_pixels=True constrain method='batch' only")
        fix = check_fix(fix, distortion, initial_distortion, 0.0 if initial_readout is None else initial_readout)
    if "readout" in fix and rolling_shutter:
        raise CamobsInputError("fix=readout holds the readout that rolling_shutter=True would estimate: give one")
    if initial_readout is not None and not rolling_shutter and "readout" not in fix:
        raise CamobsInputError("a readout time (initial_readout=) is used by rolling_shutter=True (as its start) or fix=readout")
    return fix


# The coarse offset starts the fit only when its peak stands out by this much of
# correlation over any offset more than 5 widths away (periodic motion repeats).
SYNC_MARGIN = 0.02


def _coarse_sync(rec: Recording) -> dict:
    """The coarse sync (:mod:`camobs_jax._sync`) as RESULT.json's ``coarse_sync``,
    with ``used`` whether its offset starts the fit."""
    from ._sync import coarse_offset

    try:
        s = coarse_offset(rec)
    except CamobsInputError as err:
        return {"used": False, "reason": str(err)}
    out = s.to_dict()
    clear = not (s.second > s.correlation - SYNC_MARGIN)
    out["used"] = bool(clear)
    if not clear:
        out["reason"] = (f"ambiguous: a correlation of {s.second:.3f} far from the peak's {s.correlation:.3f}; "
                         "the fit starts at offset 0")
    return out


def _sync_start(rec: Recording, sync: dict, imu) -> np.ndarray | None:
    """[f, f, w/2, h/2] with f the coarse sync's image speed per gyro rate, when the
    closed-form start (``rotation_guess``, a least-squares fit of all the motion since
    each track's first frame) puts fx or fy more than 1.5x from it: one fast turn among
    seconds of drift (a drone's clip) makes that fit's scale, and an axis turned by
    vibration alone its other focal length, meaningless."""
    from ._batch import ReprojectionModel, rotation_guess
    from ._imu import rotate_gyro

    f = sync.get("focal_px_per_rad")
    if f is None or not np.isfinite(f) or f <= 0:
        return None
    cam = _aligned(rec if imu is None else rotate_gyro(rec, imu), sync["offset"])
    k = np.asarray(rotation_guess(ReprojectionModel.from_tracks(cam), rec.image_size))
    if np.all(np.isfinite(k[:2])) and np.all(np.abs(np.log(k[:2] / f)) <= np.log(1.5)):
        return None
    w, h = rec.image_size
    return np.array([f, f, w / 2, h / 2], float)


def _aligned(rec: Recording, delta: float) -> Recording:
    """The recording with its frame-rate ``omega`` resampled from its raw gyro stream
    at the frames' exposure times t_k + δ on the gyro clock."""
    import equinox as eqx

    from ._batch import rates_at

    om = rates_at(jnp.asarray(rec.gyro_t), jnp.asarray(rec.gyro), jnp.asarray(rec.ts) + delta)
    if not rec.has_omega_z:
        om = om.at[:, 2].set(0.0)
    return eqx.tree_at(lambda r: r.omega, rec, om)


def _distortion_details(res, first: int, name: str, rec) -> dict:
    """RESULT.json's ``distortion``: the model, its coefficients with their std, the
    correlations of [fx, fy, u0, v0, coefficients] (from the fit's covariance;
    ``first`` the coefficients' index in it), and ``edge_effect_px``: how far one std
    of each coefficient moves the tracked point farthest from the principal point."""
    from ._camera import DISTORTION_MODELS

    lens = DISTORTION_MODELS[name]
    names = lens.coefficient_names
    cam = lens(np.asarray(res.intrinsics), np.asarray(res.distortion))
    px = np.asarray(rec.pixels)[np.asarray(rec.mask)]
    far = px[np.argmax(np.sum((px - np.asarray(res.intrinsics)[2:]) ** 2, axis=1))]
    jac = np.asarray(cam.param_jacobian(cam.unproject(far)))[:, 4:]
    edge = np.linalg.norm(jac, axis=0) * np.asarray(res.distortion_std)
    cov = np.asarray(res.full_covariance)
    idx = [0, 1, 2, 3, *range(first, first + len(names))]
    sub = cov[np.ix_(idx, idx)]
    sd = np.sqrt(np.maximum(np.diag(sub), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = sub / np.outer(sd, sd)
    return {"model": name, "names": list(names), "coefficients": np.asarray(res.distortion).tolist(),
            "std": np.asarray(res.distortion_std).tolist(), "edge_effect_px": edge.tolist(),
            "edge_pixel": far.tolist(), "correlation_order": [*INTRINSIC_NAMES, *names], "correlation": np.round(corr, 4).tolist()}


def _bearing_fit(rec, k, bias=None) -> _Fitted:
    """The residuals of intrinsics ``k`` (and a camera-frame gyro ``bias``) on the
    tracks, every bearing refitted: how the adequacy check judges a method that fits
    no bearings of its own (linear, online)."""
    from ._aot import exported_module_call

    def fit(r, kk, bb):   # traced only when no program is kept
        from ._diagnose import bearings_fit

        return (bearings_fit(r, kk, None if bias is None else bb)[2],)

    b = np.zeros(3) if bias is None else np.asarray(bias, float)
    e = np.asarray(exported_module_call("bearing_fit", fit, (rec,), (np.asarray(k, float), b),
                                        {"bias": bias is not None})[0])
    modelled = frozenset({"bias"}) if bias is not None else frozenset()
    return _Fitted(rec, e, 4 + 2 * rec.n_points, None, False, None if bias is None else np.asarray(bias), modelled)


def _linear(rec, *, bandwidth):
    from ._linear import DEFAULT_BANDWIDTH, calibrate_linear

    bandwidth = DEFAULT_BANDWIDTH if bandwidth is None else bandwidth
    res = calibrate_linear(rec, bandwidth=bandwidth, throw=False)
    k = np.asarray(res.intrinsics)
    details = {"iterations": 0, "residual_rms": float(res.residual_rms),
               "residual_units": "px/s (filtered regression)",
               "principal_point_alt": np.asarray(res.principal_point_alt).tolist(), "bandwidth": float(bandwidth)}
    fitted = _bearing_fit(rec, k) if np.all(np.isfinite(k)) and k[0] > 0 and k[1] > 0 else None
    return Estimate("linear", k, None, _name(res.result), details), fitted


def _solved(est, part, guess, opts, bias: bool):
    """``solve_observer`` as one exported program (:mod:`camobs_jax._aot`): a repeated
    ``estimate`` on same-shaped tracks skips tracing and lowering it. A namespace of
    the solution's arrays, the result's name in ``status``, and with ``bias`` the
    last state's bias and covariance (``bias_last``, ``cov_last``)."""
    from ._aot import exported_module_call
    from ._results import result_index

    def run(e, p, g):
        from ._diffrax_driver import solve_observer

        sol = solve_observer(e, p, g, substeps=opts.substeps, interpolation=opts.interpolation,
                             method=opts.driver, throw=False, save_state=bias)
        out = {"ts": sol.ts, "intrinsics": sol.intrinsics, "std": sol.std, "output_error": sol.output_error,
               "num_steps": sol.num_steps, "result": result_index(sol.result)}
        if sol.dropped is not None:
            out["dropped"] = sol.dropped
        if bias:
            last = jax.tree_util.tree_map(lambda a: a[-1], sol.estimator_state)
            out["bias_last"], out["cov_last"] = e.bias(last), last.cov
        return out

    out = exported_module_call("solve_observer", run, (est, part), (np.asarray(guess, float),),
                               {"substeps": opts.substeps, "interpolation": opts.interpolation,
                                "driver": opts.driver, "bias": bias})
    out = dict(out)
    out["result"] = NAMES[int(out["result"])]
    out.setdefault("dropped", None)
    return types.SimpleNamespace(**out)


def _online(rec, method, *, initial, options, pixel_std=None, gyro_std=None, bias=False):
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
    sol = _solved(est, part, guess, opts, bias)
    ks = np.asarray(sol.intrinsics)
    k = ks[-1]
    std = np.asarray(sol.std[-1])
    has_std = bool(np.all(np.isfinite(std)))
    # Tracks dropped by the estimator's gate are outliers by its own test: not
    # judged by the adequacy check, and left out of the output-error RMS (rows
    # relative to a dropped point 1 too).
    dropped = None if sol.dropped is None else np.asarray(sol.dropped)
    status = _worst(sol.result, settling(sol.ts, ks, guess, std if has_std else None))
    err = np.asarray(sol.output_error)
    if dropped is not None:
        err = np.where(np.repeat(dropped[:, 1:] | dropped[:, :1], 2, axis=1), np.nan, err)
    rms = float(np.sqrt(np.nanmean(err**2))) if np.any(np.isfinite(err)) else float("nan")
    details = {"kind": kind, "iterations": int(sol.num_steps), "residual_rms": rms,
               "residual_units": "px (output error y - ŷ)", "initial": guess.tolist(),
               "initial_source": source, "start_time": float(part.ts[0]),
               "tracks_used": [int(rec.track_ids[i]) + 1 for i in sel], **noise_sources}
    if dropped is not None:   # the gate's verdict: track ids (as tracks_used) and when each was dropped
        gone = np.nonzero(dropped[-1])[0]
        details["tracks_dropped"] = [int(rec.track_ids[sel[i]]) + 1 for i in gone]
        details["tracks_dropped_at"] = [float(part.ts[int(np.argmax(dropped[:, i]))]) for i in gone]
    for key in ("pixel_std", "gyro_std", "gate_probability", "gate_px"):
        if getattr(opts, key, None) is not None:
            details[key] = float(getattr(opts, key))
    cam_bias = None
    if bias:
        n_b = 3 if rec.has_omega_z else 2
        cam_bias = np.zeros(3)
        cam_bias[:n_b] = np.asarray(sol.bias_last)[:n_b]
        details["gyro_bias"] = cam_bias[:n_b].tolist()
        cov = np.asarray(sol.cov_last)
        n = part.n_points
        details["gyro_bias_std"] = np.sqrt(np.diag(cov)[2 * n + 4 : 2 * n + 4 + n_b]).tolist()
    details["history"] = _history(sol, has_std)
    fitted = None
    if np.all(np.isfinite(k)) and k[0] > 0 and k[1] > 0:
        fitted = _bearing_fit(part, k, cam_bias)
        g_std = getattr(opts, "gyro_std", None)
        if g_std:   # the filter modelled gyro noise: its random walk is allowed in the residual
            fitted = dataclasses.replace(fitted, gyro_std=float(g_std))
        if dropped is not None:
            fitted = dataclasses.replace(fitted, rejected=dropped[-1], robust=True)
    return Estimate(method, k, std if has_std else None, status, details), fitted


def identification(k, std, image_size, details=None) -> dict:
    """Each estimate with its std and whether the recording identifies it: an
    intrinsic when its std is at most ``IDENTIFIED_FRACTION`` of its value; the gyro
    bias, clock offset and IMU rotation (nuisance, reported only) below
    ``NUISANCE_STD``. JSON-ready: ``{name: {"value", "std", "identified"}}``."""
    out = {}
    k = np.asarray(k, float)
    for i, name in enumerate(INTRINSIC_NAMES):
        s = None if std is None else float(std[i])
        ok = s is not None and np.isfinite(s) and s <= IDENTIFIED_FRACTION * abs(k[i])
        out[name] = {"value": float(k[i]), "std": s, "identified": bool(ok)}
    details = details or {}
    _mark_constraints(out, details)
    if "gyro_bias" in details:
        for i, (v, s) in enumerate(zip(details["gyro_bias"], details["gyro_bias_std"])):
            out[f"gyro_bias_{'xyz'[i]}"] = {"value": v, "std": s,
                                           "identified": bool(np.isfinite(s) and s <= NUISANCE_STD["gyro_bias"])}
    if "time_offset_std" in details:
        s = details["time_offset_std"]
        out["time_offset"] = {"value": details["time_offset"], "std": s,
                              "identified": bool(np.isfinite(s) and s <= NUISANCE_STD["time_offset"])}
    if "readout_std" in details:
        s = details["readout_std"]
        out["readout"] = {"value": details["readout"], "std": s,
                          "identified": bool(np.isfinite(s) and s <= NUISANCE_STD["readout"])}
    if "distortion" in details:
        d = details["distortion"]
        for name, v, s, e in zip(d["names"], d["coefficients"], d["std"], d["edge_effect_px"]):
            out[name] = {"value": v, "std": s, "identified": bool(np.isfinite(e) and e <= DISTORTION_EDGE_PX)}
    if "imu_rotation_std" in details:
        for i, s in enumerate(details["imu_rotation_std"]):
            out[f"imu_rotation_{'xyz'[i]}"] = {"value": 0.0, "std": s, "identified": bool(
                s is not None and np.isfinite(s) and s <= NUISANCE_STD["imu_rotation"])}
    _mark_constraints(out, details)
    return out


def _mark_constraints(table: dict, details: dict) -> None:
    """Rows the fit did not estimate (``estimate --fix``) say so: ``held`` (its value
    is the start's, its std 0), not identified by the data; under ``--square-pixels``
    fy is fx's row (``tied``)."""
    c = details.get("constraints")
    if not c:
        return
    held = set()
    if "focal_length" in c["fixed"]:
        held |= {"fx", "fy"}
    if "principal_point" in c["fixed"]:
        held |= {"u0", "v0"}
    if "readout" in c["fixed"]:
        held.add("readout")
    if "distortion" in c["fixed"] and "distortion" in details:
        held |= set(details["distortion"]["names"])
    for name in held & set(table):
        table[name].update(identified=False, held=True, why="held at its start (fix): not estimated")
    if c["square_pixels"] and "fy" in table and "fx" in table and "fy" not in held:
        table["fy"].update(identified=table["fx"]["identified"], tied="fx",
                           why="fy = fx (square pixels): one focal length")


def readout_problem(details: dict, ts) -> str:
    """Why a fitted rolling-shutter readout is impossible (empty when it is not): a
    sensor reads a frame's rows within the frame's time, so 0 <= ρ <= the frame
    interval; outside by more than 3 std, the fit explained something else with it."""
    rho, std = details.get("readout"), details.get("readout_std")
    if rho is None or ts is None or len(ts) < 2:
        return ""
    period = float(np.median(np.diff(np.asarray(ts))))
    slack = 3.0 * (std if std is not None and np.isfinite(std) else 0.0)
    if rho + slack < 0 or rho - slack > period:
        return (f"readout = {1e3 * rho:.3g} ± {1e3 * (std or 0):.2g} ms is outside 0 to the frame interval "
                f"({1e3 * period:.3g} ms) that a rolling shutter reads a frame in: the fit used it to explain "
                "something else (translation, moving objects, a wrong lens)")
    return ""


def _judge(est: Estimate, fitted: _Fitted | None, image_size, *, fps=None, imu=None) -> Estimate:
    """The one verdict for every method: finite, then the method's own code, then
    explains the tracks (the adequacy check, with the diagnosis of a mismatch, whose
    causes are reported whatever the status), then plausible for the image, then
    identified."""
    from ._adequacy import adequacy

    k = est.intrinsics
    finite = "successful" if np.all(np.isfinite(k)) else "non_finite"
    ad = None
    notes = [est.explanation] if est.explanation else []
    if fitted is not None and finite == "successful":
        extra = None
        if fitted.gyro_std:
            from ._adequacy import gyro_walk_variance

            rec_f = fitted.rec
            dt = float(np.median(np.diff(np.asarray(rec_f.ts))))   # its gyro: the frame-rate samples
            extra = gyro_walk_variance(rec_f.ts, rec_f.mask, float(np.max(k[:2])), fitted.gyro_std, dt)
        ad = adequacy(fitted.residuals, fitted.rec.mask, n_params=fitted.n_params, pixel_std=fitted.pixel_std,
                      rejected=fitted.rejected, robust=fitted.robust, extra_variance=extra)
        est.details["adequacy"] = ad.to_dict(np.asarray(fitted.rec.track_ids) + 1)
        if not ad.successful:
            from ._diagnose import diagnose

            causes = diagnose(fitted.rec, k, adequacy=ad, e=fitted.residuals, bias=fitted.bias,
                              modelled=fitted.modelled, fps=fps, imu_rotation=imu)
            est.details["likely_causes"] = [dataclasses.asdict(c) for c in causes]
            notes.append(ad.summary() + ". " + "; ".join(ad.reasons) + ". Likely causes, most evident first: "
                         + " | ".join(c.line() for c in causes))
    table = identification(k, est.std, image_size, est.details)
    est.details["identification"] = table
    missing = [n for n in INTRINSIC_NAMES if not table[n]["identified"] and not table[n].get("held")]
    ident = "successful"
    if est.std is not None and missing:
        ident = "not_identified"
        notes.append("not identified: " + ", ".join(
            f"{n} = {table[n]['value']:.4g} ± {table[n]['std']:.3g}" for n in missing)
            + f" (std above {100 * IDENTIFIED_FRACTION:g} % of the value); record more motion about the axes "
              "that carry them (pan for fx, tilt for fy)")
    if ad is not None and not ad.successful:
        # A std assumes the model explains the data; this fit's does not, so no row is
        # identified by it (the status already says model_mismatch).
        for row in table.values():
            if row["identified"]:
                row["identified"] = False
                row["why"] = "the fit does not explain the tracks (model_mismatch): its std assumes it does"
    plausible = plausibility(k, image_size)
    if plausible == "implausible":
        notes.append(implausible_reason(k, image_size))
    shutter = readout_problem(est.details, None if fitted is None else fitted.rec.ts)
    if shutter and plausible == "successful":
        plausible = "implausible"
    if shutter:
        notes.append(shutter)
    status = _worst(finite, est.status, "successful" if ad is None else ad.status, plausible, ident)
    return dataclasses.replace(est, status=status, explanation=" ".join(n for n in notes if n))


def _resolve_imu(rec: Recording, imu_rotation, method: str, search_rec: Recording | None = None,
                 offset: float | None = None):
    """The recording with its gyro turned into the camera frame, the rotation R_ci
    (None for the identity), whether the batch fit refines it, and what the search
    found (``imu_rotation="auto"``): ``(rec, r, refine, details, note, status)``."""
    from ._imu import describe, describe_columns, parse_imu_rotation, rotate_gyro

    value = parse_imu_rotation("identity" if imu_rotation is None else imu_rotation)
    if not isinstance(value, str):
        if np.allclose(value, np.eye(3)):
            return rec, None, False, {}, "", "successful"
        return rotate_gyro(rec, value), value, False, {"imu_rotation_source": "given"}, "", "successful"
    from ._diagnose import search_axes

    # Searched on the gyro at the coarse-synced exposure times when known (a frame's
    # misalignment on a fast turn scores the right axes worse than a wrong one).
    search = search_axes(rec if search_rec is None else search_rec, offset)
    r = search.best
    details = {"imu_rotation_source": "auto", "imu_rotation_search": search.to_dict()}
    note, status = "", "successful"
    if search.improper_better:
        i = int(np.nonzero(~search.proper)[0][0])
        status = "model_mismatch"
        note = (f"the file's gyro axes look left-handed: {describe_columns(search.rotations[i])} explains the tracks "
                f"(residual {search.scales[i]:.3g} px) far better than any proper rotation ({search.best_scale:.3g} "
                "px); a real IMU is right-handed, so fix the file's columns.")
    if len(search.ties) > 1:
        ks = search.intrinsics[list(search.ties)]
        spread = np.max(np.abs(ks[:, :2] / ks[0, :2] - 1.0))
        names = "; ".join(describe(search.rotations[i]) for i in search.ties)
        details["imu_rotation_ties"] = [search.rotations[i].tolist() for i in search.ties]
        if spread > 0.02:
            status = _worst(status, "not_identified")
            note += (f" {len(search.ties)} IMU mountings explain the tracks equally ({names}) and give focal lengths "
                     f"{100 * spread:.0f} % apart: record a motion that turns about every axis, or give "
                     "--imu-rotation.")
        else:
            note += (f" {len(search.ties)} IMU mountings explain the tracks equally ({names}); they differ about axes "
                     "the motion does not turn about, and the intrinsics do not depend on which.")
    refine = method == "batch" and rec.has_omega_z
    known = search.identified_axes()
    if len(known) < 3 and rec.has_omega_z:
        # Refining a mounting the motion turns about one axis only drifts in the others.
        refine = False
        names = ", ".join(describe(r).split(", ")[a] for a in known)
        note += (f" The image motion identifies {names or 'no axis'} of the IMU mounting; the "
                 f"{'other axes' if known else 'axes'} are the quick fit's best guess, not refined: record "
                 "turns about every axis, or give --imu-rotation.")
    return rotate_gyro(rec, r) if not np.allclose(r, np.eye(3)) else rec, r, refine, details, note.strip(), status


def estimate(rec: Recording, method: str = "batch", *, initial=None, bias: bool | None = None,
             bandwidth: float | None = None, options=None, pixel_std: float | None = None,
             gyro_std: float | str | None = None, time_offset: bool | None = None, loss: str | None = None,
             imu_rotation="identity", fps: float | None = None, distortion: str = "none",
             rolling_shutter: bool = False, initial_distortion=None,
             max_track_duration: float | None = None, square_pixels: bool = False, fix=(),
             initial_readout: float | None = None, progress: bool = True) -> Estimate:
    """Estimate [fx, fy, u0, v0] from a validated recording, and judge it.

    ``method``: ``batch`` (maximum likelihood, ``calibrate_batch``; ``bias`` a
    constant gyro bias; ``gyro_std`` white gyro noise of that std in rad/s per sample,
    or ``"estimate"``; ``time_offset`` a camera-gyro time offset, from the raw gyro
    stream when the recording has one; ``loss`` ``huber`` (default), ``cauchy`` or
    ``linear`` (plain ML): see ``calibrate_batch``), ``linear`` (``calibrate_linear``;
    ``bandwidth`` its filter corner), ``observer`` (the recommended online estimator)
    or any ``[observer]`` kind (``options`` its options; defaults otherwise). An online
    estimator with a noise model (``ekf``) takes ``pixel_std`` (px; default: estimated
    from the tracks' second differences, see :func:`track_noise`), ``gyro_std`` and
    ``bias``. ``initial`` is a start [fx, fy, u0, v0] (batch, online).

    ``distortion`` (``none``, the paper's pinhole; ``kb4``; ``radtan``) and
    ``rolling_shutter`` (a readout time) add the lens and the shutter to the batch fit
    (:mod:`camobs_jax._camera`, ``calibrate_batch``); ``initial_distortion`` starts the
    coefficients there (default zeros; ``estimate --prior``). ``square_pixels``
    (fy = fx) and ``fix`` (held at their start: ``principal_point``, at ``initial``'s
    or the image centre; ``distortion``, at ``initial_distortion``; ``readout``, at
    ``initial_readout`` s) constrain the batch fit (``calibrate_batch``): a pan-only
    recording identifies the focal length under square pixels; a lens profile's
    coefficients and readout can be held while the rest is fitted.

    Real data get real defaults: ``bias`` and ``time_offset`` None mean "on when the
    recording carries a raw gyro stream" (``gyro_t``), for the methods that model them.

    ``imu_rotation``: the gyro's frame, ω_camera = R_ci ω_imu (:mod:`camobs_jax._imu`):
    ``"identity"`` (default: the readings are in the camera frame), an axis string
    (``"zxY"``), a 3×3 rotation, or ``"auto"``: the 24 proper signed permutations (8
    x-y turns for a pan-tilt gyro) are scored by the data, the best is used and, in
    the batch fit of a 3-axis gyro, refined by a small rotation with its std.

    The status (:func:`_judge`): ``successful`` only when the estimate is finite,
    explains the tracks (:mod:`camobs_jax._adequacy`: else ``model_mismatch``, with
    the likely causes of :mod:`camobs_jax._diagnose` in ``message``), the method's
    own code is successful, it is plausible for the image, and every intrinsic is
    identified (``IDENTIFIED_FRACTION``). Options that do not apply to the method are
    errors, not silently ignored. ``fps`` (the frame rate the tracks were made at, when
    known) sharpens the diagnosis of a wrong frame rate. ``max_track_duration`` (s,
    batch only) cuts each track into pieces with bearings of their own
    (:func:`camobs_jax._recording.split_tracks`): for a camera that also moves slowly.
    ``progress``: a tqdm bar of the stages on stderr, shown once a run takes over a second."""
    if method not in METHODS:
        raise CamobsInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if pixel_std is not None and method == "linear":
        raise CamobsInputError("pixel_std= sets the noise of method='batch' or an online filter's (ekf)")
    if gyro_std is not None and method == "linear":
        raise CamobsInputError("gyro_std= (gyro noise) is modelled by method='batch' or 'ekf', not linear")
    if isinstance(gyro_std, str) and (gyro_std != "estimate" or method != "batch"):
        raise CamobsInputError(f"gyro_std= takes a number >= 0 (rad/s), or 'estimate' with method='batch'; "
                               f"got {gyro_std!r}")
    if gyro_std is not None and not isinstance(gyro_std, str) and method == "batch" \
            and not (np.isfinite(gyro_std) and gyro_std >= 0):
        raise CamobsInputError(f"gyro_std= must be a finite number >= 0, got {gyro_std}")
    if pixel_std is not None and method == "batch" and not (np.isfinite(pixel_std) and pixel_std > 0):
        raise CamobsInputError(f"pixel_std= must be a finite number > 0, got {pixel_std}")
    if loss is not None and method != "batch":
        raise CamobsInputError(f"loss= (a robust loss) applies to method='batch' only, not {method}")
    if loss is not None and loss not in ("linear", "huber", "cauchy"):
        raise CamobsInputError(f"loss= must be linear, huber or cauchy, got {loss!r}")
    if time_offset and method != "batch":
        raise CamobsInputError("time_offset=True (a camera-gyro time offset) is estimated by method='batch' only")
    if bias and method == "linear":
        raise CamobsInputError("bias=True (a gyro bias) is estimated by method='batch' or 'ekf', not linear")
    if bandwidth is not None and method != "linear":
        raise CamobsInputError("bandwidth= is only available with method='linear'")
    if bandwidth is not None and not (np.isfinite(bandwidth) and bandwidth > 0):
        raise CamobsInputError(f"bandwidth= must be a finite number > 0 rad/s, got {bandwidth}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise CamobsInputError(f"fps= must be a finite number > 0, got {fps}")
    if distortion not in ("none", "kb4", "radtan"):
        raise CamobsInputError(f"distortion= must be none, kb4 or radtan, got {distortion!r}")
    if (distortion != "none" or rolling_shutter) and method != "batch":
        raise CamobsInputError("distortion= and rolling_shutter=True are estimated by method='batch' only")
    if initial_distortion is not None and distortion == "none":
        raise CamobsInputError("initial distortion coefficients need a lens model to fit (distortion='kb4' or 'radtan')")
    if rolling_shutter and gyro_std not in (None, 0, 0.0):
        raise CamobsInputError("rolling_shutter=True is fitted with the gyro taken as exact: drop gyro_std=")
    fix = _check_fix(fix, method, distortion, initial_distortion, rolling_shutter, initial_readout, square_pixels)
    if initial is not None:
        initial = np.asarray(initial, float)
        if initial.shape != (4,) or not np.all(np.isfinite(initial)) or np.any(initial[:2] <= 0):
            raise CamobsInputError(f"initial= must be 4 finite values FX FY U0 V0 with FX, FY > 0, "
                                   f"got {initial.tolist()}")
        if method == "linear":
            raise CamobsInputError("initial= has no effect with method='linear' (it is closed form)")
    split = None
    if max_track_duration is not None:
        if method != "batch":
            raise CamobsInputError("max_track_duration= (tracks cut into pieces) applies to method='batch' only")
        from ._recording import split_tracks

        n_before = rec.n_points
        rec = split_tracks(rec, float(max_track_duration))
        split = {"max_duration_s": float(max_track_duration), "tracks": n_before, "pieces": rec.n_points}
    raw = rec.gyro_t is not None
    kind = RECOMMENDED_KIND if method == "observer" else method
    if method == "batch":
        has_bias = True
    elif method == "linear":
        has_bias = False
    else:
        has_bias = "estimate_bias" in {f.name for f in dataclasses.fields(KINDS[kind])}
    if bias is None:
        bias = raw and has_bias
    if time_offset is None:
        time_offset = raw and method == "batch"
    from tqdm.auto import tqdm

    # three stages (gyro sync and IMU axes, the fit, the diagnosis); a run under a second shows no bar
    with tqdm(total=3, desc="estimate", unit="stage", disable=not progress, file=sys.stderr, leave=False,
              delay=1.0, dynamic_ncols=True) as bar:
        bar.set_postfix_str("gyro sync and IMU axes")
        shutter = rolling_shutter or "readout" in fix
        sync = _coarse_sync(rec) if (raw and (time_offset or shutter) and method == "batch") else None
        search_rec = _aligned(rec, sync["offset"]) if sync is not None and sync.get("used") else None
        cam_rec, r, refine, imu_details, note, imu_status = _resolve_imu(
            rec, imu_rotation, method, search_rec, None if search_rec is None else sync["offset"])
        bar.update()
        bar.set_postfix_str(f"{method} fit")
        if method == "batch":
            # The readings in their own axes: the fit turns them by r (and refines it).
            est, fitted = _batch(rec, bias=bias, initial=initial, gyro_std=gyro_std, time_offset=time_offset,
                                 loss=DEFAULT_BATCH_LOSS if loss is None else loss, imu=r, refine_imu=refine,
                                 pixel_std=pixel_std, distortion=distortion, rolling_shutter=rolling_shutter, sync=sync,
                                 initial_distortion=initial_distortion, square_pixels=square_pixels, fix=fix,
                                 initial_readout=initial_readout)
        elif method == "linear":
            est, fitted = _linear(cam_rec, bandwidth=bandwidth)
        else:
            est, fitted = _online(cam_rec, method, initial=initial, options=options, pixel_std=pixel_std,
                                  gyro_std=gyro_std, bias=bias)
            if r is not None:
                est.details["imu_rotation"] = np.asarray(r).tolist()
        est.details.update(imu_details)
        if split is not None:
            est.details["tracks_split"] = split
        est.details["defaults"] = {"bias": bool(bias), "time_offset": bool(time_offset),
                                   "reason": "raw gyro stream" if raw else "no raw gyro stream"}
        est = dataclasses.replace(est, status=_worst(imu_status, est.status), explanation=note)
        bar.update()
        bar.set_postfix_str("diagnosis")
        out = _judge(est, fitted, rec.image_size, fps=fps, imu=r)
        bar.update()
        return out
