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
    at least 50 ms) away, the ``lags`` (s) and ``curve`` searched, and ``focal`` the
    image speed per gyro rate at the offset (px/rad, a least-squares slope through 0):
    a focal length's scale, robust to drift, to start a fit from."""

    offset: float
    correlation: float
    width: float
    second: float
    lags: np.ndarray
    curve: np.ndarray
    focal: float = float("nan")

    def to_dict(self) -> dict:
        return {"offset": self.offset, "correlation": self.correlation, "width": self.width,
                "second_best_correlation": self.second, "focal_px_per_rad": self.focal,
                "grid_s": float(self.lags[1] - self.lags[0]),
                "range_s": [float(self.lags[0]), float(self.lags[-1])]}


def image_speed(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint times (T-1,) and the median image speed (px/s) of each frame interval
    (NaN where no track is seen in both frames)."""
    px, mask, ts = np.asarray(rec.pixels), np.asarray(rec.mask), np.asarray(rec.ts)
    both = mask[1:] & mask[:-1]
    step = np.linalg.norm(px[1:] - px[:-1], axis=-1) / np.diff(ts)[:, None]
    speed = np.array([np.median(s[b]) if b.any() else np.nan for s, b in zip(step, both)])
    return 0.5 * (ts[1:] + ts[:-1]), speed


def mean_rate_vector(rec: Recording, a, b) -> np.ndarray:
    """The mean gyro rate vector over [a, b] (rad/s, ``a``, ``b`` arrays of times on
    the gyro clock; shape ``a.shape + (3,)``): the image moves by the rate integrated
    over a frame interval, and the mean also averages out vibration."""
    gt, g = np.asarray(rec.gyro_t, float), np.asarray(rec.gyro, float)
    integral = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(gt)[:, None], axis=0)])
    a, b = np.asarray(a, float), np.asarray(b, float)
    ia = np.stack([np.interp(a, gt, integral[:, j]) for j in range(3)], axis=-1)
    ib = np.stack([np.interp(b, gt, integral[:, j]) for j in range(3)], axis=-1)
    return (ib - ia) / (b - a)[..., None]


def mean_rate_norm(rec: Recording, a, b) -> np.ndarray:
    """|mean gyro rate vector over [a, b]| (rad/s; :func:`mean_rate_vector`)."""
    return np.linalg.norm(mean_rate_vector(rec, a, b), axis=-1)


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
    rate = mean_rate_norm(rec, t0 + off, t1 + off)
    focal = float(np.sum(speed[ok] * rate) / np.sum(rate**2)) if np.sum(rate**2) > 0 else float("nan")
    return SyncResult(off, peak, float(width), second, lags, curve, focal)


def flow_rotations(rec: Recording, k=None) -> np.ndarray:
    """The camera's rotation over each frame interval that the tracks' motion shows
    (T-1, 3) rad: Δp ≈ J_ω(A, p̄) θ, the rotational columns of eq 9's image Jacobian
    at the interval's midpoint pixels, solved by least squares over the tracks seen
    in both frames, trimmed twice at 3 robust std (moving objects). ``k`` a guess of
    [fx, fy, u0, v0] (default: focal half the width, the image centre): a wrong focal
    length scales θx, θy, which the uses below (correlations, signs) do not see.
    NaN where fewer than 4 tracks are seen in both frames."""
    import jax
    import jax.numpy as jnp

    from ._kinematics import image_jacobian

    w, h = rec.image_size
    k = np.array([w / 2, w / 2, w / 2, h / 2], float) if k is None else np.asarray(k, float)
    px, mask = np.asarray(rec.pixels, float), np.asarray(rec.mask)
    both = mask[1:] & mask[:-1]
    mid = 0.5 * (px[1:] + px[:-1])
    jac = jax.vmap(jax.vmap(lambda p: image_jacobian(jnp.asarray(k), p, 1.0)[:, 3:]))
    g = np.asarray(jac(jnp.asarray(mid)))                        # (T-1, N, 2, 3)
    dp = px[1:] - px[:-1]
    out = np.full((len(dp), 3), np.nan)
    for i in range(len(dp)):
        b = both[i]
        if b.sum() < 4:
            continue
        a, y = g[i, b].reshape(-1, 3), dp[i, b].reshape(-1)
        keep = np.ones(len(y), bool)
        for _ in range(3):
            th = np.linalg.lstsq(a[keep], y[keep], rcond=None)[0]
            r = np.abs(y - a @ th)
            keep = r <= 3.0 * 1.4826 * np.median(r[keep]) + 1e-9
        out[i] = th
    return out


@dataclasses.dataclass(frozen=True)
class AxisEvidence:
    """The regression of the tracks' rotations on the gyro's (:func:`axis_evidence`):
    ``gain[j, i]`` how much camera axis i turns per radian of gyro axis j, ``t`` its
    t statistic, ``n`` the intervals used."""

    gain: np.ndarray
    t: np.ndarray
    n: int

    def score(self, r) -> float:
        """Σ_ij R[i, j] t[j, i]: how strongly the image motion supports the mapping
        ω_camera = R ω_imu (a signed permutation puts one t per camera axis)."""
        return float(np.sum(np.asarray(r) * self.t.T))

    def to_dict(self) -> dict:
        return {"gain": self.gain.tolist(), "t": self.t.tolist(), "intervals": self.n}


def axis_evidence(rec: Recording, offset: float | None = None) -> AxisEvidence:
    """Which gyro axis turns which camera axis, from the image motion alone: the
    rotations of :func:`flow_rotations` regressed on the gyro's over the same frame
    intervals: the raw gyro stream integrated over [t_k + δ, t_{k+1} + δ] when the
    recording has one and ``offset`` δ is given (vibration averages out), else the
    trapezoid of the frame-rate ``omega``. Unlike a fit of the whole model, one fast turn decides it
    even when the rest of the clip is explained by nothing (translation, drift), and
    an axis the motion does not turn about gets t ≈ 0: no evidence either way."""
    flow = flow_rotations(rec)
    om, ts = np.asarray(rec.omega, float), np.asarray(rec.ts, float)
    axes = 3 if rec.has_omega_z else 2
    if offset is not None and rec.gyro_t is not None:
        a, b = ts[:-1] + offset, ts[1:] + offset
        gyro = mean_rate_vector(rec, a, b) * (b - a)[:, None]
    else:
        gyro = 0.5 * (om[1:] + om[:-1]) * np.diff(ts)[:, None]
    ok = np.all(np.isfinite(flow), axis=1)
    x, y = gyro[ok, :axes], flow[ok]
    gain, t = np.zeros((3, 3)), np.zeros((3, 3))
    # A gyro axis that never turns carries no evidence (and would make the fit singular).
    norms = np.sqrt(np.sum(x**2, axis=0))
    used = np.nonzero(norms > 1e-9 * max(float(norms.max(initial=0.0)), 1e-300))[0]
    x = x[:, used]
    if len(used) and ok.sum() > len(used) + 3 and np.linalg.matrix_rank(x) == len(used):
        m = np.linalg.lstsq(x, y, rcond=None)[0]
        s2 = np.sum((y - x @ m) ** 2, axis=0) / (len(x) - len(used))
        se = np.sqrt(np.outer(np.diag(np.linalg.inv(x.T @ x)), s2))
        gain[used] = m
        t[used] = np.where(se > 0, m / np.where(se > 0, se, 1.0), 0.0)
    return AxisEvidence(gain, t, int(ok.sum()))
