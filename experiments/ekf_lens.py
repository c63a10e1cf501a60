"""The pixel EKF through a fixed KB4 lens against its Cramér-Rao bound, on simulated KB4 data.

Condition ``white`` of ``compare_estimators.py`` (σ = 0.316 px, exact gyro, eq 27 motion, 10 s at
30 fps, the EKF from eq 28's guess with its ``[observer] kind = "ekf"`` settings), on section 4's
780×582 camera seen through a Kannala-Brandt lens: the HERO9 Black Linear profile's
k = (0.350, 0.031, 0.298, -0.159) scaled by ``K_SCALE`` = 0.5. (At full scale that profile is
within 0.6 px of a pinhole up to 0.8 rad off axis, i.e. almost rectilinear; halved, the image
edge, 0.55 rad off axis, is 29 px from the pinhole's.) One random scene of ``N_POINTS`` points
spread over the central ``REGION`` of the image (``cj.random_scene`` on the lensed scenario),
the same for every run; only the noise changes. Each run is ``compare_estimators``'s pipeline
(``online_runs``: simulate_truth -> build_measurements -> build_estimator -> solve_observer)
and its statistics ``summarise_online``.

Two filters on the same runs: ``ekf_kb4`` (``[observer] distortion = "kb4"`` with the true,
fixed coefficients) and ``ekf_pinhole`` (the default, the paper's eq 11).

Bound: ``crlb`` on the noise-free tracks through the lens (``distortion="kb4"``), with the
coefficients *known* (the EKF is given them): the Fisher matrix of (intrinsics, bearings,
coefficients) with the coefficients' rows and columns removed, inverted; the bound with the
coefficients unknown (``crlb``'s own) is reported beside it. For the data up to 1, 2, 5, 10 s
(the frames up to t).

    PYTHONPATH=. .venv/bin/python experiments/ekf_lens.py [--runs 200] [--seed 0]

Writes ``experiments/ekf_lens.json``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import compare_estimators as ce  # the sibling script's conditions and runs (this folder is first on sys.path)
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import pipeline

HERO9_KB4 = (0.350, 0.031, 0.298, -0.159)
K_SCALE = 0.5
KB4 = tuple(K_SCALE * k for k in HERO9_KB4)
N_POINTS = 8
REGION = 0.8
TIMES = (1.0, 2.0, 5.0, 10.0)
HERE = os.path.dirname(os.path.abspath(__file__))


def lens_config(filter_lens: bool):
    """``compare_estimators.config("white", "ekf")`` with the KB4 lens on the camera and, if
    ``filter_lens``, the same fixed lens in the EKF."""
    cfg = ce.config("white", "ekf")
    k = jnp.asarray(KB4)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, distortion="kb4", distortion_k=k))
    if filter_lens:
        cfg = dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, distortion="kb4", distortion_k=k))
    return cfg


def scene(seed: int) -> jax.Array:
    """One random scene (N_POINTS, 3) that stays in view through the lens."""
    cfg = lens_config(False)
    base = pipeline.build_scenario(cfg, None, jnp.zeros((N_POINTS, 3)))[0]
    for i in range(20):
        pts, ok = cj.random_scene(jax.random.PRNGKey(1000 * seed + i), base, N_POINTS, region=REGION)
        if bool(ok):
            return pts
    raise RuntimeError("no valid random scene in 20 draws")


def bounds(points, times=TIMES) -> dict:
    """The bound std (len(times), 4) with the coefficients known and unknown."""
    cfg = lens_config(False)
    truth = cj.simulate_truth(pipeline.build_scenario(cfg, None, points)[0])
    rec = truth.recording()
    known, unknown = [], []
    for t in times:
        n = int(np.searchsorted(np.asarray(rec.ts), t + 1e-9, side="right"))
        part = cj.Recording(rec.ts[:n], rec.pixels[:n], rec.omega[:n], rec.mask[:n], image_size=rec.image_size)
        r = cj.crlb(part, ce.SIGMA, intrinsics=truth.intrinsics[0], distortion="kb4", distortion_coefficients=KB4)
        f = np.asarray(r.fisher)
        keep = np.ones(f.shape[0], bool)
        keep[f.shape[0] - len(KB4):] = False   # the coefficients are x's last entries (no bias, offset, readout)
        cov = np.linalg.inv(f[np.ix_(keep, keep)])
        known.append(np.sqrt(np.diag(cov)[:4]))
        unknown.append(np.asarray(r.std))
    return {"known": np.asarray(known), "unknown": np.asarray(unknown)}


def monte_carlo(n: int, seed: int, points=None, times=TIMES) -> dict:
    """Both filters on the same ``n`` runs; ``summarise_online`` of each against the known-lens bound
    at ``times`` (the last one 10 s)."""
    points = scene(seed) if points is None else points
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    pts = jnp.broadcast_to(points, (n, *points.shape))
    b = bounds(points, times)
    out = {"points": np.asarray(points).tolist(), "bound_times_s": list(times),
           "crlb_coefficients_known": b["known"].tolist(), "crlb_coefficients_unknown": b["unknown"].tolist(),
           "estimators": {}}
    for name, lensed in (("ekf_kb4", True), ("ekf_pinhole", False)):
        t0 = time.perf_counter()
        cell = jax.tree_util.tree_map(np.asarray, ce.online_runs(lens_config(lensed), pts, keys))
        s = ce.summarise_online(cell, cell["ts"][0], b["known"], np.asarray(times))
        s.pop("rmse_t")
        i10 = int(np.argmin(np.abs(cell["ts"][0] - 10.0)))
        err = cell["intrinsics"][:, i10] - cell["truth"][:, i10]
        s["mean_error_at_10"] = np.mean(err, axis=0).tolist()
        s["mean_error_over_crlb_at_10"] = (np.mean(err, axis=0) / b["known"][-1]).tolist()
        s["wall_s"] = time.perf_counter() - t0
        out["estimators"][name] = s
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(HERE, "ekf_lens.json"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = monte_carlo(args.runs, args.seed)
    res.update(runs=args.runs, seed=args.seed, lens={"model": "kb4", "k": list(KB4), "hero9_linear_k": HERO9_KB4,
                                                    "scale": K_SCALE},
               pixel_std=ce.SIGMA, n_points=N_POINTS, region=REGION, jax=jax.__version__,
               wall_time_s=time.perf_counter() - t0)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    names = ("fx", "fy", "u0", "v0")
    print(f"{args.runs} runs, KB4 k = {KB4}, {N_POINTS} points; bound (coefficients known) at 10 s: "
          + ", ".join(f"{n} {v:.3g}" for n, v in zip(names, res["crlb_coefficients_known"][-1], strict=True)))
    for name, s in res["estimators"].items():
        print(f"  {name}: RMSE/CRLB at 10 s " + " ".join(f"{v:.3f}" for v in s["ratio_to_crlb_at"]["10"])
              + "; mean error / CRLB " + " ".join(f"{v:+.2f}" for v in s["mean_error_over_crlb_at_10"])
              + "; std/RMSE " + " ".join(f"{v:.2f}" for v in s["std_over_rmse_at"]["10"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
