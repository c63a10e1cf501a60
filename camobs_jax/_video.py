"""Synthetic rotating-camera video, the demo clip, and the feature tracker (OpenCV).

A camera that only rotates maps every image to the next by the homography of the
pure rotation: with camera-frame points m(t) = Q(t) m0 (eq 2 with v = 0, the
convention of :func:`frame_rotations`) and p ~ A m (eq 6),

    p(t) ~ A Q(t) A⁻¹ p(0),

whatever the depth of the scene. So a video of a static scene seen by a pan-tilt
camera is one texture, warped frame by frame with H(t) = A Q(t) A⁻¹; the texture
is a picture shipped with scikit-image, enlarged so that the view stays on it.

- :func:`synthesize_video` renders such a video in memory (:class:`SyntheticVideo`).
- :func:`render_demo` renders one to disk, a video file or a folder of PNGs, with a
  small textured object that moves on its own (:class:`MovingObject`: tracks on it
  are outliers of the static-scene model) and writes the gyro log a real recording
  would have: its own rate, white noise, a constant bias and a clock offset. It
  returns the ground truth (:class:`DemoTruth`).
- :class:`LKTracker` is the one feature tracker of the toolkit, fed one frame at a
  time (the file front end, ``camobs_jax._tracking.track_video``, streams a video
  through it): Shi-Tomasi corners (``cv2.goodFeaturesToTrack``, sub-pixel refined)
  followed frame to frame by ``cv2.calcOpticalFlowPyrLK`` with a forward-backward
  check; a track that fails is ended (NaN from then on), tracks that run onto one
  another are merged, and new corners are detected, away from the live tracks, when
  too few remain, so tracks start late and end early like real tracker output.
  :func:`track_features` runs it over frames held in memory.

OpenCV and scikit-image are optional dependencies (``pip install camobs-jax[video]``),
imported only when used.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from ._camera import CameraModel, Pinhole
from ._errors import CamobsInputError
from ._motion import AbstractAngularVelocity
from ._recording import Recording, recording_from_arrays
from ._simulate import frame_rotations

INSTALL_HINT = "pip install camobs-jax[video]"


def _cv2():
    try:
        import cv2
    except ImportError as err:
        raise ImportError(f"video reading, synthesis and tracking need OpenCV: {INSTALL_HINT}") from err
    return cv2


def rotation_homography(k: Float[ArrayLike, "4"], rotation: Float[ArrayLike, "*batch 3 3"]) -> np.ndarray:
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


def _true_pixels(homographies: np.ndarray, pixels: np.ndarray, frame) -> np.ndarray:
    """Where the static scene points seen at ``pixels`` (N, 2) in ``frame`` (a scalar,
    or one frame index per point) lie in every frame: (T, N, 2)."""
    pixels = np.asarray(pixels, float)
    frame = np.broadcast_to(np.asarray(frame), pixels.shape[:1])
    # H(t) H(t_s)⁻¹ takes frame t_s to frame t.
    back = np.linalg.inv(homographies[frame])  # (N, 3, 3)
    p0 = apply_homography(back, pixels[:, None, :])[:, 0]  # pixels in frame 0
    return apply_homography(homographies, np.broadcast_to(p0, (len(homographies),) + p0.shape))


# The test video's pictures; the demo (render_demo) uses another one, DEMO_IMAGE.
MOSAIC = ("astronaut", "coffee", "camera", "rocket")
DEMO_IMAGE = "chelsea"
DEMO_OBJECT_IMAGE = "gravel"


def _skimage_grey(name: str) -> np.ndarray:
    cv2 = _cv2()
    try:
        import skimage.data
    except ImportError as err:  # pragma: no cover
        raise ImportError(f"the built-in textures need scikit-image: {INSTALL_HINT}") from err
    if not hasattr(skimage.data, name):
        raise CamobsInputError(f"skimage.data has no image named {name!r}")
    img = np.asarray(getattr(skimage.data, name)())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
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


# ---------------------------------------------------------------------------------
# Rendering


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
        return _true_pixels(self.homographies, pixels, frame)


@dataclasses.dataclass(frozen=True)
class MovingObject:
    """A flat textured square of ``size`` px that moves in the image on its own.

    Its pose at time t (s): centre c(t) = ``centre`` + ``amplitude`` · sin(2π
    ``frequency`` t + ``phase``) per image axis (px), rotated by φ(t) = ``angle`` +
    ``spin`` · t (rad) about its centre. Its texture is the middle of
    ``skimage.data.<image>``, scaled to grey level ``mean`` ± ``contrast`` (std). It moves in image
    coordinates, independently of the camera, so a track on it breaks the
    static-scene model (an outlier track)."""

    size: int = 80
    centre: tuple[float, float] = (420.0, 260.0)
    amplitude: tuple[float, float] = (110.0, 60.0)
    frequency: tuple[float, float] = (0.23, 0.31)
    phase: tuple[float, float] = (0.0, 1.0)
    angle: float = 0.0
    spin: float = 0.5
    image: str = DEMO_OBJECT_IMAGE
    mean: float = 120.0
    contrast: float = 35.0

    def affine(self, t: float) -> np.ndarray:
        """(2, 3) map from patch pixel coordinates (0..size-1) to image pixels at t."""
        c = np.asarray(self.centre) + np.asarray(self.amplitude) * np.sin(
            2 * np.pi * np.asarray(self.frequency) * t + np.asarray(self.phase))
        phi = self.angle + self.spin * t
        r = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        mid = np.full(2, (self.size - 1) / 2)
        return np.concatenate([r, (c - r @ mid)[:, None]], axis=1)

    def patch(self) -> np.ndarray:
        cv2 = _cv2()
        img = _skimage_grey(self.image)
        h, w = img.shape
        side = min(h, w) // 2
        crop = img[(h - side) // 2:(h - side) // 2 + side, (w - side) // 2:(w - side) // 2 + side]
        crop = cv2.resize(crop, (self.size, self.size), interpolation=cv2.INTER_AREA)
        crop = (crop - crop.mean()) / max(float(crop.std()), 1e-6)
        return np.clip(self.mean + self.contrast * crop, 0, 255).astype(np.float32)


def _check_render_args(intrinsics, image_size, fps, duration, margin):
    k = np.asarray(intrinsics, float)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise CamobsInputError(f"intrinsics must be 4 finite values [fx, fy, u0, v0] with fx, fy > 0, got {k}")
    w, h = (int(s) for s in image_size)
    if w < 32 or h < 32:
        raise CamobsInputError(f"image_size must be at least 32x32 px, got {image_size}")
    if not (np.isfinite(fps) and fps > 0 and np.isfinite(duration) and duration > 0):
        raise CamobsInputError(f"fps and duration must be positive, got fps={fps}, duration={duration}")
    if margin < 1.0:
        raise CamobsInputError(f"margin must be >= 1 (texture at least the image size), got {margin}")
    return k, (w, h)


def _camera_motion(k, omega, fps, duration):
    n_frames = int(round(duration * fps)) + 1
    ts = np.arange(n_frames) / fps
    rot = np.asarray(frame_rotations(omega, jnp.asarray(ts)))
    om = np.asarray(jax.vmap(omega)(jnp.asarray(ts)))
    return ts, om, rot, rotation_homography(k, rot)


def _render_frames(image, image_size, margin, homographies, *, noise_std=0.0, seed=0,
                   obj: MovingObject | None = None, ts=None) -> Iterator[np.ndarray]:
    """Yield the uint8 frames, one at a time (so that a long clip is never held whole)."""
    cv2 = _cv2()
    w, h = image_size
    canvas = _canvas(image, image_size, margin)
    ch, cw = canvas.shape
    # Frame-0 pixel p sits at canvas pixel p + offset: the view is centred.
    offset = np.array([[1.0, 0.0, -(cw - w) / 2], [0.0, 1.0, -(ch - h) / 2], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(seed)
    if obj is not None:
        patch = obj.patch()
        ones = np.ones_like(patch)
    for i, hom in enumerate(homographies):
        # warpPerspective's matrix maps source (canvas) to destination (frame i).
        img = cv2.warpPerspective(canvas, hom @ offset, (w, h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT_101)
        if obj is not None:
            m = obj.affine(float(ts[i]))
            alpha = cv2.warpAffine(ones, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=0)
            fg = cv2.warpAffine(patch, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            img = img * (1 - alpha) + fg * alpha
        if noise_std > 0:
            img = img + rng.normal(0.0, noise_std, img.shape).astype(np.float32)
        yield np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _canvas(image, image_size, margin):
    w, h = image_size
    if isinstance(image, str):
        return texture(image, (int(round(margin * w)), int(round(margin * h))))
    canvas = np.asarray(image, np.float32)
    if canvas.ndim != 2:
        raise CamobsInputError(f"image must be a 2-D grey array, got shape {canvas.shape}")
    return canvas


def _render_lens_frames(image, image_size, margin, k, camera: CameraModel, omega, ts, readout: float, *,
                        noise_std=0.0, seed=0) -> Iterator[np.ndarray]:
    """Frames seen through ``camera`` (a lens) with a rolling shutter: output pixel
    (u, v) of frame k shows the picture along the ray ``camera.unproject((u, v))``
    turned back to the frame-0 camera by Q(t_k + ``readout``·v/H) (rows exposed top
    to bottom), the picture being the frame-0 pinhole image plane of intrinsics
    ``k`` (as :func:`_render_frames`). Per-pixel ``cv2.remap`` (bilinear)."""
    cv2 = _cv2()
    w, h = image_size
    canvas = _canvas(image, image_size, margin)
    ch, cw = canvas.shape
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.asarray(camera.unproject(jnp.asarray(np.stack([uu, vv], axis=-1))))   # (H, W, 3)
    row_t = (np.asarray(ts)[:, None] + readout * np.arange(h)[None, :] / h).reshape(-1)
    if readout > 0:
        rot = np.asarray(frame_rotations(omega, jnp.asarray(np.concatenate([[0.0], row_t]))))[1:]
    else:
        rot = np.repeat(np.asarray(frame_rotations(omega, jnp.asarray(ts))), h, axis=0)
    rot = rot.reshape(len(ts), h, 3, 3)
    rng = np.random.default_rng(seed)
    for i in range(len(ts)):
        d = np.einsum("vji,vuj->vui", rot[i], rays)   # Q(t)ᵀ m: the frame-0 direction
        z = d[..., 2]
        ok = z > 1e-6
        zs = np.where(ok, z, 1.0)
        mx = np.where(ok, k[0] * d[..., 0] / zs + k[2] + (cw - w) / 2, -1e6).astype(np.float32)
        my = np.where(ok, k[1] * d[..., 1] / zs + k[3] + (ch - h) / 2, -1e6).astype(np.float32)
        img = cv2.remap(canvas, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        if noise_std > 0:
            img = img + rng.normal(0.0, noise_std, img.shape).astype(np.float32)
        yield np.clip(np.rint(img), 0, 255).astype(np.uint8)


def synthesize_video(
    intrinsics: Float[ArrayLike, "4"],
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
    k, (w, h) = _check_render_args(intrinsics, image_size, fps, duration, margin)
    ts, om, rot, hom = _camera_motion(k, omega, fps, duration)
    frames = np.stack(list(_render_frames(image, (w, h), margin, hom, noise_std=noise_std, seed=seed)))
    return SyntheticVideo(frames, ts, om, rot, hom, k, (w, h))


VIDEO_SUFFIXES = (".avi", ".mkv", ".mp4", ".mov")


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


@dataclasses.dataclass(frozen=True)
class DemoTruth:
    """What :func:`render_demo` wrote and the truth behind it.

    ``video_path``, ``gyro_path``; ``intrinsics`` [fx, fy, u0, v0]; ``image_size``
    (W, H); ``fps``; ``ts`` (T,) frame times on the camera clock (s, from 0);
    ``omega`` (T, 3) the true rates at the frame times (rad/s, camera frame);
    ``rotations``, ``homographies`` (T, 3, 3); ``gyro_t`` (G,) the gyro stamps as
    written (gyro clock); ``gyro_true`` (G, 3) the true rate at each sample, i.e. the
    written value less bias and noise; ``gyro_bias`` (3,); ``gyro_noise_std``;
    ``clock_offset`` = gyro stamp - camera time of the same instant (s), so the
    sample stamped s was taken at camera time s - clock_offset; ``moving_object``
    (None without one) and ``object_affine`` (T, 2, 3), its patch-to-image map in
    each frame."""

    video_path: str
    gyro_path: str
    intrinsics: np.ndarray
    image_size: tuple[int, int]
    fps: float
    ts: np.ndarray
    omega: np.ndarray
    rotations: np.ndarray
    homographies: np.ndarray
    gyro_t: np.ndarray
    gyro_true: np.ndarray
    gyro_bias: np.ndarray
    gyro_noise_std: float
    clock_offset: float
    moving_object: MovingObject | None
    object_affine: np.ndarray | None

    def true_pixels(self, pixels: np.ndarray, frame: int | np.ndarray = 0) -> np.ndarray:
        """Static-scene motion of the points seen at ``pixels`` (N, 2) in ``frame``: (T, N, 2)."""
        return _true_pixels(self.homographies, pixels, frame)

    def object_pixels(self, pixels: np.ndarray, frame: int | np.ndarray = 0) -> np.ndarray:
        """The moving object's motion of the points seen at ``pixels`` (N, 2) in
        ``frame``, as if they were on the object: (T, N, 2)."""
        if self.object_affine is None:
            raise ValueError("this demo has no moving object")
        pixels = np.asarray(pixels, float)
        frame = np.broadcast_to(np.asarray(frame), pixels.shape[:1])
        q = _patch_coords(self.object_affine[frame], pixels[:, None, :])[:, 0]  # (N, 2)
        return np.einsum("tij,nj->tni", self.object_affine[..., :2], q) + self.object_affine[:, None, :, 2]

    def on_object(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(T, N) true where a position of ``pixels`` (T, N, 2, NaN = missing) lies on
        the moving object (its square grown by ``margin`` px) in that frame."""
        pixels = np.asarray(pixels, float)
        if self.object_affine is None:
            return np.zeros(pixels.shape[:2], bool)
        q = _patch_coords(self.object_affine, pixels)
        lo, hi = -0.5 - margin, self.moving_object.size - 0.5 + margin
        return np.all((q >= lo) & (q <= hi), axis=-1)


def _patch_coords(affine: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Invert (..., 2, 3) patch-to-image maps on (..., N, 2) pixels."""
    r_inv = np.linalg.inv(affine[..., :2])
    return np.einsum("...ij,...nj->...ni", r_inv, pixels - affine[..., None, :, 2])


def render_demo(
    path,
    intrinsics: Float[ArrayLike, "4"],
    omega: AbstractAngularVelocity,
    *,
    gyro_path=None,
    image_size: tuple[int, int] = (640, 480),
    fps: float = 30.0,
    duration: float = 4.0,
    image: np.ndarray | str = DEMO_IMAGE,
    margin: float = 1.6,
    noise_std: float = 1.0,
    moving_object: MovingObject | bool = True,
    gyro_rate: float = 200.0,
    gyro_noise_std: float = 0.002,
    gyro_bias: tuple[float, float, float] = (0.010, -0.008, 0.006),
    clock_offset: float = 0.015,
    gyro_margin: float = 0.25,
    codec: str = "FFV1",
    seed: int = 0,
    camera: CameraModel | None = None,
    readout: float = 0.0,
) -> DemoTruth:
    """Render the demo recording to disk: a rotating-camera video (``path``, a video
    file or an image folder, see :func:`write_frames`) and its gyro log.

    The video is :func:`synthesize_video`'s warp A Q(t) A⁻¹ of ``skimage.data.<image>``
    (default the cat photograph ``chelsea``, not one of the test video's ``MOSAIC``)
    with sensor noise ``noise_std`` (grey levels), plus, with ``moving_object`` (True:
    the default :class:`MovingObject`), a textured square that moves on its own.
    Frames are rendered and written one at a time.

    The gyro CSV (``gyro_path``, default ``path`` with ``_gyro.csv`` in place of its
    suffix; header ``t,omega_x,omega_y,omega_z``) is sampled at ``gyro_rate`` Hz on
    the gyro's own clock, stamped s = τ + ``clock_offset`` for a sample taken at
    camera time τ, and reads ω(τ) + ``gyro_bias`` + white Gaussian noise of std
    ``gyro_noise_std`` (rad/s, each axis, each sample). It covers the video with
    ``gyro_margin`` s to spare at both ends.

    ``camera`` (a :class:`~camobs_jax._camera.CameraModel` with distortion, its
    intrinsics those of ``intrinsics``) and ``readout`` (s, a rolling shutter: row v
    of frame k exposed at t_k + readout·v/H, the frame time its top row's) render
    through a lens and a shutter (:func:`_render_lens_frames`); a moving object is not
    drawn then. ``homographies`` stay the pinhole ones."""
    from ._tracking import write_gyro_csv

    k, (w, h) = _check_render_args(intrinsics, image_size, fps, duration, margin)
    if not (gyro_rate > 0 and gyro_noise_std >= 0 and gyro_margin >= 0):
        raise CamobsInputError("gyro_rate must be > 0, gyro_noise_std and gyro_margin >= 0")
    bias = np.asarray(gyro_bias, float).reshape(3)
    path = os.fspath(path)
    if gyro_path is None:
        gyro_path = (os.path.splitext(path)[0] if os.path.splitext(path)[1] else path.rstrip("/\\")) + "_gyro.csv"
    gyro_path = os.fspath(gyro_path)
    obj = MovingObject() if moving_object is True else (moving_object or None)

    ts, om, rot, hom = _camera_motion(k, omega, fps, duration)
    rng = np.random.default_rng(seed)
    if camera is not None or readout > 0:
        if not (np.isfinite(readout) and 0 <= readout <= 1.0 / fps):
            raise CamobsInputError(f"readout must be in [0, 1/fps] s, got {readout}")
        obj = None
        cam = camera if camera is not None else Pinhole(k)
        frames = _render_lens_frames(image, (w, h), margin, k, cam, omega, ts, float(readout),
                                     noise_std=noise_std, seed=int(rng.integers(2**31)))
    else:
        frames = _render_frames(image, (w, h), margin, hom, noise_std=noise_std, seed=int(rng.integers(2**31)),
                                obj=obj, ts=ts)
    write_frames(path, frames, fps, codec=codec)

    n_gyro = int(np.ceil((ts[-1] + 2 * gyro_margin) * gyro_rate)) + 1
    stamps = clock_offset - gyro_margin + np.arange(n_gyro) / gyro_rate
    true = np.asarray(jax.vmap(omega)(jnp.asarray(stamps - clock_offset)))
    measured = true + bias + rng.normal(0.0, gyro_noise_std, true.shape)
    write_gyro_csv(gyro_path, stamps, measured)
    affine = None if obj is None else np.stack([obj.affine(float(t)) for t in ts])
    return DemoTruth(path, gyro_path, k, (w, h), float(fps), ts, om, rot, hom, stamps, true, bias,
                     float(gyro_noise_std), float(clock_offset), obj, affine)


# ---------------------------------------------------------------------------------
# Tracking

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


def tracks_from_video(video: SyntheticVideo, pixels: np.ndarray, *, with_omega_z: bool = True) -> Recording:
    """The tracks of ``camobs-jax estimate`` (a :class:`Recording`, validated by
    ``recording_from_arrays``) from tracked ``pixels`` (T, N, 2, NaN where missing) and
    the video's gyro: (ωx, ωy, ωz) as a 3-axis gyro reads them, or (ωx, ωy) with
    ``with_omega_z=False``. Save with ``save_tracks(path, tracks)``."""
    omega = video.omega if with_omega_z else video.omega[:, :2]
    return recording_from_arrays(video.ts, omega, pixels, video.image_size)
