"""Monte Carlo comparison of the online estimators and batch ML against the Cramér-Rao bound, in time.

Estimators (every online one from eq 28's guess (500, 510, 400, 300), the config's defaults otherwise):

- ``diagonal``: the paper's observer (eqs 16-18), ``gains = "tuned-diagonal"`` (Λ = 1e5·diag(1/Ĝⱼⱼ), K = 100 I);
- ``gramian``: the paper's observer, ``gains = "gramian"`` (Λ = 1.5·20·Ĝ⁻¹, K = 20 I);
- ``filtered-ls``: Kreisselmeier filters + recursive least squares (k = 2 1/s, prior 0.05 s);
- ``ekf``: the pixel EKF on the un-differenced eq 11 (``kind = "ekf"``; quadratic gyro interpolation,
  1 RK4 step per frame, the first second relinearised), given the condition's true pixel σ and gyro σ
  (below; what it is told of each experiment is ``paper.ekf_model_keys``, as in the figures);
- ``batch``: maximum likelihood on the whole record (``calibrate_batch``, ``gyro_std=`` under gyro
  noise, σ estimated from the residuals), read at the last frame only.

The three observers run with the config defaults (``method="scan"``, linear interpolation, 10 RK4
substeps per frame). Conditions (``CONDITIONS``), all on section 4's camera and eq 27 motion at 30 fps:

- ``white``: white Gaussian σ = 0.316 px on every pixel coordinate, exact gyro, no filter; 10 s;
- ``exp1``: experiment 1 (``paper.experiment_doc(1)``): variance 0.1 px² on x of points 1, 3 and y of
  points 2, 4, then the causal 5 Hz low-pass on pixels and gyro; the EKF gets that pattern:
  σ_p = √0.1 px on those coordinates and 0.01 px (``paper.NOISE_FREE_FLOOR``) on the noise-free ones;
- ``exp2``: experiment 2: noise-free except one frame of 3 px white noise at 6 s; the EKF gets its
  default σ_p = 0.316 px (an EKF cannot take σ = 0 and is not told about the disturbed frame);
- ``exp3``: experiment 3: noise-free, fx, fy, u0, v0 each grow by 6 px/s from 6 s to 10 s (eq 29), run to
  14 s; errors are against the intrinsics *at each frame*; the EKF gets σ_p = 0.316 px and a random
  walk of 3 px/√s on each intrinsic (``paper.RAMP_WALK``);
- ``gyro``: ``white`` plus white gyro noise of 0.002 rad/s per sample on ωx, ωy (``--gyro-std``;
  the published paper-scene cell of 2026-12-16 used 0.003); the EKF and batch ML are told σ_g.
  ``--no-batch`` leaves batch ML out (with gyro noise it takes most of the time).

Scene sets: ``paper`` (the four points of section 4, fixed; only the noise changes) and ``random`` (a new
random 4-point scene per run, ``cj.random_scene`` on the condition's scenario, the same scene keys in
every condition; invalid draws are skipped).

Each run is the toolkit's pipeline, ``camobs_jax.pipeline.simulate_run`` with the scene points passed
as an array (``points=``) so that the paper and random scenes share one compiled program, vmapped over
runs (batch ML: ``pipeline.build_recording``, then ``calibrate_batch``). Bounds, as functions of time (the data up to t): the full CRLB
(``crlb_curve``: absolute pixels and gyro, unknowns intrinsics + bearings, with ``gyro_std`` under gyro
noise) and the differenced bound (``model="differences"``: only y = p_i - p_1, what the paper's
observer sees; u0, v0 are not identifiable from it, bound ∞). For random scenes a bound is the RMS over
scenes, sqrt(mean variance). The bounds are for white noise, so they are drawn for ``white`` and
``gyro``; for ``exp1`` the white σ = √0.1 px bound on every coordinate is drawn as a *reference only*
(the real noise is on half the coordinates and filtered); ``exp2`` and ``exp3`` are noise-free (bound 0).

Statistics per (scene set, condition, estimator): RMSE against time per intrinsic (over runs whose
estimate is finite; the count of runs that are not finite is kept); the time to within 1 % (the first
time from which every intrinsic stays within 1 % of truth to the end, ``cj.settle_time``), median
over runs (``never`` when at least half never get there), and the fraction of runs that get there; the
fraction of runs more than 10 % off (any intrinsic, or not finite) at t = 10 s; the filter's own std
against its actual error: mean over runs of the reported std divided by the RMSE, at 1, 2, 5 and 10 s
(1 = calibrated; only estimators that report a std: the EKF, and batch ML at the end).

Timing: µs per frame (one run of 10 s = 301 frames, paper scene, ``white``) of each online estimator's
``solve_observer`` on prebuilt recordings, jitted and warm, at batch 1 and at batch 1024 (``jax.vmap``),
in one process; best of ``--repeats`` timed calls after a warm one.

Output: ``paper_figs/compare_estimators.json`` (every number), ``compare_estimators.csv`` (summary
rows), ``compare_estimators_curves.csv`` (RMSE and bounds against time),
``compare_estimators.png`` (``white``: RMSE against time beside both bounds, paper and random scenes)
and ``compare_estimators_{exp1,exp2,exp3,gyro}.png``.

    taskset -c 1 .venv/bin/python experiments/compare_estimators.py           # 200 runs per cell
    taskset -c 1 .venv/bin/python experiments/compare_estimators.py --quick   # 16 runs, paper_figs/quick/

Every finished cell is kept in ``runs/compare_estimators/`` (``--cache``): an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import pathlib
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import paper, pipeline

HERE = os.path.dirname(os.path.abspath(__file__))
OUT_DIR = os.path.join(HERE, "..", "paper_figs")
SIGMA = 0.316
GYRO_SIGMA = 0.002   # rad/s per sample: issue 8's gyro condition (``--gyro-std`` changes it)
EXP1_SIGMA = math.sqrt(paper.EXP1_VARIANCE)
ONLINE = ("diagonal", "gramian", "filtered-ls", "ekf")
ESTIMATORS = ONLINE + ("batch",)
LABELS = {
    "diagonal": "paper's observer, diagonal Λ",
    "gramian": "paper's observer, Gramian Λ",
    "filtered-ls": "filtered least squares",
    "ekf": "pixel EKF (eq 11, not differenced)",
    "batch": "batch ML (whole record, at the end)",
}
COLORS = {"diagonal": "tab:green", "gramian": "tab:red", "filtered-ls": "tab:purple", "ekf": "tab:blue",
          "batch": "black"}
REPORT_TIMES = (1.0, 2.0, 5.0, 10.0)
YMAX = 1e4  # the figures clip RMSE above this (px); the JSON has every value


def _doc(cond: str) -> dict:
    if cond in ("white", "gyro"):
        doc = paper.experiment_doc(1)
        doc["noise"] = {"kind": "gaussian", "std": SIGMA,
                        **({"gyro_std": CONDITIONS["gyro"][1]} if cond == "gyro" else {})}
        return doc
    return paper.experiment_doc({"exp1": 1, "exp2": 2, "exp3": 3}[cond])


def _gyro_condition(g: float):
    """The ``gyro`` condition at per-sample gyro noise std ``g`` (rad/s)."""
    return (SIGMA, g, (SIGMA, g, False), f"white σ = 0.316 px + gyro noise {g:g} rad/s per sample")


# condition -> (EKF pixel σ, EKF gyro σ, bound: None or (pixel σ, gyro σ, is_reference_only), description)
CONDITIONS = {
    "white": (SIGMA, 0.0, (SIGMA, 0.0, False), "white σ = 0.316 px, exact gyro, 10 s"),
    "exp1": (EXP1_SIGMA, 0.0, (EXP1_SIGMA, 0.0, True),
             "experiment 1: variance 0.1 px² on half the coordinates + 5 Hz low-pass, 10 s"),
    "exp2": (SIGMA, 0.0, None, "experiment 2: noise-free but one frame of 3 px noise at 6 s, 10 s"),
    "exp3": (SIGMA, 0.0, None, "experiment 3: noise-free, intrinsics ramp +6 px/s from 6 s to 10 s, 14 s"),
    "gyro": _gyro_condition(GYRO_SIGMA),
}


def config(cond: str, est: str):
    doc = _doc(cond)
    init = doc["observer"]["initial"]
    table = {"diagonal": {"kind": "fang2011", "gains": "tuned-diagonal"},
             "gramian": {"kind": "fang2011", "gains": "gramian"},
             "filtered-ls": {"kind": "filtered-ls"},
             "batch": {"kind": "filtered-ls"},  # unused: batch reads only the measurements
             "ekf": {"kind": "ekf", "pixel_std": CONDITIONS[cond][0], "gyro_std": CONDITIONS[cond][1],
                     "interpolation": "quadratic", "substeps": 1, **paper.ekf_model_keys(doc)}}[est]
    if "pixel_std_per_track" in table:   # it replaces pixel_std: one of the two
        table.pop("pixel_std")
    cfg = cj.parse_config(dict(doc, observer=dict(table, initial=init)))
    return pipeline.traced_numbers(cfg)   # numbers as arrays (as run_config does): one compile per structure


@eqx.filter_jit
def online_runs(cfg, points, keys):
    def one(pts, key):
        res = pipeline.simulate_run(cfg, None, key, points=pts)
        sol = res.solution
        return {"intrinsics": sol.intrinsics, "std": sol.std, "truth": res.truth.intrinsics,
                "ok": sol.successful, "ts": res.truth.ts}

    return jax.vmap(one)(points, keys)


@eqx.filter_jit
def batch_runs(cfg, points, keys, gyro_std):
    def one(args):
        pts, key = args
        truth, meas, _ = pipeline.build_recording(cfg, None, key, pts)
        res = cj.calibrate_batch(meas, gyro_std=gyro_std, throw=False)
        return {"intrinsics": res.intrinsics, "std": res.std, "truth": truth.intrinsics[-1], "ok": res.successful,
                "steps": res.num_steps}

    return jax.lax.map(one, (points, keys))


def scene_points(cond: str, kind: str, key, n: int):
    cfg = config(cond, "filtered-ls")
    if kind == "paper":
        return jnp.broadcast_to(jnp.asarray(paper.POINTS, float), (n, 4, 3)), 0
    base, _ = pipeline.build_scenario(cfg, key)
    n_draw = int(n * 1.3) + 8
    pts, ok = jax.jit(jax.vmap(lambda k: cj.random_scene(k, base, 4)))(jax.random.split(key, n_draw))
    ok = np.asarray(ok)
    if ok.sum() < n:
        raise RuntimeError(f"only {ok.sum()} of {n_draw} random scenes are valid; need {n}")
    idx = np.nonzero(ok)[0][:n]
    return pts[idx], int((~ok[: idx[-1] + 1]).sum())


@eqx.filter_jit
def _bound_std(cfg, points, sigma, gyro_std, times, model: str, noisy: bool):
    """Bound std (S, M, 4) for each scene of ``points`` (S, N, 3), one scene after another."""
    kw = {"gyro_std": gyro_std} if noisy else {}
    return jax.lax.map(lambda p: cj.crlb(pipeline.build_scenario(cfg, None, p)[0], sigma, times=times, model=model,
                                         **kw).curve.std, points)


def bound_curves(cond: str, points, times):
    """(full (M, 4), differences (M, 4)) bound std against ``times``, RMS over the scenes."""
    spec = CONDITIONS[cond][2]
    if spec is None:
        return None
    sigma, g, _ = spec
    cfg = config(cond, "filtered-ls")
    unique = points[:1] if bool(jnp.all(points == points[:1])) else points
    out = []
    for model in ("full", "differences"):
        std = np.asarray(_bound_std(cfg, unique, jnp.asarray(sigma), jnp.asarray(g), times, model, g > 0))
        with np.errstate(invalid="ignore"):
            out.append(np.sqrt(np.mean(std**2, axis=0)))
    return out


def _cached(path, compute):
    """One cell's arrays: loaded when a previous run (even an interrupted one) finished
    it, else computed and written atomically."""
    if path is not None and path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}, True
    est = compute()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **est)
        os.replace(tmp, path)
    return est, False


def _fmt_time(t):
    return "never" if not np.isfinite(t) else float(t)


def summarise_online(cell, ts, full_bound, bound_t):
    est, std, truth, ok = cell["intrinsics"], cell["std"], cell["truth"], cell["ok"].astype(bool)
    err = est - truth
    finite = np.all(np.isfinite(est), axis=(1, 2))
    e = err[finite]
    rmse_t = np.sqrt(np.mean(e**2, axis=0)) if finite.any() else np.full(err.shape[1:], np.nan)
    rel = np.abs(err) / np.abs(truth)
    within = np.all(rel <= 0.01, axis=2) & np.all(np.isfinite(est), axis=2)
    t1 = np.asarray(jax.vmap(lambda w: cj.settle_time(jnp.asarray(ts), w))(jnp.asarray(within)))
    i10 = int(np.argmin(np.abs(ts - 10.0)))
    off10 = ~np.all(rel[:, i10] <= 0.10, axis=1)  # NaN compares False: a non-finite run counts as off
    out = {
        "n_runs": int(est.shape[0]), "n_nonfinite": int((~finite).sum()), "n_not_successful": int((~ok).sum()),
        "rmse_t": rmse_t.tolist(),
        "time_to_1pct_median_s": _fmt_time(np.median(t1)),
        "time_to_1pct_p90_s": _fmt_time(np.sort(t1)[max(int(math.ceil(0.9 * t1.size)) - 1, 0)]),
        "fraction_reaching_1pct": float(np.isfinite(t1).mean()),
        "fraction_off_10pct_at_10s": float(off10.mean()),
        "rmse_at": {}, "ratio_to_crlb_at": {}, "std_over_rmse_at": {}, "rms_std_over_rmse_at": {},
        "median_abs_error_at": {},
    }
    if ts[-1] > 10.5:
        out["fraction_off_10pct_at_end"] = float((~np.all(rel[:, -1] <= 0.10, axis=1)).mean())
        out["rmse_at_end"] = rmse_t[-1].tolist()
    for t in REPORT_TIMES + ((float(ts[-1]),) if ts[-1] > 10.5 else ()):
        i = int(np.argmin(np.abs(ts - t)))
        key = f"{t:g}"
        out["rmse_at"][key] = rmse_t[i].tolist()
        out["median_abs_error_at"][key] = (np.median(np.abs(e[:, i]), axis=0).tolist() if finite.any()
                                           else [math.nan] * 4)
        s = std[finite, i]
        good = bool(np.all(np.isfinite(s)) and s.size)
        out["std_over_rmse_at"][key] = (np.mean(s, axis=0) / rmse_t[i]).tolist() if good else [math.nan] * 4
        # sqrt(mean std²) / RMSE: the fairer ratio across random scenes of different bounds
        out["rms_std_over_rmse_at"][key] = (np.sqrt(np.mean(s**2, axis=0)) / rmse_t[i]).tolist() if good \
            else [math.nan] * 4
        if full_bound is not None:
            j = int(np.argmin(np.abs(bound_t - t)))
            out["ratio_to_crlb_at"][key] = (rmse_t[i] / full_bound[j]).tolist()
    return out


def summarise_batch(cell, full_end):
    est, truth, ok = cell["intrinsics"], cell["truth"], cell["ok"].astype(bool)
    err = est - truth
    finite = np.all(np.isfinite(est), axis=1)
    rmse = np.sqrt(np.mean(err[finite] ** 2, axis=0))
    rel = np.abs(err) / np.abs(truth)
    return {
        "n_runs": int(est.shape[0]), "n_nonfinite": int((~finite).sum()), "n_not_successful": int((~ok).sum()),
        "rmse_at_end": rmse.tolist(), "median_abs_error_at_end": np.median(np.abs(err[finite]), axis=0).tolist(),
        "ratio_to_crlb_at_end": (rmse / full_end).tolist() if full_end is not None else None,
        "std_over_rmse_at_end": (np.mean(cell["std"][finite], axis=0) / rmse).tolist(),
        "fraction_off_10pct_at_end": float((~np.all(rel <= 0.10, axis=1)).mean()),
        "steps_mean": float(np.mean(cell["steps"])),
    }


def time_estimators(n_big: int = 1024, repeats: int = 3) -> dict:
    """µs per frame of each online estimator at batch 1 and ``n_big`` (white, paper scene)."""
    out = {}
    pts = jnp.broadcast_to(jnp.asarray(paper.POINTS, float), (n_big, 4, 3))
    keys = jax.random.split(jax.random.PRNGKey(123), n_big)
    cfg0 = config("white", "ekf")
    recs = jax.jit(jax.vmap(lambda p, k: pipeline.build_recording(cfg0, None, k, p)[1]))(pts, keys)
    rec1 = jax.tree_util.tree_map(lambda x: x[0] if isinstance(x, jax.Array) and x.ndim and x.shape[0] == n_big
                                  else x, recs)
    n_frames = int(rec1.ts.shape[0])
    for name in ONLINE:
        cfg = config("white", name)

        def solve(rec, cfg=cfg):
            return pipeline.observe(cfg, rec).intrinsics

        f1 = eqx.filter_jit(solve)
        fb = eqx.filter_jit(eqx.filter_vmap(solve))
        row = {}
        for label, f, rec, b in (("batch_1", f1, rec1, 1), (f"batch_{n_big}", fb, recs, n_big)):
            jax.block_until_ready(f(rec))  # compile + warm
            best = math.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(f(rec))
                best = min(best, time.perf_counter() - t0)
            row[label] = 1e6 * best / (b * n_frames)
        out[name] = row
        print(f"  timing {name}: " + ", ".join(f"{k} {v:.2f} µs/frame" for k, v in row.items()), flush=True)
    return {"us_per_frame": out, "frames_per_run": n_frames, "repeats": repeats,
            "substeps": {n: int(config('white', n).observer.substeps) for n in ONLINE},
            "machine": f"{os.cpu_count()}-core CPU ({platform.processor() or platform.machine()}), run under "
                       f"taskset -c 1 (one core), jax {jax.__version__} {jax.default_backend()}"}


def cell_runs(cond: str, kind: str, n: int, seed: int):
    """The scenes (n, 4, 3), the number of random scenes rejected, and the noise keys of
    the (``kind``, ``cond``) cell: the same runs for every estimator and every script."""
    k_scene, k_noise = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), ("paper", "random").index(kind)))
    pts, rejected = scene_points(cond, kind, k_scene, n)
    keys = jax.random.split(jax.random.fold_in(k_noise, tuple(CONDITIONS).index(cond)), n)
    return pts, rejected, keys


def run(n: int, conditions, scene_sets, seed: int, cache, with_batch: bool = True) -> dict:
    results = {"config": {
        "runs_per_cell": n, "conditions": {c: CONDITIONS[c][3] for c in conditions}, "scene_sets": list(scene_sets),
        "seed": seed, "guess": list(paper.GUESS), "paper_points": [list(p) for p in paper.POINTS],
        "ekf_pixel_std": {c: CONDITIONS[c][0] for c in conditions},
        "ekf_gyro_std": {c: CONDITIONS[c][1] for c in conditions},
        "bounds": {c: (None if CONDITIONS[c][2] is None else
                       {"pixel_std": CONDITIONS[c][2][0], "gyro_std": CONDITIONS[c][2][1],
                        "reference_only": CONDITIONS[c][2][2]}) for c in conditions},
        "jax": jax.__version__, "platform": platform.platform(), "cpu_count": os.cpu_count(),
    }, "cells": {}, "curves": {}}
    for cond in conditions:
        for kind in scene_sets:
            t0 = time.perf_counter()
            pts, rejected, keys = cell_runs(cond, kind, n, seed)
            tag = f"{kind}_{cond}_n{n}_seed{seed}" + (f"_g{CONDITIONS[cond][1]:g}" if cond == "gyro" else "")
            cells = {}
            timing = {}
            for est in ONLINE:
                t1 = time.perf_counter()
                cells[est], hit = _cached(cache and cache / f"{tag}_{est}.npz", lambda: jax.tree_util.tree_map(
                    np.asarray, online_runs(config(cond, est), pts, keys)))
                timing[est] = None if hit else time.perf_counter() - t1
            t1 = time.perf_counter()
            g = CONDITIONS[cond][1]
            if with_batch:
                cells["batch"], hit = _cached(cache and cache / f"{tag}_batch.npz", lambda: jax.tree_util.tree_map(
                    np.asarray, batch_runs(config(cond, "batch"), pts, keys, g if g > 0 else None)))
                timing["batch"] = None if hit else time.perf_counter() - t1
            ts = cells["ekf"]["ts"][0]
            bt = ts[::3] if len(ts[::3]) and ts[::3][-1] == ts[-1] else np.append(ts[::3], ts[-1])
            t1 = time.perf_counter()
            bounds, _ = _cached(cache and cache / f"{tag}_bounds.npz", lambda: (
                {} if CONDITIONS[cond][2] is None else dict(zip(("full", "differences"),
                                                                bound_curves(cond, pts, jnp.asarray(bt))))))
            timing["bounds"] = time.perf_counter() - t1
            full = bounds.get("full")
            rec = {"n_scenes_rejected": rejected, "condition": CONDITIONS[cond][3], "estimators": {},
                   "timing_s": timing}
            for est in ONLINE:
                rec["estimators"][est] = summarise_online(cells[est], ts, full, bt)
            if with_batch:
                rec["estimators"]["batch"] = summarise_batch(cells["batch"], None if full is None else full[-1])
            if full is not None:
                rec["crlb_at"] = {f"{t:g}": full[int(np.argmin(np.abs(bt - t)))].tolist() for t in REPORT_TIMES}
                rec["crlb_differences_at"] = {f"{t:g}": bounds["differences"][int(np.argmin(np.abs(bt - t)))].tolist()
                                              for t in REPORT_TIMES}
            results["cells"][f"{kind}/{cond}"] = rec
            results["curves"][f"{kind}/{cond}"] = {
                "t": ts.tolist(), "bound_t": bt.tolist(),
                "crlb": None if full is None else full.tolist(),
                "crlb_differences": None if full is None else bounds["differences"].tolist(),
            }
            print(f"[{kind}/{cond}] {n} runs in {time.perf_counter() - t0:.1f} s "
                  f"({', '.join(f'{k} {v:.0f}s' for k, v in timing.items() if v is not None) or 'cached'})",
                  flush=True)
    return results


def _num(v, fmt="{:.3g}"):
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    if not np.isfinite(v):
        return "∞" if v > 0 else "nan"
    return fmt.format(v)


def table_rows(results):
    """Markdown table, one row per (scene set, condition, estimator)."""
    lines = ["| scenes | condition | estimator | RMSE fx/fy/u0/v0 at 10 s (px) | full CRLB at 10 s | RMSE / CRLB "
             "| differenced bound at 10 s (fx/fy; u0, v0 ∞: not identifiable) | median t to 1 % (s) | reach 1 % "
             "| > 10 % off at 10 s | mean std / RMSE at 10 s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, rec in results["cells"].items():
        kind, cond = key.split("/")
        ref = results["config"]["bounds"].get(cond)
        cr = rec.get("crlb_at", {}).get("10")
        cd = rec.get("crlb_differences_at", {}).get("10")
        for est in ESTIMATORS:
            if est not in rec["estimators"]:   # --no-batch
                continue
            s = rec["estimators"][est]
            if est == "batch":
                r, ratio, so = s["rmse_at_end"], s["ratio_to_crlb_at_end"], s["std_over_rmse_at_end"]
                t1, reach, off = "—", "—", s["fraction_off_10pct_at_end"]
            else:
                r = s["rmse_at"]["10"]
                ratio = s["ratio_to_crlb_at"].get("10")
                so = s["std_over_rmse_at"]["10"]
                t1, reach, off = s["time_to_1pct_median_s"], s["fraction_reaching_1pct"], \
                    s["fraction_off_10pct_at_10s"]
            so_txt = "—" if so is None or not np.all(np.isfinite(so)) else " / ".join(_num(v, "{:.2f}") for v in so)
            bound_txt = "—" if cr is None else " / ".join(_num(v) for v in cr) + (" (ref.)" if ref["reference_only"]
                                                                                  else "")
            ratio_txt = "—" if ratio is None or ref is None or ref["reference_only"] else \
                " / ".join(_num(v, "{:.3g}") for v in ratio)
            diff_txt = "—" if cd is None else " / ".join(_num(v) for v in cd[:2])
            lines.append(f"| {kind} | {cond} | {est} | {' / '.join(_num(v) for v in r)} | {bound_txt} | {ratio_txt} "
                         f"| {diff_txt} | {_num(t1, '{:.2f}')} | {_num(reach, '{:.0%}')} | {_num(off, '{:.1%}')} "
                         f"| {so_txt} |")
    return lines


def write_csv(results, path, curves_path):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scenes", "condition", "estimator", "intrinsic", "rmse_10s_px", "crlb_10s_px",
                    "crlb_differences_10s_px", "rmse_over_crlb_10s", "std_over_rmse_10s", "time_to_1pct_median_s",
                    "fraction_reaching_1pct", "fraction_off_10pct_10s", "runs", "nonfinite"])
        for key, rec in results["cells"].items():
            kind, cond = key.split("/")
            for est in ESTIMATORS:
                if est not in rec["estimators"]:
                    continue
                s = rec["estimators"][est]
                for i, name in enumerate(cj.INTRINSIC_NAMES):
                    if est == "batch":
                        row = [s["rmse_at_end"][i], s["std_over_rmse_at_end"][i], "", "",
                               s["fraction_off_10pct_at_end"]]
                    else:
                        row = [s["rmse_at"]["10"][i], s["std_over_rmse_at"]["10"][i], s["time_to_1pct_median_s"],
                               s["fraction_reaching_1pct"], s["fraction_off_10pct_at_10s"]]
                    cr = rec.get("crlb_at", {}).get("10")
                    cd = rec.get("crlb_differences_at", {}).get("10")
                    w.writerow([kind, cond, est, name, row[0], "" if cr is None else cr[i],
                                "" if cd is None else cd[i], "" if cr is None else row[0] / cr[i], row[1], row[2],
                                row[3], row[4], s["n_runs"], s["n_nonfinite"]])
    with open(curves_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scenes", "condition", "series", "intrinsic", "t_s", "value_px"])
        for key, cur in results["curves"].items():
            kind, cond = key.split("/")
            for est in ONLINE:
                r = np.asarray(results["cells"][key]["estimators"][est]["rmse_t"])
                for i, name in enumerate(cj.INTRINSIC_NAMES):
                    for t, v in zip(cur["t"], r[:, i]):
                        w.writerow([kind, cond, f"rmse_{est}", name, f"{t:.6g}", f"{v:.6g}"])
            for series in ("crlb", "crlb_differences"):
                if cur[series] is None:
                    continue
                b = np.asarray(cur[series])
                for i, name in enumerate(cj.INTRINSIC_NAMES):
                    for t, v in zip(cur["bound_t"], b[:, i]):
                        w.writerow([kind, cond, series, name, f"{t:.6g}", f"{v:.6g}"])


def plot(results, cond, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in results["config"]["scene_sets"] if f"{k}/{cond}" in results["cells"]]
    fig, axes = plt.subplots(len(kinds), 4, figsize=(19, 3.9 * len(kinds) + 0.9), squeeze=False)
    ref = results["config"]["bounds"][cond]
    for row, kind in enumerate(kinds):
        key = f"{kind}/{cond}"
        rec, cur = results["cells"][key], results["curves"][key]
        t = np.asarray(cur["t"])
        for col, name in enumerate(cj.INTRINSIC_NAMES):
            ax = axes[row, col]
            for est in ONLINE:
                r = np.asarray(rec["estimators"][est]["rmse_t"])[:, col]
                ax.plot(t[1:], r[1:], color=COLORS[est], lw=1.4, label=LABELS[est])
            if "batch" in rec["estimators"]:
                b = rec["estimators"]["batch"]["rmse_at_end"][col]
                ax.plot([t[-1]], [b], "o", color=COLORS["batch"], ms=7, label=LABELS["batch"], zorder=5)
            title = f"{name}, {'paper scene' if kind == 'paper' else 'random scenes'}"
            if cur["crlb"] is not None:
                bt = np.asarray(cur["bound_t"])
                full, diff = np.asarray(cur["crlb"])[:, col], np.asarray(cur["crlb_differences"])[:, col]
                sfx = " (reference:\nwhite σ = √0.1 px on every coordinate)" if ref["reference_only"] else ""
                ax.plot(bt[1:], full[1:], color="0.3", lw=3.5, alpha=0.5,
                        label="full CRLB (absolute pixels + gyro)" + sfx)
                if np.any(np.isfinite(diff[1:])):  # inf at the first frames of some random scenes
                    ax.plot(bt[1:], np.where(np.isfinite(diff[1:]), diff[1:], np.nan), color="0.3", lw=2.5, ls=":",
                            label="differenced bound (y = pᵢ − p₁ only)" + sfx)
                else:   # in the title: a text box inside the axes hid the EKF's curve
                    title += "\n(differenced bound ∞: not identifiable from y)"
            if cond == "exp3":
                ax.axvspan(6, 10, color="0.9", zorder=0)
            ax.set_yscale("log")
            lo, hi = ax.get_ylim()
            ax.set_ylim(lo, min(hi, YMAX))
            ax.grid(True, which="major", alpha=0.3)
            ax.set_title(title, fontsize=11)
            ax.set_xlabel("time t (s)")
            if col == 0:
                ax.set_ylabel(f"RMSE (px), {rec['estimators']['ekf']['n_runs']} runs")
    handles, labels = [], []
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.79, 0.5), fontsize=9.5, frameon=False)
    extra = "; grey band: the ramp" if cond == "exp3" else ""
    extra += f"; RMSE above {YMAX:g} px clipped"
    # the condition as the data were made (a re-plot --from-json keeps its gyro σ, not --gyro-std's default)
    fig.suptitle(f"RMSE of the intrinsics against time: {results['config']['conditions'][cond]}; online estimators "
                 f"from eq 28's guess{extra}", fontsize=12)
    fig.tight_layout(rect=(0, 0, 0.785, 0.96))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="runs per cell (default 200)")
    ap.add_argument("--quick", action="store_true", help="16 runs per cell, into paper_figs/quick/")
    ap.add_argument("--scenes", nargs="+", choices=("paper", "random"), default=["paper", "random"])
    ap.add_argument("--conditions", nargs="+", choices=tuple(CONDITIONS), default=list(CONDITIONS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="output path without extension")
    ap.add_argument("--no-timing", action="store_true", help="skip the µs-per-frame timing")
    ap.add_argument("--no-batch", action="store_true", help="skip batch ML (with gyro noise it is the slow part)")
    ap.add_argument("--gyro-std", type=float, default=GYRO_SIGMA,
                    help=f"gyro noise of the gyro condition, rad/s per sample (default {GYRO_SIGMA:g})")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats after the warm call (best is kept)")
    ap.add_argument("--from-json", metavar="JSON", help="re-tabulate and re-plot a saved run")
    ap.add_argument("--cache", default=os.path.join(HERE, "..", "runs", "compare_estimators"),
                    help="directory of finished cells ('' = none; clear it after changing the code)")
    args = ap.parse_args(argv)
    CONDITIONS["gyro"] = _gyro_condition(float(args.gyro_std))
    n = 16 if args.quick else args.trials
    out = args.out or os.path.join(OUT_DIR, "quick" if args.quick else "", "compare_estimators")
    if args.from_json:
        with open(args.from_json) as fh:
            results = json.load(fh)
    else:
        t0 = time.perf_counter()
        cache = pathlib.Path(args.cache) if args.cache else None
        # white and gyro first, then the timing, then the paper's experiments (cells are cached:
        # a rerun of an interrupted run recomputes only what it had not finished).
        first = [c for c in args.conditions if c in ("white", "gyro")]
        rest = [c for c in args.conditions if c not in first]
        results = run(n, first, args.scenes, args.seed, cache, not args.no_batch) if first else None
        if not args.no_timing:
            big = 64 if args.quick else 1024
            tpath = cache and cache / f"timing_b{big}_r{args.repeats}.json"
            if tpath is not None and tpath.is_file():
                timing = json.loads(tpath.read_text())
            else:
                timing = time_estimators(big, args.repeats)
                if tpath is not None:
                    tpath.parent.mkdir(parents=True, exist_ok=True)
                    tpath.write_text(json.dumps(timing))
        if rest:
            more = run(n, rest, args.scenes, args.seed, cache, not args.no_batch)
            if results is None:
                results = more
            else:
                for k in ("cells", "curves"):
                    results[k].update(more[k])
                for k in ("conditions", "ekf_pixel_std", "ekf_gyro_std", "bounds"):
                    results["config"][k].update(more["config"][k])
        if not args.no_timing:
            results["timing"] = timing
        results["config"]["wall_time_s"] = time.perf_counter() - t0
    lines = table_rows(results)
    print("\n".join(lines))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + ".json", "w") as fh:
        json.dump(results, fh, indent=1, allow_nan=True)
    with open(out + "_table.md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    write_csv(results, out + ".csv", out + "_curves.csv")
    for cond in results["config"]["conditions"]:
        # the condition's suffix, unless the output name already ends with it (no "_gyro_gyro")
        plain = cond == "white" or os.path.basename(out).endswith(f"_{cond}")
        plot(results, cond, out + ("" if plain else f"_{cond}") + ".png")
    print(f"\nwall time {results['config']['wall_time_s']:.0f} s; wrote {out}.json, .csv, _curves.csv, _table.md, *.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
