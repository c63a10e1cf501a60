"""From a video file (or a folder of images) and a gyro log to a recorded-tracks file.

:func:`track_video` is the library side of ``camobs-jax track VIDEO --gyro GYRO.csv
--out TRACKS.npz``; :func:`write_tracks_npz` writes its result.

Inputs
------
- VIDEO: a video file OpenCV can decode, read frame by frame, or a folder of images;
  the frame times from ``fps`` or the container (:mod:`camobs_jax.video._files`).
- GYRO: the toolkit's gyro CSV (:mod:`camobs_jax._gyro_log`), a Gyroflow ``.gcsv``,
  or a file with telemetry, the video itself by default (:mod:`camobs_jax._telemetry`).

Output: the recorded-tracks NPZ of ``camobs-jax estimate`` (README, "Tracks file
format", and ``camobs_jax._tracks``), with two more arrays:

- ``t`` (T,) frame times, s; ``omega`` (T, 3) the gyro interpolated to the frame
  times (:func:`~camobs_jax._gyro_log.interpolate_gyro`); ``pixels`` (T, N, 2) px, NaN
  where a track is not seen; ``image_size`` [width, height];
- ``gyro_t`` (G,) s and ``gyro`` (G, 3) rad/s: the raw gyro stream as read (same
  clock and frame as the CSV), so that a camera-gyro time offset can be estimated
  later. Readers that do not know them ignore them, and files without them still
  load.

OpenCV (and tqdm, for the progress bar) are optional: ``pip install camobs-jax[video]``.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from .._errors import CamobsInputError
from .._gyro_log import check_gyro_covers, interpolate_gyro
from .._recording import MIN_FRAMES, Recording, recording_from_arrays
from .._telemetry import read_motion
from .._tracks import save_tracks
from ._files import _Frames, _prefetched
from ._opencv import INSTALL_HINT, _cv2
from ._tracker import LKTracker


@dataclasses.dataclass(frozen=True)
class TrackingStats:
    """Counts over every track the tracker started (short ones included).

    ``n_frames``; ``n_detected`` tracks started; ``n_kept`` in the output; ``n_short``
    removed for being shorter than ``min_track_length``; ``n_over_cap`` removed by
    ``max_output_tracks``; ``ended`` how many tracks ended for each reason
    (``camobs_jax.video.END_REASONS``: ``end`` reached the last frame, ``lost`` LK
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
    """Track features through ``video`` and attach the gyro ``gyro_csv``: a gyro CSV
    (:mod:`camobs_jax._gyro_log`), a Gyroflow ``.gcsv``, a file with telemetry, or
    None for the video's own telemetry (:func:`camobs_jax._telemetry.read_motion`).
    The video formats and the frame times: :mod:`camobs_jax.video._files`.

    The tracker is :class:`camobs_jax.video.LKTracker`: at most ``max_tracks`` live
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
    of :func:`~camobs_jax._gyro_log.read_gyro_csv` /
    :func:`~camobs_jax._gyro_log.check_gyro_covers`."""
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
