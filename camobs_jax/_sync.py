"""Coarse camera-gyro synchronisation: the clock offset at which the gyro's rotation
rate best matches the image motion the tracks show, before the batch fit refines it.

The image speed of frame interval k is the median over the tracks seen in both
frames of |p_{k+1} - p_k| / (t_{k+1} - t_k) (px/s); the gyro's is the norm of its
mean rate vector over the interval shifted by the offset δ (the norm: the gyro's
axes need not be the camera's; the mean: the image moves by the integrated rate,
and vibration averages out). Over a 1 ms grid of δ in ±``max_lag`` the Pearson correlation of the two
series is computed (the unknown focal length only scales one of them), the best δ
refined to 0.01 ms by a parabola through the grid's peak, as Gyroflow's optical-flow
sync does. ``width`` is the half-width (s) of the set of offsets whose correlation
is within 0.01 of the peak: how sharp the optimum is. The convention is the batch
fit's: frames exposed at t + δ on the gyro clock."""

from __future__ import annotations

import dataclasses

import numpy as np

from ._errors import CamobsInputError
from ._recording import Recording


@dataclasses.dataclass(frozen=True)
class SyncResult:
    """``offset`` δ (s), ``correlation`` at it, ``width`` (s, see the module
    docstring), ``second`` the correlation of the best offset more than 5 widths (and
    at least 50 ms) away, and the ``lags`` (s) and ``curve`` searched."""

    offset: float
    correlation: float
    width: float
    second: float
    lags: np.ndarray
    curve: np.ndarray

    def to_dict(self) -> dict:
        return {"offset": self.offset, "correlation": self.correlation, "width": self.width,
                "second_best_correlation": self.second, "grid_s": float(self.lags[1] - self.lags[0]),
                "range_s": [float(self.lags[0]), float(self.lags[-1])]}


def image_speed(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint times (T-1,) and the median image speed (px/s) of each frame interval
    (NaN where no track is seen in both frames)."""
    px, mask, ts = np.asarray(rec.pixels), np.asarray(rec.mask), np.asarray(rec.ts)
    both = mask[1:] & mask[:-1]
    step = np.linalg.norm(px[1:] - px[:-1], axis=-1) / np.diff(ts)[:, None]
    speed = np.array([np.median(s[b]) if b.any() else np.nan for s, b in zip(step, both)])
    return 0.5 * (ts[1:] + ts[:-1]), speed


def mean_rate_norm(rec: Recording, a, b) -> np.ndarray:
    """|mean gyro rate vector over [a, b]| (rad/s; ``a``, ``b`` arrays of times on the
    gyro clock): the image moves by the rate integrated over a frame interval, and
    the mean also averages out vibration."""
    gt, g = np.asarray(rec.gyro_t, float), np.asarray(rec.gyro, float)
    integral = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(gt)[:, None], axis=0)])
    a, b = np.asarray(a, float), np.asarray(b, float)
    ia = np.stack([np.interp(a, gt, integral[:, j]) for j in range(3)], axis=-1)
    ib = np.stack([np.interp(b, gt, integral[:, j]) for j in range(3)], axis=-1)
    return np.linalg.norm(ib - ia, axis=-1) / (b - a)


def coarse_offset(rec: Recording, *, max_lag: float = 1.0, grid: float = 1e-3) -> SyncResult:
    """The coarse offset of ``rec``'s raw gyro stream against its tracks (module
    docstring). Raises :class:`CamobsInputError` without a raw stream or image motion."""
    if rec.gyro_t is None:
        raise CamobsInputError("the coarse sync needs the raw gyro stream (gyro_t, gyro)")
    tm, speed = image_speed(rec)
    ok = np.isfinite(speed)
    if ok.sum() < 10 or np.std(speed[ok]) == 0:
        raise CamobsInputError("the coarse sync needs image motion in at least 10 frame intervals")
    gt = np.asarray(rec.gyro_t, float)
    ts = np.asarray(rec.ts, float)
    t0, t1 = ts[:-1][ok], ts[1:][ok]
    lags = np.arange(-max_lag, max_lag + 0.5 * grid, grid)
    a, b = t0[None, :] + lags[:, None], t1[None, :] + lags[:, None]
    inside = (a >= gt[0]) & (b <= gt[-1])
    s = mean_rate_norm(rec, a, b)
    y = speed[ok][None, :]
    curve = np.full(len(lags), np.nan)
    for i in range(len(lags)):   # Pearson over the intervals the log covers at this lag
        m = inside[i]
        if m.sum() >= 10:
            a, b = s[i, m] - s[i, m].mean(), y[0, m] - y[0, m].mean()
            den = np.sqrt((a * a).sum() * (b * b).sum())
            curve[i] = (a * b).sum() / den if den > 0 else np.nan
    if not np.any(np.isfinite(curve)):
        raise CamobsInputError("the coarse sync found no offset at which the gyro log covers the frames")
    i = int(np.nanargmax(curve))
    off = lags[i]
    if 0 < i < len(lags) - 1 and np.all(np.isfinite(curve[i - 1 : i + 2])):
        c0, c1, c2 = curve[i - 1 : i + 2]
        den = c0 - 2 * c1 + c2
        if den < 0:
            off = lags[i] + 0.5 * grid * (c0 - c2) / den
    off = round(float(off), 5)   # 0.01 ms
    peak = float(curve[i])
    near = np.nonzero(np.isfinite(curve) & (curve >= peak - 0.01))[0]
    # The connected run of near-peak lags around the peak.
    lo = hi = i
    near_set = set(near.tolist())
    while lo - 1 in near_set:
        lo -= 1
    while hi + 1 in near_set:
        hi += 1
    width = 0.5 * (lags[hi] - lags[lo]) + 0.5 * grid
    far = np.abs(lags - lags[i]) > max(5 * width, 0.05)
    second = float(np.nanmax(np.where(far, curve, np.nan))) if np.any(far & np.isfinite(curve)) else float("nan")
    return SyncResult(off, peak, float(width), second, lags, curve)
