"""Rendering a rotating camera's video of a static scene.

A camera that only rotates maps every image to the next by the homography of the
pure rotation, H(t) = A Q(t) A⁻¹ (:mod:`._homography`), whatever the depth of the
scene. So a video of a static scene seen by a pan-tilt camera is one texture
(:mod:`._texture`), warped frame by frame; the texture is enlarged so that the view
stays on it. :func:`synthesize_video` renders such a video in memory
(:class:`SyntheticVideo`); through a lens with a rolling shutter the frames are
remapped per pixel instead (:func:`_render_lens_frames`). A :class:`MovingObject`
moves on its own over the scene: tracks on it are outliers of the static-scene
model."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .._camera import CameraModel
from .._errors import CamobsInputError
from .._motion import AbstractAngularVelocity
from .._recording import Recording, recording_from_arrays
from .._simulate import frame_rotations
from ._homography import _true_pixels, rotation_homography
from ._opencv import _cv2
from ._texture import DEMO_OBJECT_IMAGE, _skimage_grey, texture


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


def tracks_from_video(video: SyntheticVideo, pixels: np.ndarray, *, with_omega_z: bool = True) -> Recording:
    """The tracks of ``camobs-jax estimate`` (a :class:`Recording`, validated by
    ``recording_from_arrays``) from tracked ``pixels`` (T, N, 2, NaN where missing) and
    the video's gyro: (ωx, ωy, ωz) as a 3-axis gyro reads them, or (ωx, ωy) with
    ``with_omega_z=False``. Save with ``save_tracks(path, tracks)``."""
    omega = video.omega if with_omega_z else video.omega[:, :2]
    return recording_from_arrays(video.ts, omega, pixels, video.image_size)
