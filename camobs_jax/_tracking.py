"""From a video file (or a folder of images) and a gyro log to a recorded-tracks file.

:func:`track_video` is the library side of ``camobs-jax track VIDEO --gyro GYRO.csv
--out TRACKS.npz``; :func:`write_tracks_npz` writes its result.

Inputs
------
- VIDEO: a video file OpenCV can decode, read frame by frame (never held whole), or a
  folder of images (``.png``, ``.jpg``, ``.tif``, ``.bmp``, ``.pgm``, ...; other files
  and hidden files are ignored) taken in natural name order (``f2`` before ``f10``;
  the same as plain name order for zero-padded names). Colour is converted to grey.
- Frame times: with ``fps`` given, t_k = k / fps (a folder needs it). Otherwise from
  the container: the decoder's per-frame timestamps (``CAP_PROP_POS_MSEC``); when they
  agree within 1 ms with the container's frame rate (``CAP_PROP_FPS``) they are taken
  as t_0 + k / fps_container (so millisecond-rounded stamps, as in Matroska, do not
  jitter), otherwise as they are (variable frame rate); a container with neither
  usable needs ``fps``.
- GYRO.csv: a header row naming at least the columns ``t,omega_x,omega_y,omega_z``
  (any order; other columns are ignored), then one row per sample: t in s, strictly
  increasing, on the same clock as the frames; ω in rad/s in the camera frame (x
  right, y down, z forward; eq 4), |ω| <= ``_recording.MAX_OMEGA`` (50 rad/s). Any
  rate; it must cover every frame time. Cells are plain decimal numbers
  (``_tracks.csv_number``: no ``_`` separators, no ``inf``).

Output: the recorded-tracks NPZ of ``camobs-jax estimate`` (README, "Tracks file
format", and ``camobs_jax._tracks``), with two more arrays:

- ``t`` (T,) frame times, s; ``omega`` (T, 3) the gyro interpolated to the frame
  times (:func:`interpolate_gyro`); ``pixels`` (T, N, 2) px, NaN where a track is
  not seen; ``image_size`` [width, height];
- ``gyro_t`` (G,) s and ``gyro`` (G, 3) rad/s: the raw gyro stream as read (same
  clock and frame as the CSV), so that a camera-gyro time offset can be estimated
  later. Readers that do not know them ignore them, and files without them still
  load.

OpenCV (and tqdm, for the progress bar) are optional: ``pip install camobs-jax[video]``.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import queue
import re
import threading
import time

import numpy as np

from ._errors import CamobsInputError
from ._recording import MIN_FRAMES, Recording, omega_limit_problem, recording_from_arrays
from ._tracks import csv_number
from ._video import INSTALL_HINT, LKTracker, _cv2

GYRO_COLUMNS = ("t", "omega_x", "omega_y", "omega_z")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pbm", ".pnm",
                  ".webp", ".jp2")
# Samples per interpolating polynomial of the gyro (degree 5), as in the batch fit.
GYRO_STENCIL = 6
# Frame times may lie this far outside the gyro log (rounding of the stamps).
COVER_TOLERANCE = 1e-6
# A gyro interval longer than this many median intervals, during the video, is a dropout.
MAX_GAP = 10.0


# ---------------------------------------------------------------------------------
# Gyro log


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


# ---------------------------------------------------------------------------------
# Frames


def _natural_key(name: str):
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", name)]


def _grey(cv2, img):
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise CamobsInputError(f"frames must be 8- or 16-bit images, got {img.dtype}")
    return img


class _Frames:
    """Frames of a video file or an image folder, one at a time, with their times."""

    def __init__(self, cv2, source: str, fps: float | int | None):
        self.cv2, self.source, self.fps = cv2, source, fps
        self.is_folder = os.path.isdir(source)
        self.msec: list[float] = []
        self._first = None
        if self.is_folder:
            names = sorted((n for n in os.listdir(source)
                            if not n.startswith(".") and os.path.splitext(n)[1].lower() in IMAGE_SUFFIXES
                            and os.path.isfile(os.path.join(source, n))), key=_natural_key)
            if not names:
                raise CamobsInputError(f"{source}: empty folder: no images ({', '.join(IMAGE_SUFFIXES)})")
            if fps is None:
                raise CamobsInputError(f"{source} is a folder of images: give its frame rate (fps, --fps)")
            self.files = [os.path.join(source, n) for n in names]
            self.n_hint = len(names)
            self.container_fps = None
        else:
            if not os.path.exists(source):
                raise CamobsInputError(f"video not found: {source}")
            self.cap = cv2.VideoCapture(source)
            if not self.cap.isOpened():
                raise CamobsInputError(f"{source}: not a video OpenCV can decode (cannot open it)")
            ok, frame = self.cap.read()
            if not ok or frame is None:
                self.cap.release()
                raise CamobsInputError(f"{source}: not a video OpenCV can decode (no frame could be read)")
            self._first = frame
            self.msec.append(self.cap.get(cv2.CAP_PROP_POS_MSEC))
            count = self.cap.get(cv2.CAP_PROP_FRAME_COUNT)
            self.n_hint = int(count) if np.isfinite(count) and count > 0 else None
            cfps = self.cap.get(cv2.CAP_PROP_FPS)
            self.container_fps = float(cfps) if np.isfinite(cfps) and cfps > 0 else None

    def close(self) -> None:
        if not self.is_folder:
            self.cap.release()

    def first_time(self) -> float:
        if self.fps is not None:
            return 0.0
        m = self.msec[0] if self.msec else float("nan")
        return m / 1000 if np.isfinite(m) else 0.0

    def expected_last_time(self) -> float | None:
        """An estimate from the metadata (exact for folders), for an early coverage check."""
        if self.n_hint is None:
            return None
        rate = self.fps if self.fps is not None else self.container_fps
        return None if rate is None else self.first_time() + (self.n_hint - 1) / rate

    def __iter__(self):
        cv2 = self.cv2
        if self.is_folder:
            for f in self.files:
                img = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise CamobsInputError(f"{f}: not an image OpenCV can read")
                yield img
            return
        try:
            frame = self._first
            while frame is not None:
                yield _grey(cv2, frame)
                ok, frame = self.cap.read()
                if not ok:
                    break
                self.msec.append(self.cap.get(cv2.CAP_PROP_POS_MSEC))
        finally:
            self.cap.release()

    def times(self, n: int) -> tuple[np.ndarray, str, float | None]:
        """(t (n,), where they came from, the frame rate used or None)."""
        k = np.arange(n)
        if self.fps is not None:
            return k / self.fps, "fps argument", float(self.fps)
        ms = np.asarray(self.msec[:n], float)
        stamps_ok = ms.shape == (n,) and np.all(np.isfinite(ms)) and np.all(np.diff(ms) > 0)
        cfps = self.container_fps
        if stamps_ok and cfps is not None and np.all(np.abs(ms - ms[0] - 1000 * k / cfps) <= 1.0):
            return ms[0] / 1000 + k / cfps, "container frame rate", cfps
        if stamps_ok:
            return ms / 1000, "container timestamps", None
        if cfps is not None:
            return k / cfps, "container frame rate", cfps
        raise CamobsInputError(f"{self.source}: the container has no usable frame times; give fps (--fps)")


class _Raised:
    def __init__(self, err):
        self.err = err


def _prefetched(iterable, depth: int = 8):
    """Iterate ``iterable`` in a worker thread, at most ``depth`` items ahead, so that
    decoding the next frames overlaps tracking the current one (OpenCV releases the
    GIL in both). Exceptions are re-raised here; stopping early stops the worker."""
    items: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                items.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work():
        it = iter(iterable)
        try:
            for item in it:
                if not put(item):
                    return
            put(done)
        except BaseException as err:  # handed to the consumer
            put(_Raised(err))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    worker = threading.Thread(target=work, name="camobs-frames", daemon=True)
    worker.start()
    try:
        while True:
            item = items.get()
            if item is done:
                return
            if isinstance(item, _Raised):
                raise item.err
            yield item
    finally:
        stop.set()
        worker.join()


# ---------------------------------------------------------------------------------
# Tracking


@dataclasses.dataclass(frozen=True)
class TrackingStats:
    """Counts over every track the tracker started (short ones included).

    ``n_frames``; ``n_detected`` tracks started; ``n_kept`` in the output; ``n_short``
    removed for being shorter than ``min_track_length``; ``n_over_cap`` removed by
    ``max_output_tracks``; ``ended`` how many tracks ended for each reason
    (``camobs_jax._video.END_REASONS``: ``end`` reached the last frame, ``lost`` LK
    failed, ``forward_backward`` failed the forward-backward check, ``border`` left
    the image, ``merged`` ran onto an older track); ``redetect_frames`` the frames
    where new corners were added after the first detection, ``n_redetected`` how many
    corners that added; ``time_source`` of the frame times; ``fps`` (None for
    variable-rate timestamps); ``seconds`` spent reading and tracking."""

    n_frames: int
    n_detected: int
    n_kept: int
    n_short: int
    n_over_cap: int
    ended: dict
    redetect_frames: np.ndarray
    n_redetected: int
    time_source: str
    fps: float | None
    seconds: float

    def summary(self) -> str:
        ended = ", ".join(f"{k} {v}" for k, v in self.ended.items())
        return (f"{self.n_frames} frames, {self.n_detected} tracks started ({self.n_redetected} in "
                f"{len(self.redetect_frames)} re-detections), {self.n_kept} kept, {self.n_short} shorter than "
                f"min_track_length, {self.n_over_cap} over the cap; ended: {ended}; frame times from "
                f"{self.time_source}; {self.seconds:.1f} s ({1e3 * self.seconds / max(self.n_frames, 1):.1f} "
                "ms/frame)")


@dataclasses.dataclass(frozen=True)
class TrackingResult:
    """What :func:`track_video` returns, in the file convention (plain NumPy).

    ``t`` (T,) frame times, s; ``pixels`` (T, N, 2) px, NaN where missing; ``omega``
    (T, 3) the gyro at the frame times, rad/s; ``gyro_t`` (G,), ``gyro`` (G, 3) the
    raw gyro log; ``image_size`` (W, H); per track ``track_start`` (first frame),
    ``track_length`` (frames), ``track_end_reason`` (str, see :class:`TrackingStats`)
    and ``track_fb_error`` (largest forward-backward error along it, px);
    ``stats`` (:class:`TrackingStats`); ``source`` the video path; ``motion`` what the
    gyro log was (:meth:`camobs_jax._telemetry.MotionLog.metadata`: its source, axes,
    the camera's make, model and lens mode where known)."""

    t: np.ndarray
    pixels: np.ndarray
    omega: np.ndarray
    gyro_t: np.ndarray
    gyro: np.ndarray
    image_size: tuple[int, int]
    track_start: np.ndarray
    track_length: np.ndarray
    track_end_reason: np.ndarray
    track_fb_error: np.ndarray
    stats: TrackingStats
    source: str
    motion: dict = dataclasses.field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.t.shape[0]

    @property
    def n_points(self) -> int:
        return self.pixels.shape[1]

    def to_recording(self) -> Recording:
        """The validated :class:`~camobs_jax._recording.Recording` (what ``load_tracks`` would give)."""
        return recording_from_arrays(self.t, self.omega, self.pixels, self.image_size,
                                     gyro_t=self.gyro_t, gyro=self.gyro)


def _progress_bar(enabled: bool, total, desc: str):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError as err:
        raise ImportError(f"the progress bar needs tqdm: {INSTALL_HINT} (or pass progress=False)") from err
    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True, leave=True)


def track_video(
    video,
    gyro_csv=None,
    *,
    fps: float | int | None = None,
    max_tracks: int = 60,
    min_track_length: int = 10,
    quality: float = 0.01,
    min_distance: float = 20.0,
    fb_threshold: float = 0.5,
    max_output_tracks: int | None = None,
    win_size: int = 21,
    max_level: int = 3,
    border: int = 16,
    progress: bool = True,
) -> TrackingResult:
    """Track features through ``video`` and attach the gyro ``gyro_csv`` (module
    docstring for both formats and the frame times): a gyro CSV, a Gyroflow
    ``.gcsv``, a file with telemetry, or None for the video's own telemetry
    (:func:`camobs_jax._telemetry.read_motion`).

    The tracker is :class:`camobs_jax._video.LKTracker`: at most ``max_tracks`` live
    tracks (new corners are detected, ``min_distance`` px from each other and from
    live tracks, when fewer than half remain), Shi-Tomasi detector quality level
    ``quality`` (relative to the best corner of the frame), forward-backward
    threshold ``fb_threshold`` px, LK window ``win_size`` px on ``max_level``
    pyramid levels, tracks ended ``border`` px from the edge or when they run within
    ``min_distance / 2`` px of an older track. Tracks seen in fewer than
    ``min_track_length`` frames are dropped; ``max_output_tracks`` keeps only that
    many of the longest (the batch fit's cost grows with the square of the number of
    tracks). ``fps`` gives the frame times t_k = k / fps (required for an image
    folder; for a video file it overrides the container). ``progress`` shows a tqdm
    progress bar on stderr.

    The gyro log is read and checked first, then checked to cover the first frame
    (and, from the container's frame count, the last one) before tracking starts;
    the exact check against every frame time follows. Errors are
    :class:`CamobsInputError` naming the file: missing or unreadable video, empty
    folder, folder without ``fps``, fewer than 10 frames, no trackable corners (or
    fewer than 4 tracks of ``min_track_length`` frames), and each gyro-log problem
    of :func:`read_gyro_csv` / :func:`check_gyro_covers`."""
    cv2 = _cv2()
    video = os.fspath(video)
    gyro_csv = None if gyro_csv is None else os.fspath(gyro_csv)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise CamobsInputError(f"fps must be a positive frame rate, got {fps}")
    if int(min_track_length) < 2:
        raise CamobsInputError(f"min_track_length must be >= 2 frames, got {min_track_length}")
    if max_output_tracks is not None and int(max_output_tracks) < 4:
        raise CamobsInputError(f"max_output_tracks must be >= 4, got {max_output_tracks}")
    tracker = LKTracker(max_tracks=max_tracks, quality=quality, min_distance=min_distance,
                        fb_threshold=fb_threshold, win_size=win_size, max_level=max_level, border=border)
    from ._telemetry import read_motion

    log = read_motion(video if gyro_csv is None else gyro_csv)
    gyro_csv = log.path
    gyro_t, gyro = log.t, log.omega
    what = f"{gyro_csv}: the gyro log"
    frames = _Frames(cv2, video, fps)
    try:
        last = frames.expected_last_time()
        if last is not None and not frames.is_folder:
            # From the container's frame count, which may be approximate: some slack
            # (2 frame periods and 2 % of the length) before the exact check.
            last -= 2.0 / (frames.fps or frames.container_fps) + 0.02 * (last - frames.first_time())
        check_gyro_covers(gyro_t, frames.first_time(), max(frames.first_time(), last or 0.0), what=what)
    except BaseException:
        frames.close()
        raise

    bar = _progress_bar(progress, frames.n_hint, os.path.basename(video.rstrip("/\\")) or video)
    t_start = time.perf_counter()
    try:
        for frame in _prefetched(frames):
            try:
                live = tracker.update(frame)
            except CamobsInputError as err:
                raise CamobsInputError(f"{video}: {err}") from None
            if bar is not None:
                bar.update(1)
                if tracker.n_frames % 10 == 0:
                    bar.set_postfix(tracks=live, refresh=False)
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t_start
    n = tracker.n_frames
    if n < MIN_FRAMES:
        raise CamobsInputError(f"{video}: too few frames: {n}, need at least {MIN_FRAMES}")
    t, time_source, rate = frames.times(n)
    check_gyro_covers(gyro_t, float(t[0]), float(t[-1]), what=what)
    out = tracker.finish(min_length=int(min_track_length), max_output=max_output_tracks)
    if out.n_detected == 0:
        raise CamobsInputError(
            f"{video}: no trackable corners in any of its {n} frames (blank, blurred or featureless?); "
            f"a lower detector quality (now {quality}) finds weaker corners")
    if out.pixels.shape[1] < 4:
        raise CamobsInputError(
            f"{video}: only {out.pixels.shape[1]} of {out.n_detected} tracks last at least "
            f"min_track_length = {min_track_length} frames; need 4 (a shorter min_track_length, a lower "
            "quality or a slower camera motion may help)")
    h, w = tracker.frame_shape
    redetect = out.redetect_frames
    stats = TrackingStats(
        n_frames=n, n_detected=out.n_detected, n_kept=out.pixels.shape[1], n_short=out.n_short,
        n_over_cap=out.n_over_cap, ended=out.ended, redetect_frames=redetect,
        n_redetected=int(out.detections[1:, 1].sum()), time_source=time_source, fps=rate, seconds=seconds)
    omega = interpolate_gyro(gyro_t, gyro, t)
    return TrackingResult(t, out.pixels, omega, gyro_t, gyro, (int(w), int(h)), out.start, out.length,
                          out.end_reason, out.fb_error, stats, video, log.metadata())


def write_tracks_npz(path, result: TrackingResult) -> None:
    """Write ``result`` as a recorded-tracks NPZ (module docstring): ``t``, ``omega``
    (T, 3), ``pixels``, ``image_size`` and the raw gyro ``gyro_t``, ``gyro``, through
    the one tracks writer (``_tracks.save_tracks``). Nothing is dropped or checked
    here beyond shapes: ``load_tracks`` validates the file for the estimators."""
    from ._tracks import save_tracks

    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() != ".npz":
        raise CamobsInputError(f"{path}: a tracks file written by track must end in .npz")
    t, omega, pixels = (np.asarray(a, float) for a in (result.t, result.omega, result.pixels))
    gyro_t, gyro = np.asarray(result.gyro_t, float), np.asarray(result.gyro, float)
    if (t.ndim != 1 or omega.shape != (t.shape[0], 3) or pixels.ndim != 3 or pixels.shape[0] != t.shape[0]
            or pixels.shape[2] != 2 or gyro_t.ndim != 1 or gyro.shape != (gyro_t.shape[0], 3)):
        raise CamobsInputError(
            f"inconsistent shapes: t {t.shape}, omega {omega.shape}, pixels {pixels.shape}, "
            f"gyro_t {gyro_t.shape}, gyro {gyro.shape}")
    rec = recording_from_arrays(t, omega, pixels, result.image_size, gyro_t=gyro_t, gyro=gyro, validate=False)
    save_tracks(path, rec, meta={**result.motion, "video": os.path.abspath(result.source)})
