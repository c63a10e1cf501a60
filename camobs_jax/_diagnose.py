r"""Why a fit does not explain its tracks: other readings of the recording, scored by the data.

Two kinds of evidence, both measured on the recording itself:

- **Discrete readings** that the model cannot reach by a small step: the gyro's
  axes (the 24 proper and 24 improper signed permutations of a 3-axis gyro, the 8
  turns of a pan-tilt gyro's x-y plane), its unit (deg/s read as rad/s), the time
  unit (ms, µs, ns read as s) and the frame rate (a ``track --fps`` that is not the
  video's; needs the raw gyro stream). Each candidate recording is fitted by
  :func:`quick_scores` (the frame-rate fit from the closed-form start, plain least
  squares, no bias: one vmapped program for all candidates) and scored by its
  robust residual scale, the median residual norm / √(2 ln 2), which a third of
  outlier tracks does not move. A reading that explains the tracks several times
  better than the one given is the likely cause.
- **Small corrections** the fit left out: a gyro bias, a camera-gyro clock offset,
  a rolling-shutter readout, radial lens distortion. Each is a column (or three)
  added to the fit's Jacobian at its solution; one Gauss-Newton step over the fit's
  own parameters and the new ones predicts how much of the residual it would
  remove (a score test): that share is its evidence. Tracks that carry most of
  the residual point at moving objects or slipping tracks.

Translation (a camera that moves, not only turns) is listed last, untested: it is
what remains when nothing above explains the misfit."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._batch import (
    RAYLEIGH_MEDIAN,
    ReprojectionModel,
    arrow_solve,
    frame_parts,
    initial_bearings,
    masked_median,
    rotation_guess,
)
from ._batch._frame import _frame_lm
from ._batch._robust import _refit_bearings
from ._imu import describe, describe_columns, signed_permutations
from ._recording import Recording

# A discrete reading counts as the cause when its robust scale is below the given
# reading's by this factor; two candidates tie when within TIE_FACTOR of each other.
BETTER_FACTOR = 3.0
TIE_FACTOR = 1.25
# A mapping is ruled out when its image-motion score (a sum of t statistics) is below
# the best proper one's by more than max(absolute, relative x best).
FLOW_MARGIN = (10.0, 0.2)
QUICK_STEPS = 40
TIME_UNITS = (("ms", 1e-3), ("µs", 1e-6), ("ns", 1e-9))
DEG = float(np.pi / 180.0)
COMMON_FPS = (23.976, 24.0, 25.0, 29.97, 30.0, 48.0, 50.0, 59.94, 60.0, 90.0, 100.0, 119.88, 120.0, 240.0)


def _quick(rec: Recording):
    model = ReprojectionModel.from_tracks(rec)
    k0 = rotation_guess(model, rec.image_size)
    x0 = model.pack(k0, initial_bearings(k0, model))
    x, _, _ = _frame_lm(model, x0, model.mask.astype(x0.dtype), QUICK_STEPS, 1e-8, 1e-10)
    e = model.residuals(x).reshape(model.pixels.shape)
    scale = masked_median(jnp.sqrt(jnp.sum(e**2, axis=-1)), model.mask) / RAYLEIGH_MEDIAN
    ok = jnp.all(jnp.isfinite(x)) & jnp.isfinite(scale)
    return jnp.where(ok, scale, jnp.inf), x[:4]


_quick_vmapped = eqx.filter_jit(eqx.filter_vmap(_quick))


def quick_scores(recs: list[Recording]) -> tuple[np.ndarray, np.ndarray]:
    """Robust residual scale (px) and intrinsics of the quick fit of each recording
    (same shapes; see the module docstring): one vmapped program."""
    arrays = [eqx.filter(r, eqx.is_array) for r in recs]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *arrays)
    static = eqx.filter(recs[0], eqx.is_array, inverse=True)
    scale, k = _quick_vmapped(eqx.combine(stacked, static))
    return np.asarray(scale), np.asarray(k)


def with_gyro(rec: Recording, omega, ts=None) -> Recording:
    return Recording(rec.ts if ts is None else ts, rec.pixels, omega, rec.mask, image_size=rec.image_size,
                     track_ids=rec.track_ids, has_omega_z=rec.has_omega_z, gyro_t=rec.gyro_t, gyro=rec.gyro)


def axis_candidates(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Candidate IMU rotations (K, 3, 3) and whether each is proper: the 48 signed
    permutations of a 3-axis gyro, or for a pan-tilt gyro (ωz not measured) the 8
    that keep z (x-y turns and swaps, with z's sign making each proper: with ωz
    unmeasured the two hands cannot be told apart)."""
    if rec.has_omega_z:
        rs = signed_permutations()
        return rs, np.linalg.det(rs) > 0
    rs = [r for r in signed_permutations() if abs(r[2, 2]) == 1.0]
    rs = [r if np.linalg.det(r) > 0 else r @ np.diag([1.0, 1.0, -1.0]) for r in rs]
    uniq = []
    for r in rs:
        if not any(np.array_equal(r, u) for u in uniq):
            uniq.append(r)
    return np.stack(uniq), np.ones(len(uniq), bool)


@dataclasses.dataclass(frozen=True)
class AxisSearch:
    """Result of :func:`search_axes`: ``rotations`` (K, 3, 3) R_ci relative to the
    readings given, best first; ``scales`` (K,) their quick-fit residual scale (px);
    ``proper`` (K,); ``intrinsics`` (K, 4) their quick fits; ``best`` the best proper
    one; ``ties`` the proper ones within ``TIE_FACTOR`` of it (itself included);
    ``improper_better`` whether an improper mapping explains the data
    ``BETTER_FACTOR`` times better than every proper one."""

    rotations: np.ndarray
    scales: np.ndarray
    proper: np.ndarray
    intrinsics: np.ndarray
    best: np.ndarray
    best_scale: float
    ties: tuple
    improper_better: bool
    flow_scores: np.ndarray | None = None
    flow_kept: np.ndarray | None = None
    evidence: object = None

    def identified_axes(self) -> list[int]:
        """The camera axes on which every mapping the image motion leaves agrees."""
        kept = [self.rotations[i] for i in range(len(self.rotations))
                if self.proper[i] and (self.flow_kept is None or self.flow_kept[i])]
        return [a for a in range(3) if all(np.array_equal(r[a], kept[0][a]) for r in kept)]

    def describe_best(self) -> str:
        return describe(self.best)

    def to_dict(self) -> dict:
        return {"best": self.best.tolist(), "best_scale_px": self.best_scale,
                "candidates": [{"imu_rotation": r.tolist(), "proper": bool(p), "scale_px": float(s),
                                "intrinsics": k.tolist()}
                               for r, p, s, k in list(zip(self.rotations, self.proper, self.scales,
                                                          self.intrinsics))[:6]],
                "ties": [self.rotations[i].tolist() for i in self.ties], "improper_better": self.improper_better,
                **({} if self.evidence is None else {
                    "image_motion": self.evidence.to_dict(),
                    "ruled_out_by_image_motion": int(np.sum(~self.flow_kept)),
                    "identified_camera_axes": ["xyz"[a] for a in self.identified_axes()]})}


def search_axes(rec: Recording, offset: float | None = None) -> AxisSearch:
    """Score every candidate IMU rotation (:func:`axis_candidates`): first by the image
    motion's evidence for each axis (:func:`camobs_jax._sync.axis_evidence`), which
    rules out the mappings it contradicts (score below the best by more than
    ``FLOW_MARGIN``), then the rest by the quick fit. The first step is what a clip
    whose rotation is one fast turn among seconds of drift needs: there every quick
    fit is poor and they rank by noise."""
    from ._sync import axis_evidence

    rs, proper = axis_candidates(rec)
    evidence = axis_evidence(rec, offset)
    flow = np.array([evidence.score(r) for r in rs])
    recs = [with_gyro(rec, rec.omega @ r.T) for r in rs]
    scales, ks = quick_scores(recs)
    top = np.max(flow[proper])
    kept = flow >= top - max(FLOW_MARGIN[0], FLOW_MARGIN[1] * abs(top))
    order = np.lexsort((scales, ~kept))
    rs, proper, scales, ks, kept, flow = rs[order], proper[order], scales[order], ks[order], kept[order], flow[order]
    ip = np.nonzero(proper & kept)[0]
    best = int(ip[0])
    ties = tuple(int(i) for i in ip if scales[i] <= TIE_FACTOR * scales[best])
    imp = np.nonzero(~proper & kept)[0]
    improper_better = bool(len(imp) and scales[imp[0]] * BETTER_FACTOR < scales[best])
    return AxisSearch(rs, scales, proper, ks, rs[best], float(scales[best]), ties, improper_better, flow, kept,
                      evidence)


def reading_candidates(rec: Recording, fps: float | None = None) -> list[tuple[str, str, Recording]]:
    """Other readings of the recording's units and rates: ``(label, fix, recording)``.
    Time in ms/µs/ns (frame times and the raw stream's times scaled alike), the gyro
    in deg/s, and (with a raw gyro stream) each common frame rate other than the
    recording's own (``fps``, default from its frame times) that the stream covers."""
    out = []
    t0 = rec.ts[0]
    for name, s in TIME_UNITS:
        ts = t0 * s + (rec.ts - t0) * s
        out.append((f"t in {name}", f"convert t to seconds (t x {s:g})", with_gyro(rec, rec.omega, ts)))
    out.append(("gyro in deg/s", "convert the gyro to rad/s (x pi/180)", with_gyro(rec, rec.omega * DEG)))
    if rec.gyro_t is not None:
        from ._gyro_log import interpolate_gyro

        dt = float(np.median(np.diff(np.asarray(rec.ts))))
        own = 1.0 / dt if fps is None else float(fps)
        gt, g = np.asarray(rec.gyro_t), np.asarray(rec.gyro)
        for f in COMMON_FPS:
            if abs(f / own - 1.0) < 0.02:
                continue
            ts = np.asarray(t0) + (np.asarray(rec.ts) - np.asarray(t0)) * own / f
            if ts[-1] > gt[-1] or ts[0] < gt[0]:
                continue
            om = interpolate_gyro(gt, g, ts)
            out.append((f"{f:g} fps", f"track the video at its own frame rate ({f:g} fps, not {own:.4g})",
                        with_gyro(rec, jnp.asarray(om), jnp.asarray(ts))))
    return out


@dataclasses.dataclass(frozen=True)
class Cause:
    """One likely cause of a misfit: ``name``, ``evidence`` in [0, 1] (the share of
    the residual it would explain; None when untested), ``detail`` what was found,
    ``fix`` what to do."""

    name: str
    evidence: float | None
    detail: str
    fix: str

    def line(self) -> str:
        ev = "not tested" if self.evidence is None else f"explains {100 * self.evidence:.0f} % of the residual"
        return f"{self.name} ({ev}): {self.detail}; {self.fix}"


# Below this excess (px RMS), with no tested cause above 20 %, the tracker is the suspect.
TRACKER_DRIFT_PX = 1.0


@eqx.filter_jit
def _gain(loc, e, mask, n_rest: int):
    """gᵀH⁻¹g of one Gauss-Newton step on the per-track local Jacobian ``loc``
    (T, N, 2, 6 + n_rest) and residuals ``e``: the decrease of Σe² it predicts."""
    loc = jnp.where(mask[..., None, None], loc, 0.0)
    e = jnp.where(mask[..., None], e, 0.0)
    d = jnp.sqrt(jnp.sum(loc**2, axis=(0, 1, 2)))
    loc = loc / jnp.where(d > 0, d, 1.0)[None, None, None, :]
    blocks, gl = jnp.einsum("tnci,tncj->nij", loc, loc), jnp.einsum("tnci,tnc->ni", loc, e)
    dx = arrow_solve(blocks, gl, 1e-10, n_rest)
    g = jnp.concatenate([gl[:, :4].sum(0), gl[:, 4:6].reshape(-1), gl[:, 6:].sum(0)])
    return dx @ g


def _score_test(loc, e, mask, extra) -> float:
    """Share of Σe² that one Gauss-Newton step over the fit's parameters (the local
    Jacobian ``loc``, T × N × 2 × (6 + R)) and the ``extra`` columns (T, N, 2, E)
    would remove beyond what the fit's own parameters would: a score test."""
    r = loc.shape[-1] - 6
    base = float(_gain(loc, e, mask, r))
    more = float(_gain(jnp.concatenate([loc, extra], axis=-1), e, mask, r + extra.shape[-1]))
    total = float(jnp.sum(jnp.where(mask[..., None], e, 0.0) ** 2))
    return max(more - base, 0.0) / total if total > 0 else 0.0


@eqx.filter_jit
def _pieces(model, x):
    return model.predict(x), frame_parts(model, x)[1]


@eqx.filter_jit
def _bias_columns(model, x, first: int):
    return jax.jacfwd(lambda b: model.predict(jnp.concatenate([x[:first], b])))(x[first:])


def small_corrections(rec: Recording, k, bias=None, *, modelled=frozenset(), left_out=()) -> list[Cause]:
    """The score-test evidence of :func:`_score_test` for a bias, a clock offset, a
    rolling-shutter readout and radial distortion (those not in ``modelled``), at
    intrinsics ``k`` with the bearings refitted, on the frame-rate model, over the
    tracks not ``left_out`` (the fit's outliers)."""
    model, x, e = bearings_fit(rec, k, bias)
    k = jnp.asarray(k, float)
    pred, loc = _pieces(model, x)
    mask = model.mask.at[:, jnp.asarray(list(left_out), int)].set(False) if len(left_out) else model.mask
    ts = model.ts
    vel = jnp.gradient(pred, ts, axis=0)   # px/s
    w, h = rec.image_size
    causes = []
    r = loc.shape[-1] - 6
    total = float(jnp.sum(jnp.where(mask[..., None], e, 0.0) ** 2))
    own = float(_gain(loc, e, mask, r)) / total if total > 0 else 0.0
    if own > 0.01:
        causes.append(Cause("the estimate itself", own, "a Gauss-Newton step on the intrinsics (and bearings) "
                            "alone would remove this share: the estimate is not where the data put it",
                            "compare --method batch (the maximum-likelihood fit of the same tracks)"))
    if "bias" not in modelled:
        zb = ReprojectionModel.from_tracks(rec, 3 if rec.has_omega_z else 2)
        first = 4 + 2 * model.n_points
        xb = jnp.concatenate([x[:first], jnp.zeros(zb.n_bias)])
        jb = _bias_columns(zb, xb, first)
        share = _score_test(loc, e, mask, jb)
        causes.append(Cause("gyro bias", share, "a constant gyro bias moves the tracks steadily",
                            "fit it (estimate --bias; the default for recordings with a raw gyro stream)"))
    if "time_offset" not in modelled:
        share = _score_test(loc, e, mask, vel[..., None])
        causes.append(Cause("camera-gyro clock offset", share, "the tracks lead or lag the gyro",
                            "fit it (estimate --time-offset; the default with a raw gyro stream)"))
    if "rolling_shutter" not in modelled:
        row = (pred[..., 1] / h)[..., None]
        share = _score_test(loc, e, mask, (row * vel)[..., None])
        causes.append(Cause("rolling shutter", share, "rows are exposed at different times",
                            "fit its readout time: estimate --rolling-shutter (batch)"))
    if "distortion" not in modelled:
        xn = (pred[..., 0] - k[2]) / k[0]
        yn = (pred[..., 1] - k[3]) / k[1]
        r2 = xn**2 + yn**2
        c = pred - k[None, None, 2:4]
        col = jnp.stack([c * r2[..., None], c * (r2**2)[..., None]], axis=-1)
        share = _score_test(loc, e, mask, col)
        causes.append(Cause("lens distortion", share, "the misfit grows with the distance from the centre",
                            "fit a lens: estimate --distortion kb4 (wide and fisheye lenses) or radtan (batch)"))
    return causes


def _track_concentration(e, mask, adequacy) -> Cause | None:
    poor = list(adequacy.poor)
    n = mask.shape[1]
    if not poor or len(poor) > 0.5 * n:
        return None
    sq = (np.where(np.asarray(mask)[..., None], np.asarray(e), 0.0) ** 2).sum(axis=(0, 2))
    share = float(sq[poor].sum() / max(sq.sum(), 1e-300))
    return Cause("moving objects or slipping tracks", share,
                 f"{len(poor)} of {n} tracks carry {100 * share:.0f} % of the residual",
                 "use a robust loss (--loss huber, the default) or remove those tracks")


def diagnose(rec: Recording, k, *, adequacy, e, bias=None, modelled=frozenset(), fps=None,
             imu_rotation=None) -> list[Cause]:
    """Likely causes of a mismatch, most evident first: axes and signs, units, frame
    rate (the discrete searches), then bias, offset, distortion, rolling shutter (the
    score tests), moving objects, translation. ``rec`` is the recording as fitted
    (its gyro already in the camera frame of ``imu_rotation``, when one was used);
    ``e`` the fit's residuals (T, N, 2)."""
    causes = []
    given_scale = float(quick_scores([rec])[0][0])
    axes = search_axes(rec)
    r_rel = axes.rotations[0]
    n_axes = 3 if rec.has_omega_z else 2
    if axes.improper_better:
        i = int(np.nonzero(~axes.proper)[0][0])
        r_file = axes.rotations[i] if imu_rotation is None else axes.rotations[i] @ np.asarray(imu_rotation)
        causes.append(Cause("gyro axes (left-handed)", 1.0 - (axes.scales[i] / given_scale) ** 2,
                            f"the file's axes look left-handed: {describe_columns(r_file, n_axes)} explains the "
                            f"tracks (residual {axes.scales[i]:.3g} px against {given_scale:.3g} px) and no proper "
                            "rotation does", "fix the gyro columns of the file (a real IMU is right-handed)"))
    elif not np.allclose(axes.best, np.eye(3)) and axes.best_scale * BETTER_FACTOR < given_scale:
        r_abs = axes.best if imu_rotation is None else axes.best @ np.asarray(imu_rotation)
        causes.append(Cause("gyro axes or signs", 1.0 - (axes.best_scale / given_scale) ** 2,
                            f"{describe_columns(axes.best if imu_rotation is None else r_abs, n_axes)} explains the tracks (residual {axes.best_scale:.3g} px "
                            f"against {given_scale:.3g} px): {describe(r_abs)}",
                            "rerun with --imu-rotation auto (or the matrix above)"))
    del r_rel
    cands = reading_candidates(rec, fps)
    if cands:
        scales, _ = quick_scores([c[2] for c in cands])
        i = int(np.argmin(scales))
        if scales[i] * BETTER_FACTOR < given_scale:
            causes.append(Cause("units or frame rate", 1.0 - (scales[i] / given_scale) ** 2,
                                f"reading {cands[i][0]} explains the tracks (residual {scales[i]:.3g} px against "
                                f"{given_scale:.3g} px)", cands[i][1]))
    observed = np.nonzero(np.asarray(rec.mask).any(axis=0))[0]
    left_out = adequacy.left_out
    if set(observed) <= set(left_out):   # every track left out: test the corrections on all of them
        left_out = ()
    untested = []
    if {"distortion", "rolling_shutter"} & set(modelled):
        # The score tests linearise the pinhole frame model: not this fit's.
        untested.append(Cause("bias, offset, shutter, lens (score tests)", None,
                              "not run: they use the pinhole frame model, and this fit has a lens or a rolling "
                              "shutter", "compare fits with and without each option"))
    else:
        causes.extend(small_corrections(rec, k, bias, modelled=modelled, left_out=left_out))
    tracks = _track_concentration(e, rec.mask, adequacy)
    if tracks is not None:
        causes.append(tracks)
    causes.sort(key=lambda c: -(c.evidence or 0.0))
    strongest = max((c.evidence or 0.0 for c in causes), default=0.0)
    if adequacy.excess < TRACKER_DRIFT_PX and strongest < 0.2 and adequacy.noise_source != "given":
        # A small misfit nothing explains: most often the tracker, not the model.
        rms = float(np.sqrt(adequacy.noise_std**2 + adequacy.excess**2))
        causes.insert(0, Cause(
            "tracker error that drifts", None,
            f"the misfit is small ({adequacy.excess:.3g} px RMS beyond the noise that the residuals' second "
            f"differences show) and no tested cause explains it: a feature tracker (KLT) whose error wanders "
            "slowly has more error than its second differences show",
            f"if about {rms:.2g} px is your tracker's accuracy, give it: --pixel-std {rms:.2g}"))
    causes.extend(untested)
    if "gyro_noise" not in modelled:
        causes.append(Cause("gyro noise", None, "white gyro noise integrates into a random walk that a fit taking "
                            "the gyro as exact cannot follow", "model it: --gyro-std G, or --gyro-std estimate "
                            "(batch)"))
    causes.append(Cause("translation", None, "a camera that moves, not only turns, has parallax the rotation "
                        "model cannot explain", "keep the camera's centre fixed (a pan-tilt head, a tripod)"))
    return causes


@eqx.filter_jit
def _bearing_residuals(model: ReprojectionModel, x):
    def parts(xx):
        e, loc = frame_parts(model, xx)
        jb = loc[..., 4:6]
        return jnp.einsum("tnci,tncj->nij", jb, jb), jnp.einsum("tnci,tnc->ni", jb, e)

    x = _refit_bearings(x, jnp.ones(model.n_points, bool), parts, model.n_points, iterations=4)
    return x, model.residuals(x).reshape(model.pixels.shape)


def residuals_at(rec: Recording, k, bias=None) -> np.ndarray:
    """Residuals (T, N, 2) of intrinsics ``k`` and a camera-frame gyro ``bias`` (3,)
    on the frame-rate model, each track's bearing refitted (4 Gauss-Newton steps,
    from its first observation)."""
    return np.asarray(bearings_fit(rec, k, bias)[2])


def bearings_fit(rec: Recording, k, bias=None):
    n_bias = 0 if bias is None else (3 if rec.has_omega_z else 2)
    model = ReprojectionModel.from_tracks(rec, n_bias)
    k = jnp.asarray(k, float)
    x = model.pack(k, initial_bearings(k, model), None if bias is None else jnp.asarray(bias, float))
    x, e = _bearing_residuals(model, x)
    return model, x, e
