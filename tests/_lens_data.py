"""Tracks seen through a distorting lens with a rolling shutter, made independently
of the fit's model: the rotation integrated on a 10 kHz grid (RK4 on the
quaternion), each observation's exposure time solved by fixed-point iteration from
its own projected row (t = t_k + δ + ρ v(t)/H), the pixel from
:class:`camobs_jax._camera.CameraModel.project` (itself tested against OpenCV)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from camobs_jax._camera import KannalaBrandt
from camobs_jax._motion import MultisineAngularVelocity
from camobs_jax._recording import Recording, recording_from_arrays
from camobs_jax._simulate import frame_rotations

HERO9_KB4 = (0.350, 0.031, 0.298, -0.159)
SIZE = (1280, 720)
# The HERO9 Black Linear profile's fx = 2533 px at 5312 px wide, scaled to 1280.
K = np.array([2533.0 * 1280 / 5312, 2533.0 * 1280 / 5312 * 0.995, 646.0, 357.0])
READOUT = 0.020
OFFSET = 0.015
BIAS = np.array([0.006, -0.004, 0.003])
FPS = 30.0
GYRO_RATE = 200.0


class LensClip(NamedTuple):
    rec: Recording
    gyro_t: np.ndarray
    gyro: np.ndarray
    camera: KannalaBrandt
    readout: float
    offset: float
    bias: np.ndarray


def motion(scale: float = 1.0) -> MultisineAngularVelocity:
    """A 3-axis turn of about ±25° in tilt and pan, ±10° in roll, up to ~1 rad/s."""
    amp = scale * jnp.array([[0.6, 0.25], [0.7, 0.2], [0.3, 0.1]])
    freq = jnp.array([[0.23, 0.61], [0.19, 0.53], [0.31, 0.71]])
    phase = jnp.array([[0.0, 1.0], [0.5, 2.0], [1.0, 0.3]])
    return MultisineAngularVelocity(amp, freq, phase)


def _grid_rotations(omega, t0: float, t1: float, dt: float = 1e-4):
    grid = np.arange(t0, t1 + dt, dt)
    return grid, np.asarray(frame_rotations(omega, jnp.asarray(grid), substeps=2))


def _rot_at(grid, rots, t):
    """Q(t) by linear interpolation of the grid's rotation matrices, re-orthonormalised
    (the grid is 0.1 ms: the interpolation error is ~1e-10 rad)."""
    i = np.clip(np.searchsorted(grid, t) - 1, 0, len(grid) - 2)
    w = ((t - grid[i]) / (grid[i + 1] - grid[i]))[..., None, None]
    q = (1 - w) * rots[i] + w * rots[i + 1]
    u, _, vt = np.linalg.svd(q)
    return u @ vt


def lens_clip(*, duration: float = 4.0, n_points: int = 160, pixel_std: float = 0.3, gyro_std: float = 0.0,
              readout: float = READOUT, offset: float = OFFSET, bias=BIAS, dist=HERO9_KB4, k=K, seed: int = 0,
              scale: float = 1.0, margin: float = 4.0, region: float = 1.0) -> LensClip:
    """``region``: the points start in the central ``region`` share of the image (1: all
    of it); ``scale`` scales the motion's rates."""
    rng = np.random.default_rng(seed)
    cam = KannalaBrandt(k, dist)
    omega = motion(scale)
    grid, rots = _grid_rotations(omega, -0.3, duration + 0.3)
    ts = np.arange(int(round(duration * FPS)) + 1) / FPS
    # Directions: spread over what the camera sees during the clip.
    seen = []
    while sum(len(s) for s in seen) < n_points:
        t = rng.uniform(0, duration, 4 * n_points)
        half = 0.5 * region * np.asarray(SIZE, float)
        px = rng.uniform(0.5 * np.asarray(SIZE) - half, 0.5 * np.asarray(SIZE) + half, (4 * n_points, 2))
        ray = np.asarray(cam.unproject(px))
        q = _rot_at(grid, rots, t + offset)
        seen.append(np.einsum("nji,nj->ni", q, ray))   # world direction Qᵀ m
    d = np.concatenate(seen)[:n_points]
    pixels = np.full((len(ts), n_points, 2), np.nan)
    for kf, tk in enumerate(ts):
        t = np.full(n_points, tk + offset)
        for _ in range(6):   # exposure time of the row each point lands on
            m = np.einsum("nij,nj->ni", _rot_at(grid, rots, t), d)
            p = np.asarray(cam.project(jnp.asarray(m)))
            t = tk + offset + readout * np.clip(p[:, 1], 0, SIZE[1]) / SIZE[1]
        m = np.einsum("nij,nj->ni", _rot_at(grid, rots, t), d)
        p = np.asarray(cam.project(jnp.asarray(m)))
        theta = np.arctan2(np.linalg.norm(m[:, :2], axis=1), m[:, 2])
        inside = (theta < 1.2) & np.all((p >= margin) & (p <= np.array(SIZE) - margin), axis=1)
        pixels[kf, inside] = p[inside] + pixel_std * rng.standard_normal((inside.sum(), 2))
    gt = np.arange(-0.2, duration + 0.2, 1 / GYRO_RATE)
    g = np.asarray(jax.vmap(omega)(jnp.asarray(gt))) + np.asarray(bias)
    g = g + gyro_std * rng.standard_normal(g.shape)
    om = np.asarray(jax.vmap(omega)(jnp.asarray(ts))) + np.asarray(bias)
    rec = recording_from_arrays(ts, om, pixels, SIZE, gyro_t=gt, gyro=g)
    return LensClip(rec, gt, g, cam, readout, offset, np.asarray(bias))

