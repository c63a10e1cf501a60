"""The demo recording: a rendered rotating-camera video on disk, with a small textured
object that moves on its own (tracks on it are outliers of the static-scene model),
and the gyro log a real recording would have: its own rate, white noise, a constant
bias and a clock offset. :func:`render_demo` writes both and returns the ground
truth (:class:`DemoTruth`)."""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .._camera import CameraModel, Pinhole
from .._errors import CamobsInputError
from .._gyro_log import write_gyro_csv
from .._motion import AbstractAngularVelocity
from ._files import write_frames
from ._homography import _true_pixels
from ._render import MovingObject, _camera_motion, _check_render_args, _render_frames, _render_lens_frames
from ._texture import DEMO_IMAGE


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
