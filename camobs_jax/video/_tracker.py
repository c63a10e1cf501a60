"""The one feature tracker of the toolkit (OpenCV), fed one frame at a time.

:class:`LKTracker`: Shi-Tomasi corners (``cv2.goodFeaturesToTrack``, sub-pixel
refined) followed frame to frame by ``cv2.calcOpticalFlowPyrLK`` with a
forward-backward check; a track that fails is ended (NaN from then on), tracks that
run onto one another are merged, and new corners are detected, away from the live
tracks, when too few remain, so tracks start late and end early like real tracker
output. :func:`track_features` runs it over frames held in memory;
:func:`camobs_jax.video.track_video` streams a video file through it."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import CamobsInputError
from ._opencv import _cv2

END_REASONS = ("end", "lost", "forward_backward", "border", "merged")
"""Why a track ended: it reached the last frame; LK failed (status 0 or non-finite);
the forward-backward check failed; it came within ``border`` px of the image edge;
it came within ``min_spacing`` px of an older track (the younger one ends)."""


@dataclasses.dataclass(frozen=True)
class TrackSet:
    """The tracker's output: ``pixels`` (T, N, 2) NaN where not observed; per track
    ``start`` (first frame), ``length`` (frames, one contiguous run), ``end_reason``
    (one of :data:`END_REASONS`), ``fb_error`` (largest forward-backward error along
    it, px). Over every track ever started, short ones included: ``n_detected``,
    ``ended`` (count per reason), ``n_short`` (removed: shorter than
    ``min_length``), ``n_over_cap`` (removed by ``max_output``); ``detections``
    (D, 2) (frame, corners started) of each detection (the first at frame 0 or
    wherever corners first appeared; later rows are re-detections)."""

    pixels: np.ndarray
    start: np.ndarray
    length: np.ndarray
    end_reason: np.ndarray
    fb_error: np.ndarray
    n_detected: int
    ended: dict
    n_short: int
    n_over_cap: int
    detections: np.ndarray

    @property
    def redetect_frames(self) -> np.ndarray:
        """Frames after the first detection where new corners were started."""
        return self.detections[1:, 0]


class LKTracker:
    """Streaming pyramidal Lucas-Kanade tracker; feed frames with :meth:`update`,
    then read the tracks with :meth:`finish`. Only the previous frame is kept.

    Per frame: every live track is followed from the previous frame by
    ``cv2.calcOpticalFlowPyrLK`` (``win_size``, ``max_level`` pyramid levels) and
    tracked back; it ends when LK fails, when the backward track misses its start by
    ``fb_threshold`` px or more (forward-backward check: occlusion, a changing or
    moving surface, slipping on an edge), when it comes within ``border`` px of the
    edge, or when it comes within ``min_spacing`` (default ``min_distance / 2``) px
    of an older live track (two tracks on one feature: the younger ends). Then, when
    fewer than ``min_tracks`` (default ``max_tracks // 2``) are live, up to
    ``max_tracks`` minus the live ones new Shi-Tomasi corners (quality level
    ``quality``, at least ``min_distance`` px apart and from every live track) are
    detected and refined to sub-pixel. So at most ``max_tracks`` tracks are live at
    once; a long video has many more tracks in all."""

    def __init__(self, *, max_tracks: int = 60, min_tracks: int | None = None, quality: float = 0.01,
                 min_distance: float = 20.0, min_spacing: float | None = None, win_size: int = 21,
                 max_level: int = 3, fb_threshold: float = 0.5, border: int = 16):
        self.cv2 = cv2 = _cv2()
        if int(max_tracks) < 4:
            raise CamobsInputError(f"max_tracks must be >= 4, got {max_tracks}")
        if not (0 < quality < 1):
            raise CamobsInputError(f"quality (the detector's quality level) must be in (0, 1), got {quality}")
        if not (min_distance >= 1):
            raise CamobsInputError(f"min_distance must be >= 1 px, got {min_distance}")
        if not (fb_threshold > 0):
            raise CamobsInputError(f"fb_threshold must be > 0 px (inf disables the check), got {fb_threshold}")
        self.max_tracks = int(max_tracks)
        self.min_tracks = self.max_tracks // 2 if min_tracks is None else int(min_tracks)
        self.quality, self.min_distance = float(quality), float(min_distance)
        self.min_spacing = 0.5 * self.min_distance if min_spacing is None else float(min_spacing)
        self.fb_threshold, self.border = float(fb_threshold), int(border)
        self.lk = dict(winSize=(int(win_size), int(win_size)), maxLevel=int(max_level),
                       criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3))
        self.n_frames = 0
        self._prev = None
        self._live = np.zeros(0, int)           # ids of the live tracks, ascending (= oldest first)
        self._pos = np.zeros((0, 2), np.float32)
        self._start: list[int] = []             # per id
        self._end: list[int] = []               # per id: last observed frame
        self._reason: list[int] = []            # per id: index into END_REASONS
        self._fb: list[float] = []              # per id: largest FB error
        self._frame_ids: list[np.ndarray] = []  # per frame: ids observed
        self._frame_pos: list[np.ndarray] = []  # per frame: their positions
        self._detections: list[tuple[int, int]] = []

    @property
    def n_live(self) -> int:
        return len(self._live)

    @property
    def frame_shape(self) -> tuple[int, int] | None:
        """(H, W) of the frames fed so far (None before the first)."""
        return None if self._prev is None else self._prev.shape

    def update(self, frame: np.ndarray) -> int:
        """Track into the next frame (2-D uint8 grey); returns the number of live tracks."""
        frame = np.asarray(frame)
        if frame.ndim != 2 or frame.dtype != np.uint8:
            raise CamobsInputError(f"frame {self.n_frames}: frames must be 2-D uint8 grey images, "
                                   f"got {frame.dtype} of shape {frame.shape}")
        if self._prev is not None and frame.shape != self._prev.shape:
            raise CamobsInputError(f"frame {self.n_frames} is {frame.shape[1]}x{frame.shape[0]} px, "
                                   f"the previous ones {self._prev.shape[1]}x{self._prev.shape[0]}")
        k = self.n_frames
        if self._prev is not None and len(self._live):
            self._step(self._prev, frame, k)
        if len(self._live) < self.min_tracks:
            self._detect(frame, k)
        self._frame_ids.append(self._live.copy())
        self._frame_pos.append(self._pos.copy())
        for j in self._live:
            self._end[j] = k
        self._prev = frame
        self.n_frames += 1
        return len(self._live)

    def _end_tracks(self, ids, reason: str):
        code = END_REASONS.index(reason)
        for j in ids:
            self._reason[j] = code

    def _step(self, prev, frame, k):
        cv2 = self.cv2
        h, w = frame.shape
        p0 = self._pos.reshape(-1, 1, 2)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, frame, p0, None, **self.lk)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(frame, prev, p1, None, **self.lk)
        p1, pb = p1.reshape(-1, 2), pb.reshape(-1, 2)
        fb = np.linalg.norm(pb - self._pos, axis=1)
        b = self.border
        lost = (st1.ravel() != 1) | ~np.all(np.isfinite(p1), axis=1)
        inside = (p1[:, 0] >= b) & (p1[:, 0] <= w - 1 - b) & (p1[:, 1] >= b) & (p1[:, 1] <= h - 1 - b)
        border = ~lost & ~inside
        fb_bad = ~lost & ~border & ((st2.ravel() != 1) | ~(fb < self.fb_threshold))
        ok = ~(lost | border | fb_bad)
        self._end_tracks(self._live[lost], "lost")
        self._end_tracks(self._live[border], "border")
        self._end_tracks(self._live[fb_bad], "forward_backward")
        for j, e in zip(self._live[ok], fb[ok]):
            self._fb[j] = max(self._fb[j], float(e))
        ids, pos = self._live[ok], p1[ok]
        # Minimum spacing: of two tracks that ran together, the younger (larger id) ends.
        if len(ids) > 1:
            d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
            keep = np.ones(len(ids), bool)
            for i in range(len(ids)):
                if keep[i]:
                    close = d[i, i + 1:] < self.min_spacing
                    keep[i + 1:] &= ~close
            self._end_tracks(ids[~keep], "merged")
            ids, pos = ids[keep], pos[keep]
        self._live, self._pos = ids, pos

    def _detect(self, frame, k):
        cv2 = self.cv2
        h, w = frame.shape
        b = self.border
        n = self.max_tracks - len(self._live)
        if n <= 0 or h <= 2 * b or w <= 2 * b:
            return
        mask = np.zeros((h, w), np.uint8)
        mask[b:h - b, b:w - b] = 255
        r = int(np.ceil(self.min_distance))
        for p in self._pos:  # keep new corners away from live tracks
            cv2.circle(mask, (int(round(float(p[0]))), int(round(float(p[1])))), r, 0, -1)
        pts = cv2.goodFeaturesToTrack(frame, maxCorners=int(n), qualityLevel=self.quality,
                                      minDistance=self.min_distance, mask=mask, blockSize=7)
        if pts is None or len(pts) == 0:
            return
        pts = pts.reshape(-1, 1, 2).astype(np.float32)
        # Sub-pixel corner positions: the track starts where the corner really is.
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        cv2.cornerSubPix(frame, pts, (5, 5), (-1, -1), crit)
        pts = pts.reshape(-1, 2)
        inside = (pts[:, 0] >= b) & (pts[:, 0] <= w - 1 - b) & (pts[:, 1] >= b) & (pts[:, 1] <= h - 1 - b)
        pts = pts[inside & np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            return
        first = len(self._start)
        new = np.arange(first, first + len(pts))
        self._start += [k] * len(pts)
        self._end += [k] * len(pts)
        self._reason += [0] * len(pts)
        self._fb += [0.0] * len(pts)
        self._live = np.concatenate([self._live, new])
        self._pos = np.concatenate([self._pos, pts.astype(np.float32)])
        self._detections.append((k, len(pts)))

    def finish(self, *, min_length: int = 1, max_output: int | None = None) -> TrackSet:
        """The tracks so far, without those seen in fewer than ``min_length`` frames and,
        with ``max_output``, only that many of the longest (ties: the earlier start)."""
        n_all = len(self._start)
        start, end = np.asarray(self._start, int), np.asarray(self._end, int)
        length = end - start + 1 if n_all else np.zeros(0, int)
        reason = np.asarray(self._reason, int)
        ended = {r: int(np.sum(reason == i)) for i, r in enumerate(END_REASONS)}
        long_enough = length >= max(int(min_length), 1)
        kept = np.nonzero(long_enough)[0]
        n_over = 0
        if max_output is not None and len(kept) > int(max_output):
            order = np.lexsort((start[kept], -length[kept]))[: int(max_output)]
            n_over = len(kept) - int(max_output)
            kept = np.sort(kept[order])
        column = np.full(n_all, -1)
        column[kept] = np.arange(len(kept))
        pixels = np.full((self.n_frames, len(kept), 2), np.nan)
        for f, (ids, pos) in enumerate(zip(self._frame_ids, self._frame_pos)):
            c = column[ids]
            sel = c >= 0
            pixels[f, c[sel]] = pos[sel]
        det = np.asarray(self._detections, int).reshape(-1, 2)
        return TrackSet(pixels, start[kept], length[kept], np.asarray(END_REASONS, dtype=object)[reason[kept]]
                        .astype(str), np.asarray(self._fb, float)[kept] if n_all else np.zeros(0),
                        n_all, ended, int(np.sum(~long_enough)), n_over, det)


def track_features(frames: np.ndarray, *, min_length: int = 1, **tracker_options) -> np.ndarray:
    """Track corners through ``frames`` (T, H, W) uint8 grey held in memory with
    :class:`LKTracker` (``tracker_options`` are its keywords: ``max_tracks=60``,
    ``quality``, ``min_distance``, ``fb_threshold``, ...). Returns pixels (T, N, 2),
    NaN where a track is not observed, without tracks seen in fewer than
    ``min_length`` frames."""
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[0] < 2:
        raise CamobsInputError(f"frames must have shape (T >= 2, H, W), got {frames.shape}")
    if frames.dtype != np.uint8:
        raise CamobsInputError(f"frames must be uint8 grey images, got dtype {frames.dtype}")
    tracker = LKTracker(**tracker_options)
    for frame in frames:
        tracker.update(frame)
    out = tracker.finish(min_length=min_length)
    if out.n_detected == 0:
        raise CamobsInputError("no trackable corners found in any frame")
    return out.pixels
