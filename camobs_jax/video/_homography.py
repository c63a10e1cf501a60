"""The image motion of a camera that only rotates: with camera-frame points
m(t) = Q(t) m0 (eq 2 with v = 0, the convention of
:func:`camobs_jax._simulate.frame_rotations`) and p ~ A m (eq 6),

    p(t) ~ A Q(t) A⁻¹ p(0),

whatever the depth of the scene: one homography per frame."""

from __future__ import annotations

import numpy as np
from jaxtyping import ArrayLike, Float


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
