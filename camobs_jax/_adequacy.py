r"""Does a fit explain the tracks it was fitted to? One adequacy check for every method.

A solver that stops proves nothing about the model: a gyro with swapped axes, a
wrong time unit or an unmodelled bias still give a converged fit, ending tens of
pixels from the tracks. The check compares the fit's residuals with the noise they
should have, whitened:

- **The noise.** Given (``pixel_std``), or estimated from the residuals' second
  differences along each track, :math:`d_t = e_{t+1} - 2e_t + e_{t-1}` over three
  consecutive observed frames: white noise of std σ gives :math:`E d^2 = 6σ^2`, while
  a smooth misfit (wrong axes, bias, offset, lens, shutter: all smooth in time at the
  frame rate) has second differences orders of magnitude below its size. So σ̂ is the
  noise, not the misfit, whatever the model got wrong. (The tracks' own second
  differences would also see the motion's curvature; the residuals' do not.)
- **The statistic.** :math:`F = \frac{\sum e^2 / \hat\sigma^2}{m - P}` over the
  observations of the tracks judged (m coordinates, P fitted parameters), ≈ 1 when
  the model holds; reported as the ratio :math:`\sqrt F` of the residual RMS to σ̂.
  Under white Gaussian noise, with σ̂ from the same residuals, log F is close to
  normal with variance 1.89/m (2/(m - P) with σ given): see :func:`log_f_variance`.
- **Per track**, the same ratio over each track's observations (2 n_obs - 2 degrees
  of freedom: its bearing), against the χ² quantile at ``FALSE_ALARM``/N (Bonferroni).
- **The threshold** is the larger of that quantile and ``MISMATCH_RATIO``, and the
  misfit beyond the noise must also exceed ``MISFIT_FLOOR_PX`` (``TRACK_FLOOR_PX``
  per track) in absolute terms: real trackers' errors are slow, not white (see the
  constants), and noise-free data have round-off residuals. A misfit
  of half the noise's RMS on top of it is what counts as unexplained. The floor is
  there because real trackers' errors are not white (a KLT track's error moves
  slowly with the texture under it): it keeps the check from calling coloured
  tracking noise a model error, at the price of missing misfits below about 1.1 σ.

A robust fit's rejected tracks are outliers by its own test and are not judged; a
track that fails its own adequacy test in a robust fit is reported as poorly
explained and left out of the overall test too, but when the tracks left out carry
more than ``MAX_OUTLIER_SHARE`` of the observations the fit explains a minority of the
data, and that is a mismatch. A plain (linear-loss) fit assumed every track an inlier:
any track that fails is a mismatch."""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist

import numpy as np

# The residual RMS may exceed the noise by this factor before the fit is a mismatch.
MISMATCH_RATIO = 1.5
# ... and by this much in absolute terms: the RMS misfit beyond the noise,
# sqrt(rms² - σ̂²), must exceed it (px; per track, TRACK_FLOOR_PX). A tracker's error
# is not white: on the rendered clips of the tests, pyramidal Lucas-Kanade's error is
# 0.11 px RMS and close to a random walk over a track's life (its lag-1 variogram is
# 0.013 px, its lag-40 one 0.12 px), so the second differences see a tenth of it, and
# no estimate from the tracks alone can tell such slow tracking error from a slow
# misfit. The floors leave room for that and for real footage; every misfit of the
# issue's cases (wrong axes, units, rates, an unmodelled bias: 5-75 px) is far above.
# Noise-free data (σ̂ at round-off) are not called a mismatch for a residual at round-off.
MISFIT_FLOOR_PX = 0.25
TRACK_FLOOR_PX = 0.5
# The overall and per-track tests' false-alarm probability under white Gaussian noise.
FALSE_ALARM = 1e-3
# A robust fit whose outlier tracks hold more than this share of the observations
# explains a minority of the data.
MAX_OUTLIER_SHARE = 0.5


def noise_from_residuals(e, mask) -> tuple[float, int]:
    """σ̂ (px) from the second differences of residuals ``e`` (T, N, 2) along each
    track over three consecutive observed frames (``mask`` (T, N)): the root of
    mean(d²)/6 over both coordinates; and the number of second differences used."""
    e, m = np.asarray(e, float), np.asarray(mask, bool)
    ok = m[2:] & m[1:-1] & m[:-2]
    d = (e[2:] - 2 * e[1:-1] + e[:-2])[ok]
    if d.size == 0:
        return float("nan"), 0
    return float(np.sqrt(np.mean(d**2) / 6.0)), int(d.size)


def log_f_variance(m: float, n_d: float | int | None) -> float:
    """Var(log F) under white Gaussian noise, m residual coordinates: 2/m with σ given
    (``n_d`` None); with σ̂ from n_d second differences of the same residuals,
    2/m + 35/(9 n_d) - 4/m (the second differences' own variance, correlated at lags
    1 and 2, less their covariance with the sum of squares): 1.89/m when n_d ≈ m."""
    if n_d is None:
        return 2.0 / m
    return max(2.0 / m + 35.0 / (9.0 * n_d) - 4.0 / m, 1e-12)


def chi2_quantile(p: float, dof: float) -> float:
    """The p-quantile of χ² with ``dof`` degrees of freedom (Wilson-Hilferty; within
    1 % of the exact value for dof >= 3 at the tails used here)."""
    z = NormalDist().inv_cdf(p)
    h = 2.0 / (9.0 * dof)
    return dof * max(1.0 - h + z * math.sqrt(h), 0.0) ** 3


@dataclasses.dataclass(frozen=True)
class Adequacy:
    """The verdict of :func:`adequacy`. ``status`` ``successful`` or
    ``model_mismatch``; ``ratio`` the residual RMS over the noise std, overall, and
    ``threshold`` the ratio above which it is a mismatch; ``statistic`` Σe²/σ̂² and
    ``dof`` = m - P; ``p_value`` of the overall test; ``noise_std`` σ̂ (px) and
    ``noise_source``; ``track_ratio`` (N,) each track's ratio (NaN when not judged:
    rejected or never observed) and ``track_threshold`` (N,); ``poor`` the indices of
    tracks that fail their test; ``left_out`` those not in the overall test
    (rejected, and in a robust fit also the poor ones); ``outlier_share`` the share
    of observations in ``left_out``; ``reasons`` why it is a mismatch (empty when not)."""

    status: str
    ratio: float
    threshold: float
    statistic: float
    dof: float
    p_value: float
    noise_std: float
    noise_source: str
    track_ratio: np.ndarray
    track_threshold: np.ndarray
    poor: tuple
    left_out: tuple
    outlier_share: float
    reasons: tuple
    excess: float = float("nan")

    @property
    def successful(self) -> bool:
        return self.status == "successful"

    def summary(self) -> str:
        return (f"residual {self.ratio:.3g}x the tracks' noise ({self.noise_std:.3g} px, {self.noise_source}; "
                f"{self.excess:.3g} px RMS beyond it); threshold {self.threshold:.3g}x and {MISFIT_FLOOR_PX:g} px")

    def to_dict(self, track_ids=None) -> dict:
        """JSON-ready, tracks named by ``track_ids`` (1-based file columns) when given."""
        ids = np.arange(len(self.track_ratio)) + 1 if track_ids is None else np.asarray(track_ids)
        return {"status": self.status, "ratio": self.ratio, "threshold": self.threshold,
                "statistic": self.statistic, "dof": self.dof, "p_value": self.p_value,
                "noise_std": self.noise_std, "noise_source": self.noise_source,
                "false_alarm": FALSE_ALARM, "mismatch_ratio": MISMATCH_RATIO, "misfit_floor_px": MISFIT_FLOOR_PX,
                "excess_px": self.excess,
                "poorly_explained_tracks": [int(ids[i]) for i in self.poor],
                "tracks_left_out": [int(ids[i]) for i in self.left_out],
                "outlier_share": self.outlier_share, "reasons": list(self.reasons),
                "track_ratio": [None if not np.isfinite(v) else float(v) for v in self.track_ratio]}


def gyro_walk_variance(ts, mask, focal: float, gyro_std: float, gyro_dt: float):
    """(N,) px²: the residual variance that white gyro noise (``gyro_std`` rad/s per
    sample, samples ``gyro_dt`` s apart) leaves on each track when the fit takes the
    gyro as exact: the integrated angle is a random walk of variance σ_g² dt τ, and
    with the track's bearing fitted (its mean removed) the residual keeps about
    L/6 of it over a track observed for L s, times f² (per coordinate)."""
    ts, mask = np.asarray(ts, float), np.asarray(mask, bool)
    span = np.array([np.ptp(ts[mask[:, n]]) if mask[:, n].any() else 0.0 for n in range(mask.shape[1])])
    return (focal * gyro_std) ** 2 * gyro_dt * span / 6.0


def adequacy(e, mask, *, n_params: int, pixel_std: float | None = None, rejected=None,
             robust: bool = False, extra_variance=None) -> Adequacy:
    """Judge residuals ``e`` (T, N, 2) (observed - predicted, any value where not
    observed) of a fit with ``n_params`` parameters over the ``mask`` (T, N)
    observations, against ``pixel_std`` (given) or the noise of
    :func:`noise_from_residuals`. ``rejected`` (N,) the tracks a robust fit rejected
    (not judged); ``robust`` whether poorly explained tracks may be left out (see the
    module docstring); ``extra_variance`` (N,) px² of misfit each track may carry
    beyond the pixel noise because of noise the fit assumed but whose effect is not
    in its residuals (:func:`gyro_walk_variance`). Host-side (NumPy)."""
    e, mask = np.asarray(e, float), np.asarray(mask, bool)
    n = mask.shape[1]
    rejected = np.zeros(n, bool) if rejected is None else np.asarray(rejected, bool)
    n_obs = mask.sum(axis=0)
    judged = ~rejected & (n_obs > 0)
    # Every track rejected (a filter's gate, a robust fit): its noise is taken over all of them.
    pool = judged if judged.any() else n_obs > 0
    if pixel_std is None:
        sigma, n_d = noise_from_residuals(e, mask & pool[None, :])
        source = "estimated: second differences of the residuals"
    else:
        sigma, n_d, source = float(pixel_std), None, "given"
    sq = np.where(mask[..., None], e, 0.0) ** 2
    ssr_track = sq.sum(axis=(0, 2))
    if extra_variance is not None:   # remove the allowed misfit's expected share
        ssr_track = np.maximum(ssr_track - np.asarray(extra_variance, float) * 2.0 * n_obs, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        dof_track = np.maximum(2.0 * n_obs - 2.0, 1.0)
        track_ratio = np.where(judged, np.sqrt(ssr_track / (sigma**2 * dof_track)), np.nan)
    alpha = FALSE_ALARM / max(int(judged.sum()), 1)
    track_thr = np.array([max(MISMATCH_RATIO, math.sqrt(chi2_quantile(1.0 - alpha, d) / d)) for d in dof_track])
    with np.errstate(invalid="ignore"):
        track_excess = np.sqrt(np.maximum(ssr_track / dof_track - sigma**2, 0.0))
    poor = judged & ~(track_ratio <= track_thr) & ~(track_excess <= TRACK_FLOOR_PX)
    left_out = rejected | (poor if robust else np.zeros(n, bool))
    inside = judged & ~left_out
    m = 2.0 * float(n_obs[inside].sum())
    p_fit = n_params - 2 * int((~inside & (n_obs > 0)).sum())   # bearings of tracks not judged
    dof = max(m - p_fit, 1.0)
    stat = float(ssr_track[inside].sum() / sigma**2) if np.isfinite(sigma) and sigma > 0 else float("nan")
    f = stat / dof
    sd = math.sqrt(log_f_variance(max(m, 1.0), n_d)) if m > 0 else float("inf")
    with np.errstate(divide="ignore", invalid="ignore"):
        log_f = math.log(f) if f > 0 and np.isfinite(f) else (float("inf") if not f == 0 else float("-inf"))
    p_value = 1.0 - NormalDist().cdf(log_f / sd) if np.isfinite(log_f) else (0.0 if log_f > 0 else 1.0)
    z = NormalDist().inv_cdf(1.0 - FALSE_ALARM)
    threshold = max(MISMATCH_RATIO, math.exp(0.5 * z * sd)) if np.isfinite(sd) else MISMATCH_RATIO
    ratio = math.sqrt(f) if np.isfinite(f) and f >= 0 else float("nan")
    share = float(n_obs[left_out].sum() / max(n_obs.sum(), 1))
    excess = sigma * math.sqrt(max(ratio**2 - 1.0, 0.0)) if np.isfinite(ratio) else float("inf")
    if not inside.any() and pool.any():   # every track left out: report the ratio over all of them
        m_all = 2.0 * float(n_obs[pool].sum())
        ratio = math.sqrt(float(ssr_track[pool].sum() / sigma**2) / max(m_all - n_params, 1.0))
        excess = sigma * math.sqrt(max(ratio**2 - 1.0, 0.0)) if np.isfinite(ratio) else float("inf")
    reasons = []
    if not np.isfinite(sigma) or sigma <= 0:
        reasons.append("the noise cannot be estimated (no track has three consecutive observations)")
    elif inside.any() and not ratio <= threshold and not excess <= MISFIT_FLOOR_PX:
        reasons.append(f"the residual is {ratio:.3g}x the tracks' noise (threshold {threshold:.3g}x), "
                       f"{excess:.3g} px RMS beyond it")
    if np.any(poor) and not robust:
        reasons.append(f"{int(poor.sum())} track(s) are not explained (residual above their threshold)")
    if not judged.any() and pool.any():
        reasons.append("every track was left out as an outlier (by the fit or the filter's gate)")
    elif robust and share > MAX_OUTLIER_SHARE:
        reasons.append(f"the tracks left out as outliers hold {100 * share:.0f} % of the observations")
    return Adequacy("model_mismatch" if reasons else "successful", ratio, threshold, stat, dof, p_value, sigma,
                    source, track_ratio, track_thr, tuple(int(i) for i in np.nonzero(poor)[0]),
                    tuple(int(i) for i in np.nonzero(left_out)[0]), share, tuple(reasons), excess)
