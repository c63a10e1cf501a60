"""Synthetic rotating-camera video and feature tracking (OpenCV pyramidal Lucas-Kanade).

A camera that only rotates maps every image to the next by the homography of the
pure rotation: with camera-frame points m(t) = Q(t) m0 (eq 2 with v = 0, the
convention of :func:`frame_rotations`) and p ~ A m (eq 6),

    p(t) ~ A Q(t) A⁻¹ p(0),

whatever the depth of the scene. So a video of a static scene seen by a pan-tilt
camera is one texture, warped frame by frame with H(t) = A Q(t) A⁻¹; the texture
is a picture shipped with scikit-image, enlarged so that the view stays on it.

:func:`track_features` is the front end a user would run on a real video:
Shi-Tomasi corners (``cv2.goodFeaturesToTrack``) followed frame to frame by
``cv2.calcOpticalFlowPyrLK``, with a forward-backward check; a track that fails
is ended (NaN from then on) and new corners are detected when too few remain, so
the tracks start late and end early like real tracker output. With the gyro
rates they make the tracks file of ``camobs-jax estimate`` (:func:`tracks_from_video`,
then ``save_tracks``).

OpenCV and scikit-image are optional dependencies, imported only when used.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._errors import CamobsInputError
from ._recording import Recording, recording_from_arrays
from ._motion import AbstractAngularVelocity
from ._simulate import frame_rotations


def _cv2():
    try:
        import cv2
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "video synthesis and tracking need OpenCV: pip install opencv-python-headless"
        ) from err
    return cv2


def rotation_homography(k: Float[Array, "4"], rotation: Float[Array, "3 3"]) -> np.ndarray:
    """H = A Q A⁻¹ (eq 6-7): maps the pixels of frame 0 to those of the frame where
    camera-frame points are Q m0. Works on stacks of rotations (..., 3, 3)."""
    fx, fy, u0, v0 = (float(x) for x in np.asarray(k, float))
    a = np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])
    a_inv = np.array([[1 / fx, 0.0, -u0 / fx], [0.0, 1 / fy, -v0 / fy], [0.0, 0.0, 1.0]])
    return a @ np.asarray(rotation, float) @ a_inv


def apply_homography(h: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Map (..., N, 2) pixels by (..., 3, 3) homographies (NaN stays NaN)."""
    ph = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    q = np.einsum("...ij,...nj->...ni", h, ph)
    return q[..., :2] / q[..., 2:]


MOSAIC = ("astronaut", "coffee", "camera", "rocket")


def _skimage_grey(name: str) -> np.ndarray:
    cv2 = _cv2()
    try:
        import skimage.data
    except ImportError as err:  # pragma: no cover
        raise ImportError("the default texture needs scikit-image: pip install scikit-image") from err
    if not hasattr(skimage.data, name):
        raise CamobsInputError(f"skimage.data has no image named {name!r}")
    img = np.asarray(getattr(skimage.data, name)())
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


def texture(name: str = "mosaic", size: tuple[int, int] = (1024, 768), *, blur: float = 0.7) -> np.ndarray:
    """A grey float32 texture of ``size`` = (width, height) px: ``skimage.data.<name>``,
    or for ``"mosaic"`` four of its pictures side by side at native resolution
    (more corners than any one of them). It is resized to ``size`` (area or bicubic
    interpolation) and lightly blurred so that the warps do not alias."""
    cv2 = _cv2()
    if name == "mosaic":
        tiles = [_skimage_grey(n) for n in MOSAIC]
        th = 400  # every tile scaled to this height, then two rows of two
        tiles = [cv2.resize(t, (int(round(t.shape[1] * th / t.shape[0])), th), interpolation=cv2.INTER_AREA)
                 for t in tiles]
        rows = [np.concatenate(tiles[:2], axis=1), np.concatenate(tiles[2:], axis=1)]
        width = min(r.shape[1] for r in rows)
        img = np.concatenate([r[:, :width] for r in rows], axis=0)
    else:
        img = _skimage_grey(name)
    size = tuple(int(s) for s in size)
    shrink = size[0] < img.shape[1] and size[1] < img.shape[0]
    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return img


class SyntheticVideo(eqx.Module):
    """A rendered rotating-camera video and what generated it.

    ``frames`` (T, H, W) uint8 grey, ``ts`` (T,) s, ``omega`` (T, 3) rad/s (the
    gyro, camera frame), ``rotations`` Q(t) (T, 3, 3), ``homographies`` A Q A⁻¹
    (T, 3, 3), ``intrinsics`` [fx, fy, u0, v0], ``image_size`` (width, height)."""

    frames: np.ndarray
    ts: np.ndarray
    omega: np.ndarray
    rotations: np.ndarray
    homographies: np.ndarray
    intrinsics: np.ndarray
    image_size: tuple[int, int] = eqx.field(static=True)

    def true_pixels(self, pixels: np.ndarray, frame: int | np.ndarray = 0) -> np.ndarray:
        """Where the scene points seen at ``pixels`` (N, 2) in ``frame`` (a scalar, or
        one frame index per point) lie in every frame: (T, N, 2)."""
        pixels = np.asarray(pixels, float)
        frame = np.broadcast_to(np.asarray(frame), pixels.shape[:1])
        # H(t) H(t_s)⁻¹ takes frame t_s to frame t.
        back = np.linalg.inv(self.homographies[frame])  # (N, 3, 3)
        p0 = apply_homography(back, pixels[:, None, :])[:, 0]  # pixels in frame 0
        return apply_homography(self.homographies, np.broadcast_to(p0, (len(self.ts),) + p0.shape))


def synthesize_video(
    intrinsics: Float[Array, "4"],
    omega: AbstractAngularVelocity,
    *,
    image_size: tuple[int, int] = (640, 480),
    fps: float = 30.0,
    duration: float = 4.0,
    image: np.ndarray | str = "mosaic",
    margin: float = 1.6,
    noise_std: float = 0.0,
    seed: int = 0,
) -> SyntheticVideo:
    """Render the video a pan-tilt camera with ``intrinsics`` [fx, fy, u0, v0] sees
    while rotating at ``omega`` (eq 27, a multisine, ...), looking at a picture.

    Frame k is ``texture(H(t_k)⁻¹ p)``: the frame-0 image plane is the texture,
    ``margin`` times the image size, centred on the view; outside it the texture is
    mirrored, which is still a static scene, so the view never runs out of picture.
    ``image`` is a ``skimage.data`` name or a grey array; ``noise_std`` adds sensor
    noise in grey levels (of 255). Bilinear warping (OpenCV, 1/32 px sub-pixel
    resolution) is the only approximation; the rotations Q(t_k) come from
    :func:`frame_rotations`, the same integrator as the simulator."""
    cv2 = _cv2()
    k = np.asarray(intrinsics, float)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise CamobsInputError(f"intrinsics must be 4 finite values [fx, fy, u0, v0] with fx, fy > 0, got {k}")
    w, h = (int(s) for s in image_size)
    if w < 32 or h < 32:
        raise CamobsInputError(f"image_size must be at least 32x32 px, got {image_size}")
    if fps <= 0 or duration <= 0:
        raise CamobsInputError(f"fps and duration must be positive, got fps={fps}, duration={duration}")
    if margin < 1.0:
        raise CamobsInputError(f"margin must be >= 1 (texture at least the image size), got {margin}")
    n_frames = int(round(duration * fps)) + 1
    ts = np.arange(n_frames) / fps
    rot = np.asarray(frame_rotations(omega, jnp.asarray(ts)))
    om = np.asarray(jax.vmap(omega)(jnp.asarray(ts)))
    hom = rotation_homography(k, rot)
    if isinstance(image, str):
        canvas = texture(image, (int(round(margin * w)), int(round(margin * h))))
    else:
        canvas = np.asarray(image, np.float32)
        if canvas.ndim != 2:
            raise CamobsInputError(f"image must be a 2-D grey array, got shape {canvas.shape}")
    ch, cw = canvas.shape
    # Frame-0 pixel p sits at canvas pixel p + offset: the view is centred.
    offset = np.array([[1.0, 0.0, -(cw - w) / 2], [0.0, 1.0, -(ch - h) / 2], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(seed)
    frames = np.empty((n_frames, h, w), np.uint8)
    for i in range(n_frames):
        # warpPerspective's matrix maps source (canvas) to destination (frame i).
        img = cv2.warpPerspective(canvas, hom[i] @ offset, (w, h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT_101)
        if noise_std > 0:
            img = img + rng.normal(0.0, noise_std, img.shape).astype(np.float32)
        frames[i] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return SyntheticVideo(frames, ts, om, rot, hom, k, (w, h))


def _detect(cv2, frame, n, quality, min_distance, border, avoid):
    h, w = frame.shape
    mask = np.zeros((h, w), np.uint8)
    mask[border:h - border, border:w - border] = 255
    for p in avoid:  # keep new corners away from live tracks
        cv2.circle(mask, (int(round(p[0])), int(round(p[1]))), int(min_distance), 0, -1)
    pts = cv2.goodFeaturesToTrack(frame, maxCorners=int(n), qualityLevel=quality,
                                  minDistance=min_distance, mask=mask, blockSize=7)
    if pts is None:
        return np.zeros((0, 2), np.float32)
    pts = pts.reshape(-1, 2).astype(np.float32)
    # Sub-pixel corner positions: the track starts where the corner really is.
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    cv2.cornerSubPix(frame, pts.reshape(-1, 1, 2), (5, 5), (-1, -1), crit)
    return pts.reshape(-1, 2)


def track_features(
    frames: np.ndarray,
    *,
    max_corners: int = 60,
    min_tracks: int | None = None,
    quality: float = 0.01,
    min_distance: float = 20.0,
    win_size: int = 21,
    max_level: int = 3,
    fb_threshold: float = 0.3,
    border: int = 16,
) -> np.ndarray:
    """Track corners through ``frames`` (T, H, W) uint8 grey with pyramidal LK.

    Returns pixels (T, N, 2), NaN where a track is not observed. A track ends (NaN
    from then on) when LK reports failure, when tracking back from the new frame
    misses the old position by more than ``fb_threshold`` px (forward-backward
    check), or when it comes within ``border`` px of the image edge. When fewer
    than ``min_tracks`` (default ``max_corners // 2``) remain, new corners (new
    columns, NaN before they start) are detected away from the live ones."""
    cv2 = _cv2()
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[0] < 2:
        raise CamobsInputError(f"frames must have shape (T >= 2, H, W), got {frames.shape}")
    if frames.dtype != np.uint8:
        raise CamobsInputError(f"frames must be uint8 grey images, got dtype {frames.dtype}")
    if max_corners < 4:
        raise CamobsInputError(f"max_corners must be >= 4, got {max_corners}")
    min_tracks = max_corners // 2 if min_tracks is None else int(min_tracks)
    n_frames, h, w = frames.shape
    lk = dict(winSize=(win_size, win_size), maxLevel=max_level,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3))

    columns: list[np.ndarray] = []  # one (T, 2) array per track
    live: list[int] = []  # indices into columns

    def start(frame_idx, pts):
        for p in pts:
            col = np.full((n_frames, 2), np.nan)
            col[frame_idx] = p
            columns.append(col)
            live.append(len(columns) - 1)

    start(0, _detect(cv2, frames[0], max_corners, quality, min_distance, border, []))
    for i in range(n_frames - 1):
        if live:
            p0 = np.stack([columns[j][i] for j in live]).astype(np.float32).reshape(-1, 1, 2)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(frames[i], frames[i + 1], p0, None, **lk)
            pb, st2, _ = cv2.calcOpticalFlowPyrLK(frames[i + 1], frames[i], p1, None, **lk)
            p1, pb, p0 = p1.reshape(-1, 2), pb.reshape(-1, 2), p0.reshape(-1, 2)
            fb = np.linalg.norm(pb - p0, axis=1)
            inside = ((p1[:, 0] >= border) & (p1[:, 0] <= w - 1 - border)
                      & (p1[:, 1] >= border) & (p1[:, 1] <= h - 1 - border))
            ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < fb_threshold) & inside
            ok &= np.all(np.isfinite(p1), axis=1)
            keep = []
            for j, good, p in zip(live, ok, p1):
                if good:
                    columns[j][i + 1] = p
                    keep.append(j)
            live[:] = keep
        if len(live) < min_tracks:
            avoid = [columns[j][i + 1] for j in live]
            start(i + 1, _detect(cv2, frames[i + 1], max_corners - len(live), quality,
                                 min_distance, border, avoid))
    if not columns:
        raise CamobsInputError("no trackable corners found in the first frame")
    return np.stack(columns, axis=1)


def tracks_from_video(video: SyntheticVideo, pixels: np.ndarray, *, with_omega_z: bool = True) -> Recording:
    """The tracks of ``camobs-jax estimate`` (a :class:`Recording`, validated by
    ``recording_from_arrays``) from tracked ``pixels`` (T, N, 2, NaN where missing) and
    the video's gyro: (ωx, ωy, ωz) as a 3-axis gyro reads them, or (ωx, ωy) with
    ``with_omega_z=False``. Save with ``save_tracks(path, tracks)``."""
    omega = video.omega if with_omega_z else video.omega[:, :2]
    return recording_from_arrays(video.ts, omega, pixels, video.image_size)
