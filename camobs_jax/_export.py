"""A calibration out, in the formats other programs read, and one read back in as a start.

``camobs-jax export`` (and ``estimate --export``) turn the RESULT.json that ``estimate``
writes into one of :data:`FORMATS`:

- ``opencv``: the YAML that OpenCV's calibration sample writes (``cv2.FileStorage``):
  ``image_width``, ``image_height``, ``camera_matrix`` and ``distortion_coefficients``
  as ``!!opencv-matrix``, ``fisheye_model`` (1 for kb4: ``cv2.fisheye``),
  ``avg_reprojection_error``;
- ``gyroflow``: a lens profile (``distortion_model`` ``opencv_fisheye`` for kb4), with
  the readout as ``frame_readout_time`` in ms and each value's std in ``note`` and in
  the side field ``camobs_jax``;
- ``ros``: a ``camera_info`` YAML (``plumb_bob`` or ``equidistant``);
- ``kalibr``: a camchain with one camera, ``cam0`` (``radtan`` or ``equidistant``),
  ``T_cam_imu`` from the IMU rotation, ``timeshift_cam_imu`` and ``line_delay``.

Conventions, one place:

- A pinhole result (no ``distortion`` in RESULT.json) exports as the plain model with
  zero coefficients: OpenCV's standard model (5 zeros), Gyroflow ``opencv_standard``,
  ROS ``plumb_bob``, Kalibr ``radtan``. Not the fisheye model with zeros: that is the
  equidistant lens r = f·θ, not the pinhole r = f·tan θ.
- Kalibr's ``timeshift_cam_imu`` is defined by t_imu = t_cam + shift; RESULT.json's
  ``time_offset`` δ says a frame stamped t is exposed at t + δ on the gyro clock: the
  same number, the same sign.
- ``line_delay`` (Kalibr, s per row) is the readout over the image height; rows are read
  top to bottom and a frame's time is its top row's, as in the fit.
- ``T_cam_imu`` takes IMU coordinates to camera coordinates: its rotation is R_ci
  (ω_camera = R_ci ω_imu) and its translation 0, which a rotation-only recording does
  not determine.
- Pixel coordinates are written as they are (no half-pixel shift): those of the tracks,
  which are OpenCV's when ``camobs-jax track`` made them.

A result whose ``status`` is not ``successful`` is refused unless ``force``.

:func:`read_prior` reads an OpenCV YAML, a Gyroflow profile or a RESULT.json as the
start of ``estimate --prior``."""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import re

import numpy as np

from ._errors import CamobsInputError
from ._version import __version__

FORMATS = ("opencv", "gyroflow", "ros", "kalibr")
MODELS = {"none": (), "kb4": ("k1", "k2", "k3", "k4"), "radtan": ("k1", "k2", "p1", "p2", "k3")}
# Gyroflow's serde spelling of ReadoutDirection (stabilization_params.rs); .gcsv files use 0.
GYROFLOW_TOP_TO_BOTTOM = "TopToBottom"
_GYROFLOW_DIRECTIONS = ("TopToBottom", "BottomToTop", "LeftToRight", "RightToLeft")


@dataclasses.dataclass(frozen=True)
class Calibration:
    """What every format is written from: the intrinsics [fx, fy, u0, v0] (px), the lens
    model (``none``, ``kb4``, ``radtan``) and its coefficients, the stds where known, the
    readout (s, top to bottom), the time offset (s), R_ci, and the camera's names."""

    width: int
    height: int
    intrinsics: np.ndarray
    intrinsics_std: np.ndarray | None
    model: str
    coefficients: np.ndarray
    coefficients_std: np.ndarray | None
    readout: float | None = None
    readout_std: float | None = None
    time_offset: float | None = None
    time_offset_std: float | None = None
    imu_rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    imu_rotation_estimated: bool = False
    residual_rms: float | None = None   # px of reprojection; None when the method reports another unit
    status: str = "successful"
    method: str = ""
    n_frames: int | None = None
    fps: float | None = None
    camera_brand: str = ""
    camera_model: str = ""
    lens_mode: str = ""

    @property
    def camera_matrix(self) -> np.ndarray:
        fx, fy, u0, v0 = self.intrinsics
        return np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])

    @property
    def plain_coefficients(self) -> np.ndarray:
        """The coefficients in the standard model's order: a pinhole's are 5 zeros."""
        return np.zeros(5) if self.model == "none" else self.coefficients


def _number(result, key, where, *, positive=False, optional=False):
    value = result.get(key)
    if value is None:
        if optional:
            return None
        if key in result:   # RESULT.json writes a NaN or inf as null
            raise CamobsInputError(f"{where}: {key} is null: the estimate is not finite")
        raise CamobsInputError(f"{where}: no {key!r}; is it a RESULT.json that `camobs-jax estimate` wrote?")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise CamobsInputError(f"{where}: {key} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise CamobsInputError(f"{where}: {key} must be > 0, got {value!r}")
    return float(value)


def _vector(value, n, key, where):
    try:
        arr = np.asarray(value, float).reshape(-1)
    except (TypeError, ValueError):
        raise CamobsInputError(f"{where}: {key} must be {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise CamobsInputError(f"{where}: {key} must be {n} finite numbers, got {value!r}")
    return arr


def _std(result, names, where):
    """The stds of ``names`` (RESULT.json keys ``<name>_std``), or None if any is missing."""
    values = [result.get(f"{n}_std") for n in names]
    if any(v is None for v in values):
        return None
    return _vector(values, len(names), "the intrinsics' std", where)


def _rotation(value, where):
    try:
        r = np.asarray(value, float)
    except (TypeError, ValueError):
        raise CamobsInputError(f"{where}: imu_rotation must be a 3x3 rotation, got {value!r}") from None
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise CamobsInputError(f"{where}: imu_rotation must be a 3x3 rotation (R_ci row by row), got {value!r}")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise CamobsInputError(f"{where}: imu_rotation is not a proper rotation (R Rᵀ = I, det +1): {r.tolist()}")
    return r


def calibration_from_result(result: dict, *, force: bool = False, where: str = "RESULT.json") -> Calibration:
    """The :class:`Calibration` in a RESULT.json (a dict), checked: every key the formats
    need, finite, of the right shape. ``where`` names the file in the messages. A result
    whose status is not ``successful`` is refused unless ``force``."""
    if not isinstance(result, dict):
        raise CamobsInputError(f"{where}: expected a JSON object (RESULT.json of `camobs-jax estimate`), "
                               f"got {type(result).__name__}")
    missing = [k for k in ("fx", "fy", "u0", "v0", "image_size", "status") if k not in result]
    if missing:
        raise CamobsInputError(f"{where}: missing {', '.join(missing)}; is it a RESULT.json that "
                               "`camobs-jax estimate` wrote?")
    status = result["status"]
    if status != "successful" and not force:
        why = result.get("message") or ""
        raise CamobsInputError(f"{where}: the estimate's status is {status!r}, not successful"
                               + (f" ({why.strip()})" if why else "")
                               + "; it is not to be trusted as a calibration. Pass force=True to export it anyway")
    k = np.array([_number(result, n, where) for n in ("fx", "fy", "u0", "v0")])
    if force and not np.all(k[:2] > 0):
        raise CamobsInputError(f"{where}: fx and fy must be > 0 to make a camera matrix, got {k[:2].tolist()}")
    size = result["image_size"]
    if (not isinstance(size, (list, tuple)) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise CamobsInputError(f"{where}: image_size must be [width, height] in whole px > 0, got {size!r}")
    dist = result.get("distortion")
    model, coef, coef_std = "none", np.zeros(0), None
    if dist is not None:
        if not isinstance(dist, dict) or dist.get("model") not in MODELS:
            raise CamobsInputError(f"{where}: distortion.model must be one of {', '.join(MODELS)}, "
                                   f"got {dist.get('model') if isinstance(dist, dict) else dist!r}")
        model = dist["model"]
        n = len(MODELS[model])
        coef = _vector(dist.get("coefficients"), n, f"distortion.coefficients ({model}: "
                       f"{', '.join(MODELS[model]) or 'none'})", where)
        if dist.get("std") is not None and all(s is not None for s in dist["std"]):
            coef_std = _vector(dist["std"], n, "distortion.std", where)
    readout = _number(result, "readout", where, optional=True)
    if readout is not None and readout < 0:
        raise CamobsInputError(f"{where}: readout must be >= 0 s, got {readout}")
    rot = result.get("imu_rotation")
    units = result.get("residual_units", "px (reprojection)")
    n_frames = result.get("n_frames")
    return Calibration(
        width=int(size[0]), height=int(size[1]), intrinsics=k, intrinsics_std=_std(result, ("fx", "fy", "u0", "v0"),
                                                                                    where),
        model=model, coefficients=coef, coefficients_std=coef_std, readout=readout,
        readout_std=_number(result, "readout_std", where, optional=True),
        time_offset=_number(result, "time_offset", where, optional=True),
        time_offset_std=_number(result, "time_offset_std", where, optional=True),
        imu_rotation=np.eye(3) if rot is None else _rotation(rot, where),
        imu_rotation_estimated=result.get("imu_rotation_std") is not None,
        residual_rms=(_number(result, "residual_rms", where, optional=True)
                      if str(units).startswith("px (reprojection)") else None),
        status=str(status), method=str(result.get("method", "")),
        n_frames=n_frames if isinstance(n_frames, int) and not isinstance(n_frames, bool) else None,
        fps=_number(result, "fps", where, positive=True, optional=True),
        camera_brand=str(result.get("camera_brand") or ""), camera_model=str(result.get("camera_model") or ""),
        lens_mode=str(result.get("lens_mode") or ""))


# --- writing ------------------------------------------------------------------------


def _f(x: float) -> str:
    """A float that reads back exactly (shortest round-trip repr) and that YAML 1.1
    readers (PyYAML) take as a float: a '.' in the mantissa, a signed exponent."""
    text = repr(float(x))
    if "e" in text and "." not in text.split("e")[0]:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _flow(values) -> str:
    return "[" + ", ".join(_f(v) for v in np.asarray(values, float).reshape(-1)) + "]"


def _camera_name(cal: Calibration) -> str:
    name = "_".join(s for s in (cal.camera_brand, cal.camera_model, cal.lens_mode) if s)
    return re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_") or "camera"


def _std_lines(cal: Calibration) -> list[str]:
    """One entry per estimated value that has a std: 'fx 1.2 px', ..."""
    out = []
    if cal.intrinsics_std is not None:
        out += [f"{n} {s:.3g} px" for n, s in zip(("fx", "fy", "u0", "v0"), cal.intrinsics_std)]
    if cal.coefficients_std is not None:
        out += [f"{n} {s:.3g}" for n, s in zip(MODELS[cal.model], cal.coefficients_std)]
    if cal.readout is not None and cal.readout_std is not None:
        out.append(f"readout {1e3 * cal.readout_std:.3g} ms")
    if cal.time_offset is not None and cal.time_offset_std is not None:
        out.append(f"time offset {1e3 * cal.time_offset_std:.3g} ms")
    return out


def _header(cal: Calibration) -> str:
    return (f"# camobs-jax {__version__}: {cal.method or 'estimate'} calibration from tracked points and a gyro, "
            f"status {cal.status}")


def to_opencv(cal: Calibration) -> str:
    """The YAML of OpenCV's calibration sample (``cv2.FileStorage``)."""
    fisheye = cal.model == "kb4"
    d = cal.coefficients if fisheye else cal.plain_coefficients
    lines = ["%YAML:1.0", "---", _header(cal)]
    if _std_lines(cal):
        lines.append("# std: " + ", ".join(_std_lines(cal)))
    lines.append(f'calibration_time: "{datetime.datetime.now().strftime("%a %b %d %H:%M:%S %Y")}"')
    if cal.n_frames is not None:
        lines.append(f"nr_of_frames: {cal.n_frames}")
    lines += [f"image_width: {cal.width}", f"image_height: {cal.height}", f"fisheye_model: {int(fisheye)}"]
    for name, mat in (("camera_matrix", cal.camera_matrix), ("distortion_coefficients", d.reshape(-1, 1))):
        lines += [f"{name}: !!opencv-matrix", f"   rows: {mat.shape[0]}", f"   cols: {mat.shape[1]}", "   dt: d",
                  f"   data: {_flow(mat)}"]
    if cal.residual_rms is not None:
        lines.append(f"avg_reprojection_error: {_f(cal.residual_rms)}")
    return "\n".join(lines) + "\n"


def gyroflow_profile(cal: Calibration) -> dict:
    """A Gyroflow lens profile (``src/core/lens_profile.rs``): what its loader requires
    (a non-empty ``calibrator_version``, ``fisheye_params.camera_matrix`` and a non-zero
    ``calib_dimension``), each typed field of its type, and ``asymmetrical`` true so that
    Gyroflow keeps the estimated principal point (it puts it at the image centre
    otherwise). The std of every value is in ``note`` and in ``camobs_jax``, a side field
    Gyroflow ignores."""
    dims = {"w": cal.width, "h": cal.height}
    fisheye = cal.model == "kb4"
    stds = _std_lines(cal)
    note = f"camobs-jax {cal.method or 'estimate'} ({cal.status}): gyro and tracked points, no target"
    if stds:
        note += "; std " + ", ".join(stds)
    side: dict = {"version": __version__, "status": cal.status, "method": cal.method, "distortion": cal.model}
    if cal.intrinsics_std is not None:
        side["intrinsics_std"] = dict(zip(("fx", "fy", "u0", "v0"), cal.intrinsics_std.tolist()))
    if cal.coefficients_std is not None:
        side["distortion_std"] = dict(zip(MODELS[cal.model], cal.coefficients_std.tolist()))
    for key in ("readout", "readout_std", "time_offset", "time_offset_std"):
        if getattr(cal, key) is not None:
            side[f"{key}_s"] = getattr(cal, key)
    side["imu_rotation"] = cal.imu_rotation.tolist()   # R_ci: omega_camera = R_ci omega_imu
    name = "_".join(s for s in (cal.camera_brand, cal.camera_model, cal.lens_mode) if s) or "camobs-jax"
    profile = {
        "name": f"{name}_{cal.width}x{cal.height}", "note": note, "calibrated_by": "camobs-jax",
        "camera_brand": cal.camera_brand, "camera_model": cal.camera_model, "lens_model": cal.lens_mode,
        "camera_setting": "", "calibrator_version": f"camobs-jax {__version__}",
        "date": datetime.date.today().isoformat(),
        "calib_dimension": dims, "orig_dimension": dict(dims), "output_dimension": dict(dims),
        "frame_readout_time": None if cal.readout is None else 1e3 * cal.readout,
        "input_horizontal_stretch": 1.0, "input_vertical_stretch": 1.0,
        "num_images": cal.n_frames or 0, "official": False, "asymmetrical": True,
        "fisheye_params": {"RMS_error": cal.residual_rms or 0.0, "camera_matrix": cal.camera_matrix.tolist(),
                           "distortion_coeffs": (cal.coefficients if fisheye else cal.plain_coefficients).tolist(),
                           "radial_distortion_limit": None},
        "distortion_model": "opencv_fisheye" if fisheye else "opencv_standard",
        "identifier": "", "compatible_settings": [], "global_shutter": False,
        "camobs_jax": side,
    }
    if cal.readout is not None:
        profile["frame_readout_direction"] = GYROFLOW_TOP_TO_BOTTOM
    if cal.fps is not None:
        profile["fps"] = cal.fps
    return profile


def to_gyroflow(cal: Calibration) -> str:
    return json.dumps(gyroflow_profile(cal), indent=2) + "\n"


def to_ros(cal: Calibration) -> str:
    """A ``camera_info`` YAML as ``camera_calibration_parsers`` writes it; the
    projection matrix is [K | 0] (the monocular camera, not rectified further)."""
    fisheye = cal.model == "kb4"
    d = cal.coefficients if fisheye else cal.plain_coefficients
    k = cal.camera_matrix
    p = np.hstack([k, np.zeros((3, 1))])

    def mat(name, m):
        return [f"{name}:", f"  rows: {m.shape[0]}", f"  cols: {m.shape[1]}", f"  data: {_flow(m)}"]

    lines = [_header(cal), f"image_width: {cal.width}", f"image_height: {cal.height}",
             f"camera_name: {_camera_name(cal)}", *mat("camera_matrix", k),
             f"distortion_model: {'equidistant' if fisheye else 'plumb_bob'}",
             *mat("distortion_coefficients", d.reshape(1, -1)), *mat("rectification_matrix", np.eye(3)),
             *mat("projection_matrix", p)]
    return "\n".join(lines) + "\n"


def to_kalibr(cal: Calibration, *, force: bool = False) -> str:
    """A Kalibr camchain with one camera. Kalibr's ``radtan`` has four coefficients
    (k1, k2, r1, r2): a radtan result with k3 ≠ 0 is refused unless ``force``, which
    drops k3."""
    if cal.model == "kb4":
        model, d = "equidistant", cal.coefficients
    else:
        c = cal.plain_coefficients
        if c[4] != 0 and not force:
            raise CamobsInputError(f"Kalibr's radtan model has 4 coefficients (k1, k2, r1, r2) and no k3; this lens has "
                                   f"k3 = {c[4]:.6g}: export it as opencv or ros, or pass force=True to drop k3 (the "
                                   "image edge then moves)")
        model, d = "radtan", c[:4]
    t = np.eye(4)
    t[:3, :3] = cal.imu_rotation
    lines = [_header(cal), "cam0:", "  camera_model: pinhole", f"  intrinsics: {_flow(cal.intrinsics)}",
             f"  distortion_model: {model}", f"  distortion_coeffs: {_flow(d)}",
             f"  resolution: [{cal.width}, {cal.height}]",
             "  # IMU to camera coordinates; the translation is not determined by a rotation-only recording",
             "  T_cam_imu:", *[f"  - {_flow(row)}" for row in t]]
    if cal.time_offset is None:
        lines.append("  # not estimated: the fit took the camera and gyro clocks as aligned")
    lines.append(f"  timeshift_cam_imu: {_f(cal.time_offset or 0.0)}")
    if cal.readout is not None:
        lines.append(f"  line_delay: {_f(cal.readout / cal.height)}")
    if force and cal.model == "radtan" and cal.coefficients[4] != 0:
        lines.insert(1, f"# k3 = {_f(cal.coefficients[4])} dropped (Kalibr's radtan has none)")
    return "\n".join(lines) + "\n"


def export_text(result: dict, fmt: str, *, force: bool = False, where: str = "RESULT.json") -> str:
    """The text of ``result`` (a RESULT.json dict) in format ``fmt``."""
    if fmt not in FORMATS:
        raise CamobsInputError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    cal = calibration_from_result(result, force=force, where=where)
    if fmt == "kalibr":
        return to_kalibr(cal, force=force)
    return {"opencv": to_opencv, "gyroflow": to_gyroflow, "ros": to_ros}[fmt](cal)


def export_calibration(result: dict, fmt: str, path, *, force: bool = False, where: str = "RESULT.json") -> str:
    """Write ``result`` (RESULT.json as a dict) to ``path`` in format ``fmt`` (one of
    :data:`FORMATS`); returns the text written. Nothing is written on bad input."""
    text = export_text(result, fmt, force=force, where=where)
    with open(path, "w") as fh:
        fh.write(text)
    return text


def load_result(path) -> dict:
    """RESULT.json as a dict, with a message that names the file when it is not one."""
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise CamobsInputError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CamobsInputError(f"{path}: not a JSON file ({err})") from None
    if not isinstance(doc, dict):
        raise CamobsInputError(f"{path}: expected a JSON object (RESULT.json of `camobs-jax estimate`), "
                               f"got a {type(doc).__name__}")
    return doc


# --- reading a calibration as a start -----------------------------------------------


@dataclasses.dataclass(frozen=True)
class Prior:
    """A calibration read back: intrinsics [fx, fy, u0, v0] at ``size`` (w, h), a lens
    model of :data:`MODELS` and its coefficients, and the file's format."""

    intrinsics: np.ndarray
    model: str
    coefficients: np.ndarray
    size: tuple[int, int]
    source: str
    format: str
    readout: float | None = None   # s, top to bottom (Gyroflow's frame_readout_time / 1000)

    def scaled_to(self, size) -> Prior:
        """The same lens at another image size of the same aspect ratio: focal lengths and
        principal point scale with the image (Gyroflow's rule; the coefficients act on
        normalised coordinates and do not change). Another aspect ratio is a crop of the
        sensor, not a scaling, and is refused."""
        w, h = (int(v) for v in size)
        sx, sy = w / self.size[0], h / self.size[1]
        if abs(sx / sy - 1.0) > 0.01:
            raise CamobsInputError(f"{self.source}: calibrated at {self.size[0]}x{self.size[1]}, the tracks are "
                                   f"{w}x{h}: another aspect ratio is a crop of the sensor, not a scaling; give a "
                                   "calibration of this video mode")
        k = self.intrinsics * np.array([sx, sy, sx, sy])
        return dataclasses.replace(self, intrinsics=k, size=(w, h))

    def to_dict(self) -> dict:
        return {"file": os.path.abspath(self.source), "format": self.format, "model": self.model,
                "intrinsics": self.intrinsics.tolist(), "coefficients": self.coefficients.tolist(),
                "image_size": list(self.size), "readout": self.readout}


def _standard_model(d: np.ndarray, where: str) -> tuple[str, np.ndarray]:
    """OpenCV's standard vector (4, 5, 8, 12 or 14 entries) as radtan (k1 k2 p1 p2 k3);
    all zeros is the pinhole. Entries past k3 must be zero: the toolkit has no model
    for them."""
    if d.size not in (4, 5, 8, 12, 14):
        raise CamobsInputError(f"{where}: OpenCV's standard distortion has 4, 5, 8, 12 or 14 coefficients, "
                               f"got {d.size}")
    if d.size > 5 and np.any(d[5:] != 0):
        raise CamobsInputError(f"{where}: distortion coefficients past k3 (k4-k6, s1-s4, tau) are not zero "
                               f"({d[5:].tolist()}); the toolkit fits k1 k2 p1 p2 k3 only")
    d5 = np.zeros(5)
    d5[: min(d.size, 5)] = d[:5]
    return ("none", np.zeros(0)) if not np.any(d5) else ("radtan", d5)


def _read_opencv(path: str) -> Prior:
    try:
        import cv2
    except ImportError:
        raise CamobsInputError(f"{path}: reading an OpenCV YAML needs OpenCV (pip install 'camobs-jax[video]')") \
            from None
    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    except cv2.error as err:
        raise CamobsInputError(f"{path}: not a file that cv2.FileStorage reads ({str(err).strip()})") from None
    try:
        if not fs.isOpened():
            raise CamobsInputError(f"{path}: cv2.FileStorage cannot open it")

        def node(*names):
            for n in names:
                nd = fs.getNode(n)
                if not nd.empty():
                    return nd
            return None

        k_node = node("camera_matrix", "Camera_Matrix", "cameraMatrix", "K")
        d_node = node("distortion_coefficients", "Distortion_Coefficients", "distCoeffs", "D")
        w_node, h_node = node("image_width", "Image_Width"), node("image_height", "Image_Height")
        if k_node is None or w_node is None or h_node is None:
            raise CamobsInputError(f"{path}: needs camera_matrix, image_width and image_height (OpenCV's "
                                   "calibration sample writes them)")
        k = k_node.mat()
        d = np.zeros(0) if d_node is None or d_node.mat() is None else np.asarray(d_node.mat(), float).reshape(-1)
        fish = node("fisheye_model")
        fisheye = fish is not None and fish.real() != 0
        size = (int(w_node.real()), int(h_node.real()))
    finally:
        fs.release()
    if k is None or np.asarray(k).shape != (3, 3):
        raise CamobsInputError(f"{path}: camera_matrix must be a 3x3 matrix")
    if fisheye:
        if d.size != 4:
            raise CamobsInputError(f"{path}: a fisheye_model file has 4 distortion coefficients, got {d.size}")
        model, coef = "kb4", d
    else:
        model, coef = _standard_model(d, path)
    return _prior(np.asarray(k, float), model, coef, size, path, "opencv")


def _read_gyroflow(doc: dict, path: str) -> Prior:
    fp = doc.get("fisheye_params") or {}
    k = np.asarray(fp.get("camera_matrix") or [], float)
    dim = doc.get("calib_dimension") or {}
    if not doc.get("calibrator_version") or k.shape != (3, 3) or not dim.get("w") or not dim.get("h"):
        raise CamobsInputError(f"{path}: not a lens profile Gyroflow loads (it needs a calibrator_version, a 3x3 "
                               "fisheye_params.camera_matrix and a calib_dimension)")
    name = doc.get("distortion_model") or "opencv_fisheye"
    d = np.asarray(fp.get("distortion_coeffs") or [], float).reshape(-1)
    if doc.get("digital_lens"):
        raise CamobsInputError(f"{path}: digital_lens {doc['digital_lens']!r} (an in-camera warp) has no model here")
    if name == "opencv_fisheye":
        if d.size != 4:
            raise CamobsInputError(f"{path}: opencv_fisheye takes 4 distortion_coeffs, got {d.size}")
        model, coef = "kb4", d
    elif name == "opencv_standard":
        model, coef = _standard_model(d, path)
    else:
        raise CamobsInputError(f"{path}: distortion_model {name!r} has no model here (opencv_fisheye is kb4, "
                               "opencv_standard is radtan)")
    k = k.copy()
    if not doc.get("asymmetrical", False):   # Gyroflow's rule: the principal point is the image centre
        k[0, 2], k[1, 2] = dim["w"] / 2.0, dim["h"] / 2.0
    crop = doc.get("crop")
    if crop:   # Gyroflow divides the focal lengths by a sensor crop
        k[0, 0], k[1, 1] = k[0, 0] / crop, k[1, 1] / crop
    readout = doc.get("frame_readout_time")
    readout = None if readout is None else _readout_ms(readout, path)
    return _prior(k, model, coef, (int(dim["w"]), int(dim["h"])), path, "gyroflow", readout)


def _readout_ms(value, path) -> float | None:
    """Gyroflow's ``frame_readout_time`` (ms) in s; 0 means "not known" there."""
    try:
        ms = float(value)
    except (TypeError, ValueError):
        raise CamobsInputError(f"{path}: frame_readout_time must be a number (ms), got {value!r}") from None
    if not np.isfinite(ms) or ms < 0:
        raise CamobsInputError(f"{path}: frame_readout_time must be a finite number >= 0 (ms), got {value!r}")
    return ms / 1e3 if ms > 0 else None


def _prior(k, model, coef, size, path, fmt, readout=None) -> Prior:
    if not np.all(np.isfinite(k)) or not np.all(np.isfinite(coef)):
        raise CamobsInputError(f"{path}: the camera matrix and coefficients must be finite")
    if k[0, 0] <= 0 or k[1, 1] <= 0 or size[0] <= 0 or size[1] <= 0:
        raise CamobsInputError(f"{path}: focal lengths and image size must be > 0")
    if abs(k[0, 1]) > 1e-9 * k[0, 0]:
        raise CamobsInputError(f"{path}: the camera matrix has a skew ({k[0, 1]:.4g}); the toolkit's has none")
    return Prior(np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]), model, np.asarray(coef, float), size, path, fmt,
                 readout)


def read_prior(path) -> Prior:
    """A calibration to start from: an OpenCV YAML or XML (``cv2.FileStorage``: OpenCV's
    calibration sample, or ``camobs-jax export --format opencv``), a Gyroflow lens profile
    (JSON), or a RESULT.json of ``camobs-jax estimate``."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CamobsInputError(f"the prior {path!r}: no such file")
    with open(path, "rb") as fh:
        head = fh.read(64).lstrip()
    if not head.startswith(b"{"):
        return _read_opencv(path)
    doc = load_result(path)
    if "fisheye_params" in doc:
        return _read_gyroflow(doc, path)
    if "fx" in doc and "image_size" in doc:
        cal = calibration_from_result(doc, force=True, where=path)
        return _prior(cal.camera_matrix, cal.model, cal.coefficients, (cal.width, cal.height), path, "result",
                      cal.readout if cal.readout else None)
    raise CamobsInputError(f"{path}: a JSON file that is neither a Gyroflow lens profile (fisheye_params) nor a "
                           "RESULT.json (fx, image_size)")


def prior_start(prior: Prior, distortion: str, method: str) -> tuple[np.ndarray, str, np.ndarray | None]:
    """``estimate``'s start from a prior (already at the tracks' size): the initial
    intrinsics, the lens model to fit and its initial coefficients (None: zeros).
    ``distortion`` is the one asked for (``none``: the prior's); asking for another
    lens than the prior's is an error, and so is a lens with a method that fits none."""
    if distortion != "none" and prior.model not in ("none", distortion):
        raise CamobsInputError(f"the prior {prior.source} is a {prior.model} lens and distortion='{distortion}' asks "
                               "for another: drop distortion= to fit the prior's model")
    model = distortion if distortion != "none" else prior.model
    if model != "none" and method != "batch":
        raise CamobsInputError(f"the prior {prior.source} has a {model} lens, which only method='batch' fits; use "
                               "method='batch', or initial= FX FY U0 V0 for an online start")
    start = prior.coefficients if prior.model == model and model != "none" else None
    return prior.intrinsics, model, start
