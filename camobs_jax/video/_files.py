"""Video files and image folders, written and read one frame at a time.

- :func:`write_frames` writes grey frames as a video file (``VIDEO_SUFFIXES``; FFV1
  in AVI is lossless) or as a folder of PNGs.
- :class:`_Frames` reads a video file OpenCV can decode, frame by frame (never held
  whole), or a folder of images (``IMAGE_SUFFIXES``; other files and hidden files
  are ignored) in natural name order (``f2`` before ``f10``; the same as plain name
  order for zero-padded names). Colour is converted to grey.
- Frame times: with ``fps`` given, t_k = k / fps (a folder needs it). Otherwise from
  the container: the decoder's per-frame timestamps (``CAP_PROP_POS_MSEC``); when they
  agree within 1 ms with the container's frame rate (``CAP_PROP_FPS``) they are taken
  as t_0 + k / fps_container (so millisecond-rounded stamps, as in Matroska, do not
  jitter), otherwise as they are (variable frame rate); a container with neither
  usable needs ``fps``.
- :func:`_prefetched` decodes ahead in a worker thread while the tracker works."""

from __future__ import annotations

import os
import queue
import re
import threading
from collections.abc import Iterable

import numpy as np

from .._errors import CamobsInputError
from ._opencv import _cv2

VIDEO_SUFFIXES = (".avi", ".mkv", ".mp4", ".mov")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pbm", ".pnm",
                  ".webp", ".jp2")


def write_frames(path, frames: Iterable[np.ndarray], fps: float | int, *, codec: str = "FFV1") -> int:
    """Write grey uint8 ``frames`` (any iterable, consumed one at a time) as a video
    file when ``path`` ends in one of ``VIDEO_SUFFIXES`` (``codec`` a fourcc; the
    default FFV1 in AVI is lossless and round-trips bit-exactly through
    opencv-python-headless), else as a folder of PNGs ``frame_00000.png``, ... (the
    folder is created). Returns the number of frames written."""
    cv2 = _cv2()
    path = os.fspath(path)
    is_video = os.path.splitext(path)[1].lower() in VIDEO_SUFFIXES
    if not is_video:
        os.makedirs(path, exist_ok=True)
    writer, n = None, 0
    try:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.ndim != 2 or frame.dtype != np.uint8:
                raise CamobsInputError(f"frames must be 2-D uint8 grey images, got {frame.dtype} {frame.shape}")
            if not is_video:
                if not cv2.imwrite(os.path.join(path, f"frame_{n:05d}.png"), frame):
                    raise OSError(f"{path}: could not write frame {n} as PNG")
            else:
                if writer is None:
                    h, w = frame.shape
                    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*codec), float(fps), (w, h),
                                             isColor=False)
                    if not writer.isOpened():
                        raise OSError(f"{path}: OpenCV cannot write a {codec!r} video here; try another codec "
                                      "(e.g. MJPG) or a folder of PNGs")
                writer.write(frame)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n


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
                raise CamobsInputError(f"{source} is a folder of images: give its frame rate (fps=)")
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
        raise CamobsInputError(f"{self.source}: the container has no usable frame times; give fps=")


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
