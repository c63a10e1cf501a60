"""The EKF against batch ML on the same data up to time t, early in the run.

``compare_estimators.py`` gives the EKF's RMSE / CRLB at 1, 2, 5 and 10 s, and batch ML's
at 10 s only. With 200 runs an RMSE is known to about ±5 % (1/√(2·200)), so a ratio of
1.1 alone does not say whether the filter loses information or the draws were unlucky.
Batch ML on the frames up to t, on the same runs (same scenes, same noise keys), is the
efficient estimate for those data: EKF / batch separates the two.

    PYTHONPATH=. .venv/bin/python experiments/ekf_early_time.py [--trials 200] [--scenes paper random]

Writes ``paper_figs/ekf_early_time.json`` and prints the table the README quotes.
Condition ``white`` of ``compare_estimators.py`` (σ = 0.316 px, exact gyro, the paper's guess
for the EKF; batch ML from its own closed-form start)."""

from __future__ import annotations

import argparse
import json
import os
import time

import compare_estimators as ce  # the sibling script's runs (this script's folder is first on sys.path)
import equinox as eqx
import jax
import numpy as np

import camobs_jax as cj
from camobs_jax import pipeline

TIMES = (1.0, 2.0, 5.0, 10.0)


@eqx.filter_jit
def batch_upto(cfg, points, keys, n_frames: int):
    """Batch ML on the first ``n_frames`` frames of each run: (intrinsics, truth at the last of them, ok)."""
    def one(args):
        pts, key = args
        truth, meas, _ = pipeline.build_recording(cfg, None, key, pts)
        rec = cj.Recording(meas.ts[:n_frames], meas.pixels[:n_frames], meas.omega[:n_frames],
                           meas.mask[:n_frames], image_size=meas.image_size)
        res = cj.calibrate_batch(rec, throw=False)
        return res.intrinsics, truth.intrinsics[n_frames - 1], res.successful

    return jax.lax.map(one, (points, keys))


def cell(kind: str, n: int, seed: int) -> dict:
    """The runs of ``compare_estimators.run``'s (kind, white) cell, and both estimators at TIMES."""
    cond = "white"
    pts, _, keys = ce.cell_runs(cond, kind, n, seed)
    ekf = jax.tree_util.tree_map(np.asarray, ce.online_runs(ce.config(cond, "ekf"), pts, keys))
    ts = ekf["ts"][0]
    cfg = ce.config(cond, "batch")
    crlb_at = ce.bound_curves(cond, pts, jax.numpy.asarray(TIMES))[0]   # (times, 4), RMS over the scenes
    out = {"times_s": list(TIMES), "runs": n, "ekf_over_crlb": [], "batch_over_crlb": [], "ekf_over_batch": [],
           "batch_successful": [], "crlb_rms_px": []}
    for j, t in enumerate(TIMES):
        i = int(np.argmin(np.abs(ts - t)))
        k, truth, ok = jax.tree_util.tree_map(np.asarray, batch_upto(cfg, pts, keys, i + 1))
        crlb = crlb_at[j]
        r_ekf = np.sqrt(np.mean((ekf["intrinsics"][:, i] - ekf["truth"][:, i]) ** 2, axis=0))
        r_b = np.sqrt(np.mean((k - truth) ** 2, axis=0))
        out["ekf_over_crlb"].append((r_ekf / crlb).tolist())
        out["batch_over_crlb"].append((r_b / crlb).tolist())
        out["ekf_over_batch"].append((r_ekf / r_b).tolist())
        out["batch_successful"].append(int(ok.sum()))
        out["crlb_rms_px"].append(crlb.tolist())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", nargs="+", choices=("paper", "random"), default=["paper", "random"])
    ap.add_argument("--out", default=os.path.join(ce.OUT_DIR, "ekf_early_time.json"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = {"condition": ce.CONDITIONS["white"][3], "cells": {k: cell(k, args.trials, args.seed) for k in args.scenes}}
    res["wall_time_s"] = time.perf_counter() - t0
    with open(args.out, "w") as fh:
        json.dump(res, fh, indent=1)
    print("| scenes | t (s) | EKF / CRLB fx, fy, u0, v0 | batch ML / CRLB | EKF / batch ML |")
    print("|---|---|---|---|---|")
    for kind, c in res["cells"].items():
        for j, t in enumerate(c["times_s"]):
            row = [" / ".join(f"{v:.3f}" for v in c[key][j]) for key in ("ekf_over_crlb", "batch_over_crlb",
                                                                        "ekf_over_batch")]
            print(f"| {kind} | {t:g} | " + " | ".join(row) + " |")
    print(f"\nwall time {res['wall_time_s']:.0f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
