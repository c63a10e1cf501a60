"""Motion logs from the files cameras write: a video's own telemetry, Gyroflow's
``.gcsv``, and the toolkit's gyro CSV.

- **Telemetry** (GoPro GPMF, Sony, Insta360, DJI, Blackmagic and the rest that
  ``telemetry-parser`` reads; the ``telemetry`` extra, ``pip install
  camobs-jax[telemetry]``, CPython ≤ 3.12): ``Parser(path).normalized_imu()``, whose
  gyro is in deg/s, becomes rad/s here. Its axes are telemetry-parser's normalised
  IMU axes, not the camera's (x right, y down, z forward): on a GoPro HERO5 file the
  pan axis, camera y, is minus its x. So a recording whose gyro came from telemetry
  gets ``estimate --imu-rotation auto`` by default. GoPro and Sony timestamps are
  regenerated from 0 (the offset to the video clock is lost): the coarse sync of
  :mod:`camobs_jax._sync` finds it again.
- **Gyroflow .gcsv**: ``key,value`` lines (``tscale`` s per tick, ``gscale`` rad/s per
  unit, ``orientation``, ``vendor``, ``lens_info``, ...) then a ``t,gx,gy,gz,...``
  table, raw ticks and units.
- **CSV**: ``t,omega_x,omega_y,omega_z`` in s and rad/s, the camera frame
  (:func:`camobs_jax._gyro_log.read_gyro_csv`).

:func:`read_motion` picks the reader from the file's suffix and returns a
:class:`MotionLog`."""

from __future__ import annotations

import dataclasses
import math
import os
import sys

import numpy as np

from ._errors import CamobsInputError
from ._gyro_log import read_gyro_csv
from ._recording import omega_limit_problem

TELEMETRY_HINT = ("reading a camera's own motion track needs telemetry-parser: pip install 'camobs-jax[telemetry]'"
                  " (CPython 3.12 or older: it has no wheel for {python}); or export the gyro with Gyroflow or "
                  "another tool as a .gcsv or as t,omega_x,omega_y,omega_z CSV and pass it as gyro_csv=")


@dataclasses.dataclass(frozen=True)
class MotionLog:
    """A gyro log: ``t`` (G,) s on the log's clock, ``omega`` (G, 3) rad/s in the log's
    axes (``imu_frame`` says which), where it came from (``source``: ``telemetry``,
    ``gcsv`` or ``csv``; ``path``), the camera's ``camera_brand``, ``camera_model``,
    ``lens_mode`` where the file names them, the file's IMU ``orientation`` tag
    (None when it has none) and ``notes`` (e.g. that its clock was regenerated)."""

    t: np.ndarray
    omega: np.ndarray
    source: str
    path: str
    imu_frame: str
    camera_brand: str | None = None
    camera_model: str | None = None
    lens_mode: str | None = None
    orientation: str | None = None
    notes: tuple[str, ...] = ()

    def metadata(self) -> dict:
        """JSON-ready description (the tracks file keeps it; RESULT.json repeats it)."""
        return {"gyro_source": self.source, "gyro_file": os.path.abspath(self.path), "imu_frame": self.imu_frame,
                "camera_brand": self.camera_brand, "camera_model": self.camera_model, "lens_mode": self.lens_mode,
                "imu_orientation_tag": self.orientation, "gyro_notes": list(self.notes),
                "gyro_rate_hz": float((len(self.t) - 1) / (self.t[-1] - self.t[0])) if len(self.t) > 1 else None}


GCSV_SUFFIXES = (".gcsv",)
CSV_SUFFIXES = (".csv",)


def read_motion(path) -> MotionLog:
    """The motion log in ``path``: a ``.csv`` (the toolkit's), a ``.gcsv`` (Gyroflow's)
    or any other file (a video with telemetry, read by telemetry-parser). Errors
    name the file and the problem."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise CamobsInputError(f"gyro log not found: {path}")
    if os.path.isdir(path):
        raise CamobsInputError(f"{path} is a folder, not a gyro log")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext in CSV_SUFFIXES:
            t, omega = read_gyro_csv(path)
            return MotionLog(t, omega, "csv", path, "as written (the camera frame: x right, y down, z forward)")
        if ext in GCSV_SUFFIXES:
            return _read_gcsv(path)
    except UnicodeDecodeError as e:
        raise CamobsInputError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start}); a {ext} gyro log is "
                               "plain text") from None
    return _read_telemetry(path)


def _check(path, t, omega, what: str):
    t, omega = np.asarray(t, float), np.asarray(omega, float)
    if len(t) < 2:
        raise CamobsInputError(f"{path}: {what} has {len(t)} gyro sample(s); need at least 2")
    bad = ~np.all(np.isfinite(omega), axis=1) | ~np.isfinite(t)
    if bad.any():
        raise CamobsInputError(f"{path}: {what}: gyro sample {int(np.argmax(bad)) + 1} is not finite")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise CamobsInputError(f"{path}: {what}: times must strictly increase, but sample {i + 1} "
                               f"(t = {t[i]:.9g} s) follows t = {t[i - 1]:.9g} s")
    problem = omega_limit_problem(omega, f"{path}: {what}", where=lambda k: f"sample {k + 1} (t = {t[k]:g} s)")
    if problem:
        raise CamobsInputError(problem)
    return t, omega


def _read_telemetry(path) -> MotionLog:
    try:
        import telemetry_parser
    except ImportError:
        raise CamobsInputError(TELEMETRY_HINT.format(python=f"{sys.version_info.major}.{sys.version_info.minor}")
                               ) from None
    try:
        parser = telemetry_parser.Parser(path)
    except OSError as err:
        raise CamobsInputError(f"{path}: no motion track telemetry-parser can read ({err}); pass a gyro log "
                               "as gyro_csv=") from None
    imu = parser.normalized_imu()
    rows = [s for s in imu if s.get("gyro") is not None]
    if not rows:
        raise CamobsInputError(f"{path}: the file's telemetry has no gyroscope samples")
    t = np.array([s["timestamp_ms"] for s in rows], float) / 1e3
    omega = np.array([s["gyro"] for s in rows], float) * (math.pi / 180.0)   # deg/s -> rad/s
    t, omega = _check(path, t, omega, "its telemetry")
    orientation, lens = _telemetry_tags(parser)
    notes = []
    brand = getattr(parser, "camera", None)
    if brand in ("GoPro", "Sony") or abs(t[0]) < 1e-9:
        notes.append("timestamps regenerated from 0 by telemetry-parser: the offset to the video clock is lost "
                     "(the coarse sync finds it)")
    return MotionLog(t, omega, "telemetry", path, "telemetry-parser normalized_imu() axes (not the camera's)",
                     brand, getattr(parser, "model", None), lens, orientation, tuple(notes))


def _telemetry_tags(parser):
    """The IMU orientation tag and the lens mode, where the telemetry carries them."""
    orientation, lens = None, None
    try:
        groups = parser.telemetry()
    except Exception:  # noqa: BLE001  (tags are optional: a file whose dump fails still has its IMU)
        return None, None
    for group in groups:
        for name, tags in group.items():
            if not isinstance(tags, dict):
                continue
            if name == "Gyroscope" and isinstance(tags.get("Orientation"), str):
                orientation = tags["Orientation"]
            if name == "Lens" and lens is None:
                lens = next((str(v) for k, v in tags.items() if isinstance(v, str) and k != "Name"), None)
            if name == "Default" and lens is None and isinstance(tags.get("0x56464f56"), str):
                # GoPro's VFOV tag: W(ide), M(edium), N(arrow), L(inear), S(uperView).
                lens = {"W": "Wide", "M": "Medium", "N": "Narrow", "L": "Linear", "S": "SuperView"}.get(
                    tags["0x56464f56"], tags["0x56464f56"])
    return orientation, lens


def _read_gcsv(path) -> MotionLog:
    meta, header, rows = {}, None, []
    try:
        fh = open(path, encoding="utf-8-sig")
    except OSError as err:
        raise CamobsInputError(f"{path}: cannot read the gyro log ({err})") from err
    with fh:
        first = fh.readline().strip()
        if first.upper() != "GYROFLOW IMU LOG":
            raise CamobsInputError(f"{path}: not a Gyroflow .gcsv (its first line is {first[:40]!r}, expected "
                                   "'GYROFLOW IMU LOG')")
        for n, line in enumerate(fh, start=2):
            cells = [c.strip() for c in line.strip().split(",")]
            if not any(cells):
                continue
            if header is None:
                if cells[0] == "t":
                    header = cells
                else:
                    meta[cells[0]] = ",".join(cells[1:])
                continue
            if len(cells) != len(header):
                raise CamobsInputError(f"{path}: line {n} has {len(cells)} cells, the header has {len(header)}")
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                raise CamobsInputError(f"{path}: line {n}: not numbers: {line.strip()[:60]!r}") from None
    if header is None or not {"gx", "gy", "gz"} <= set(header):
        raise CamobsInputError(f"{path}: no 't,gx,gy,gz,...' header line")
    try:
        tscale = float(meta.get("tscale", "0.001"))
        gscale = float(meta.get("gscale", "1"))
    except ValueError:
        raise CamobsInputError(f"{path}: tscale and gscale must be numbers") from None
    data = np.asarray(rows, float).reshape(-1, len(header))
    cols = [header.index(c) for c in ("gx", "gy", "gz")]
    t, omega = _check(path, data[:, header.index("t")] * tscale, data[:, cols] * gscale, "its IMU table")
    return MotionLog(t, omega, "gcsv", path, "the .gcsv's IMU axes (its orientation tag, if any, not applied)",
                     meta.get("vendor"), meta.get("id") or meta.get("model"), meta.get("lens_info"),
                     meta.get("orientation"), ())


def write_gcsv(path, t, omega, *, tscale: float = 1e-6, gscale: float = 1e-6, orientation: str = "XYZ",
               vendor: str = "camobs-jax", note: str = "") -> None:
    """Write a gyro log (``t`` (G,) s, ``omega`` (G, 3) rad/s) as a Gyroflow ``.gcsv``:
    integer ticks of ``tscale`` s and integer units of ``gscale`` rad/s (1 µs and
    1e-6 rad/s by default: the round trip is exact to half of each), the accelerometer
    columns zero (this log has none)."""
    t, omega = np.asarray(t, float), np.asarray(omega, float)
    if t.ndim != 1 or omega.shape != (t.shape[0], 3):
        raise CamobsInputError(f"a .gcsv needs t (G,) and omega (G, 3), got {t.shape} and {omega.shape}")
    ticks = np.rint(t / tscale).astype(np.int64)
    units = np.rint(omega / gscale).astype(np.int64)
    lines = ["GYROFLOW IMU LOG", "version,1.3", f"id,{vendor}", f"orientation,{orientation}", f"vendor,{vendor}"]
    if note:
        lines.append(f"note,{note}")
    lines += [f"tscale,{tscale!r}", f"gscale,{gscale!r}", "ascale,1", "t,gx,gy,gz,ax,ay,az"]
    lines += [f"{k},{g[0]},{g[1]},{g[2]},0,0,0" for k, g in zip(ticks, units)]
    with open(os.fspath(path), "w") as fh:
        fh.write("\n".join(lines) + "\n")
