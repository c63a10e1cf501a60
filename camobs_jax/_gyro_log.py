"""The toolkit's gyro log: a CSV read, checked and written, its coverage of a video's
frame times checked, and its rates interpolated to the frame times.

GYRO.csv: a header row naming at least the columns ``t,omega_x,omega_y,omega_z``
(any order; other columns are ignored), then one row per sample: t in s, strictly
increasing, on the same clock as the frames; ω in rad/s in the camera frame (x
right, y down, z forward; eq 4), |ω| <= ``_recording.MAX_OMEGA`` (50 rad/s). Any
rate; it must cover every frame time. Cells are plain decimal numbers
(``_tracks.csv_number``: no ``_`` separators, no ``inf``).

The other motion logs (a video's own telemetry, Gyroflow's ``.gcsv``) are read by
:mod:`camobs_jax._telemetry`, which reads this one too (:func:`read_motion
<camobs_jax._telemetry.read_motion>`). No OpenCV here: ``camobs-jax track``
reads the log with it, and the diagnosis of a bad fit re-samples a raw gyro stream
at other frame rates (:mod:`camobs_jax._diagnose`)."""

from __future__ import annotations

import csv
import os

import numpy as np

from ._errors import CamobsInputError
from ._recording import omega_limit_problem
from ._tracks import csv_number

GYRO_COLUMNS = ("t", "omega_x", "omega_y", "omega_z")
# Samples per interpolating polynomial of the gyro (degree 5), as in the batch fit.
GYRO_STENCIL = 6
# Frame times may lie this far outside the gyro log (rounding of the stamps).
COVER_TOLERANCE = 1e-6
# A gyro interval longer than this many median intervals, during the video, is a dropout.
MAX_GAP = 10.0


def read_gyro_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read and check a gyro log: returns ``t`` (G,) s and ``omega`` (G, 3) rad/s.

    Each problem is a :class:`CamobsInputError` naming the file and the row (the
    file's line number) or column: missing file, missing or repeated columns, a row
    with the wrong number of cells, an empty or non-numeric cell (Python-only
    spellings such as ``1_000`` included), a non-finite value, a rate above
    ``MAX_OMEGA`` (50 rad/s: deg/s or another unit), times that do not strictly
    increase, fewer than 2 samples."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CamobsInputError(f"gyro log not found: {path}")
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # utf-8-sig: tolerate a BOM
    except OSError as err:
        raise CamobsInputError(f"{path}: cannot read the gyro log ({err})") from err
    with fh:
        reader = csv.reader(fh)
        header, line = None, 0
        for row in reader:
            if any(c.strip() for c in row):
                header, line = [c.strip() for c in row], reader.line_num
                break
        if header is None:
            raise CamobsInputError(f"{path}: empty gyro log; expected a header {','.join(GYRO_COLUMNS)}")
        names = [h.lower() for h in header]
        missing = [c for c in GYRO_COLUMNS if c not in names]
        if missing:
            raise CamobsInputError(
                f"{path}: missing column(s) {', '.join(missing)} in the header (line {line}: "
                f"{','.join(header)}); the gyro log needs {','.join(GYRO_COLUMNS)} (s, rad/s)")
        repeated = sorted({c for c in GYRO_COLUMNS if names.count(c) > 1})
        if repeated:
            raise CamobsInputError(f"{path}: column(s) {', '.join(repeated)} appear more than once in the header")
        cols = [names.index(c) for c in GYRO_COLUMNS]
        values, lines = [], []
        for row in reader:
            if not any(c.strip() for c in row):
                continue
            r = reader.line_num
            if len(row) != len(header):
                raise CamobsInputError(f"{path}: row {r} has {len(row)} cells, the header has {len(header)}")
            out = []
            for c, name in zip(cols, GYRO_COLUMNS):
                cell = row[c].strip()
                if cell == "":
                    raise CamobsInputError(f"{path}: row {r}, column {name}: empty cell")
                try:
                    v = csv_number(cell)
                except ValueError as err:
                    raise CamobsInputError(f"{path}: row {r}, column {name}: {err}") from None
                out.append(v)
            problem = omega_limit_problem([out[1:]], f"{path}: row {r}", where=lambda _: f"t = {out[0]:g} s")
            if problem:
                raise CamobsInputError(problem)
            values.append(out)
            lines.append(r)
    if len(values) < 2:
        raise CamobsInputError(f"{path}: the gyro log has {len(values)} sample(s); need at least 2")
    data = np.asarray(values, float)
    t = data[:, 0]
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        i = int(bad[0]) + 1
        raise CamobsInputError(
            f"{path}: row {lines[i]}, column t: times must strictly increase, but t = {t[i]:.9g} s "
            f"follows t = {t[i - 1]:.9g} s (row {lines[i - 1]})")
    return t, data[:, 1:]


def write_gyro_csv(path, t, omega) -> None:
    """Write a gyro log ``t,omega_x,omega_y,omega_z`` (full float precision)."""
    t = np.asarray(t, float)
    omega = np.asarray(omega, float)
    if t.ndim != 1 or omega.shape != (t.shape[0], 3):
        raise CamobsInputError(f"gyro samples must be t (G,) and omega (G, 3), got {t.shape} and {omega.shape}")
    with open(os.fspath(path), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(GYRO_COLUMNS)
        for ti, wi in zip(t, omega):
            w.writerow([repr(float(ti))] + [repr(float(x)) for x in wi])


def check_gyro_covers(gyro_t, t_first: float, t_last: float, *, what: str = "the gyro log") -> None:
    """Fail unless [t_first, t_last] lies within the gyro log's span (±1 µs), and
    unless the log is free of gaps there: no interval between samples around that
    span longer than ``MAX_GAP`` times the log's median interval (a dropout the
    interpolation would bridge with a guess)."""
    gyro_t = np.asarray(gyro_t, float)
    if t_first < gyro_t[0] - COVER_TOLERANCE or t_last > gyro_t[-1] + COVER_TOLERANCE:
        raise CamobsInputError(
            f"{what} does not cover the video: gyro samples span {gyro_t[0]:.6g} .. {gyro_t[-1]:.6g} s, "
            f"the frames {t_first:.6g} .. {t_last:.6g} s (same clock); record the gyro from before the "
            "first frame to after the last")
    dt = np.diff(gyro_t)
    lo = max(int(np.searchsorted(gyro_t, t_first, side="right")) - 1 - GYRO_STENCIL // 2, 0)
    hi = min(int(np.searchsorted(gyro_t, t_last, side="left")) + GYRO_STENCIL // 2, len(dt))
    median = float(np.median(dt))
    if hi > lo:
        i = lo + int(np.argmax(dt[lo:hi]))
        if dt[i] > MAX_GAP * median:
            raise CamobsInputError(
                f"{what} has a gap of {dt[i]:.6g} s between t = {gyro_t[i]:.6g} and {gyro_t[i + 1]:.6g} s "
                f"(samples {i + 1} and {i + 2}; its median interval is {median:.6g} s), within the video")


def interpolate_gyro(gyro_t, gyro, t) -> np.ndarray:
    """The gyro rates at times ``t`` (T,): (T, 3), by the degree-5 polynomial through
    the 6 samples nearest each time (3 on each side; one-sided at the ends of the
    log), the interpolant the batch fit uses between frames.

    Why not linear: a gyro logged at a rate near the frame rate (or slower) samples
    the rates sparsely, and linear interpolation is in error by h² |ω''| / 8 between
    samples h apart: for a 0.5 rad/s, 1 Hz pan logged at 20 Hz that is 6e-3 rad/s,
    more than a good gyro's noise. The local quintic is in error by O(h⁶ |ω⁽⁶⁾|)
    (3e-6 rad/s there), needs no global solve (fine on jittered stamps and long
    logs) and does not amplify white gyro noise: for evenly spaced stamps its
    weights' sum of squares is at most 1 away from the ends of the log (1 at a
    sample, 0.71 halfway between two), so the interpolated noise std is at most the
    per-sample std (at most 1.07 times it with stamps jittered by ±20 % of the
    period). With a gyro much faster
    than the frames (200 Hz against 30 fps) the choice hardly matters. Times
    outside the log are not extrapolated: see :func:`check_gyro_covers`."""
    gyro_t = np.asarray(gyro_t, float)
    gyro = np.asarray(gyro, float)
    t = np.asarray(t, float)
    g = gyro_t.shape[0]
    size = min(GYRO_STENCIL, g)
    left = np.clip(np.searchsorted(gyro_t, t, side="right") - 1, 0, g - 2)
    start = np.clip(left - (size // 2 - 1), 0, g - size)
    idx = start[:, None] + np.arange(size)
    nodes = gyro_t[idx]  # (T, S)
    weights = np.ones(nodes.shape)
    for i in range(size):
        for m in range(size):
            if m != i:
                weights[:, i] *= (t - nodes[:, m]) / (nodes[:, i] - nodes[:, m])
    return np.einsum("ts,tsa->ta", weights, gyro[idx])
