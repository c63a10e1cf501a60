"""Batch maximum likelihood under gyro noise, time offset and bias (issue 9, items 3-4).

1. **Gyro noise** (the "Must show"): the paper scene (the 4 points of
   ``camobs_jax.paper.POINTS``), eq 26 intrinsics, eq 27 motion, 10 s at 30 fps,
   white pixel noise σ = 0.316 px on every coordinate, and white gyro noise
   σ_g = 0.001, 0.003, 0.01 rad/s on every frame-rate sample of ωx, ωy
   (``measure(..., gyro_std=σ_g)``); ``--runs`` runs per level (default 100), keys
   ``PRNGKey(1000·level + run)``. Fits (vmapped, ``--chunk`` runs per call):
   ``calibrate_batch(tracks, gyro_std=σ_g)`` (σ estimated), and the exact-gyro fit
   ``calibrate_batch(tracks)`` for contrast. Against ``crlb(scene, σ, gyro_std=σ_g)``:
   RMSE / CRLB (target ≤ 1.2) and mean reported std / RMSE (target 0.8-1.25).
2. **Time offset and bias**: the same scene and pixel noise, frames exposed at
   t_k + 15 ms on the gyro clock, a 200 Hz gyro log (0.1 s margin each side) reading
   ω + (0.01, -0.006) rad/s + white noise of 0.003 rad/s per sample; fitted with
   ``estimate_time_offset``, ``estimate_gyro_bias``, the raw stream and
   ``gyro_std=0.003``; ``--offset-runs`` runs (default 20). Targets: offset within
   2 ms, bias within 1e-3 rad/s.
3. **The issue's new-user case**: 8 points (``random_scene(PRNGKey(1), ..., 8)``),
   σ = 0.5 px, gyro noise 0.001 / 0.003 / 0.01 rad/s, one seed each: fy error and
   reported std with the gyro taken as exact and with it modelled.

Writes ``experiments/batch_gyro_noise.json`` (or ``--out``) and prints the tables.

    PYTHONPATH=. taskset -c 1 .venv/bin/python experiments/batch_gyro_noise.py [--runs 100] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import paper
from camobs_jax.pipeline import RawGyro

POINTS = [list(p) for p in paper.POINTS]
K_TRUE = np.array(paper.INTRINSICS)
IMAGE_SIZE = paper.IMAGE_SIZE
# The must-show targets.
RMSE_OVER_CRLB_MAX = 1.2
STD_OVER_RMSE = (0.8, 1.25)
OFFSET_TOL_S, BIAS_TOL = 2e-3, 1e-3
NAMES = ("fx", "fy", "u0", "v0")
HERE = os.path.dirname(os.path.abspath(__file__))


def _chunked(fn, keys, chunk):
    outs = [fn(keys[i : i + chunk]) for i in range(0, keys.shape[0], chunk)]
    return jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *outs)


def study_gyro_noise(levels=(0.001, 0.003, 0.01), runs=100, chunk=10, sigma=0.316, duration=10.0):
    sc = cj.paper_scenario(POINTS, duration=duration)
    truth = cj.simulate_truth(sc)
    out = []
    for li, sg in enumerate(levels):
        def fit(key, modelled, sg=sg):
            meas = cj.measure(truth, key, pixel_noise=cj.GaussianNoise(sigma), gyro_std=sg)
            res = cj.calibrate_batch(meas, gyro_std=sg if modelled else None, throw=False)
            return res.intrinsics, res.std, res.successful, res.noise_std, res.num_steps

        keys = jnp.stack([jax.random.PRNGKey(1000 * li + r) for r in range(runs)])
        rec = {"gyro_std": sg, "runs": runs}
        for modelled in (True, False):
            f = eqx.filter_jit(eqx.filter_vmap(lambda k, m=modelled: fit(k, m)))
            t0 = time.perf_counter()
            f(keys[:chunk])  # compile
            t1 = time.perf_counter()
            ks, stds, ok, sig, steps = _chunked(f, keys, chunk)
            t2 = time.perf_counter()
            err = ks - K_TRUE
            rmse = np.sqrt(np.mean(err[ok] ** 2, axis=0))
            rep = np.mean(stds[ok], axis=0)
            rec["modelled" if modelled else "exact_gyro"] = {
                "successful": int(ok.sum()), "rmse": rmse.tolist(), "mean_reported_std": rep.tolist(),
                "reported_over_rmse": (rep / rmse).tolist(), "mean_error": err[ok].mean(0).tolist(),
                "mean_error_se": (err[ok].std(0, ddof=1) / np.sqrt(ok.sum())).tolist(),
                "mean_pixel_std": float(np.mean(sig[ok])), "mean_steps": float(np.mean(steps)),
                "compile_s": t1 - t0, "fit_s_per_run": (t2 - t1) / runs,
            }
        bound = np.asarray(cj.crlb(sc, sigma, gyro_std=sg).std)
        rec["crlb_gyro"] = bound.tolist()
        rec["crlb_exact_gyro"] = np.asarray(cj.crlb(sc, sigma).std).tolist()
        rec["modelled"]["rmse_over_crlb"] = (np.asarray(rec["modelled"]["rmse"]) / bound).tolist()
        rec["exact_gyro"]["rmse_over_crlb"] = (np.asarray(rec["exact_gyro"]["rmse"]) / bound).tolist()
        out.append(rec)
        _print_level(rec)
    return out


def _print_level(rec):
    print(f"\n=== gyro noise {rec['gyro_std']} rad/s, {rec['runs']} runs (fx fy u0 v0, px) ===")
    print("CRLB with gyro noise    " + " ".join(f"{v:9.3f}" for v in rec["crlb_gyro"]))
    for name in ("modelled", "exact_gyro"):
        r = rec[name]
        print(f"-- {name}: {r['successful']}/{rec['runs']} successful, σ̂ = {r['mean_pixel_std']:.4f} px, "
              f"{r['fit_s_per_run']:.3f} s/run warm ({r['mean_steps']:.0f} steps)")
        for key in ("rmse", "rmse_over_crlb", "mean_reported_std", "reported_over_rmse", "mean_error"):
            print(f"   {key:<20}" + " ".join(f"{v:9.3f}" for v in r[key]))


def late_paper_motion(delta):
    """Eq 27's ω(t + δ), as a multisine: the scene's clock starts δ after the gyro's."""
    w = np.array([[paper.OMEGA_FREQUENCY[0]], [paper.OMEGA_FREQUENCY[1]], [0.0]])
    amp = np.array([[paper.OMEGA_AMPLITUDE[0]], [paper.OMEGA_AMPLITUDE[1]], [0.0]])
    return cj.MultisineAngularVelocity(jnp.asarray(amp), jnp.asarray(w / (2 * np.pi)), jnp.asarray(w * delta))


def offset_recording(delta, bias, key, *, duration=10.0, rate=200.0, sigma=0.316, gyro_std=0.003, points=POINTS):
    """Frames at 30 fps exposed at t_k + δ on the gyro clock, with pixel noise σ; a raw gyro
    log at ``rate`` Hz reading eq 27's ω + bias + white noise (``measure``'s ``raw_gyro``)."""
    omega = late_paper_motion(delta)
    scenario = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K_TRUE)), omega, jnp.asarray(points, float),
                           IMAGE_SIZE, 30.0, duration)
    return cj.measure(cj.simulate_truth(scenario), key, pixel_noise=cj.GaussianNoise(sigma), gyro_std=gyro_std,
                      gyro_bias=bias, raw_gyro=RawGyro(omega, rate=rate, offset=delta))


def study_offset_bias(runs=20, delta=0.015, bias=(0.01, -0.006), gyro_std=0.003, sigma=0.316, duration=10.0):
    bias = np.asarray(bias)
    rows = []
    t_fit = []
    for r in range(runs):
        tracks = offset_recording(delta, bias, jax.random.PRNGKey(500 + r), duration=duration, sigma=sigma,
                                  gyro_std=gyro_std)
        gt, g = tracks.gyro_t, tracks.gyro[:, :2]
        t0 = time.perf_counter()
        res = cj.calibrate_batch(tracks, estimate_time_offset=True, estimate_gyro_bias=True, gyro_t=gt, gyro=g,
                              gyro_std=gyro_std, throw=False)
        jax.block_until_ready(res.intrinsics)
        t_fit.append(time.perf_counter() - t0)
        rows.append({"successful": bool(res.successful), "offset": float(res.time_offset),
                     "offset_std": float(res.time_offset_std), "bias": np.asarray(res.gyro_bias[:2]).tolist(),
                     "bias_std": np.asarray(res.gyro_bias_std[:2]).tolist(),
                     "intrinsics": np.asarray(res.intrinsics).tolist(), "std": np.asarray(res.std).tolist()})
    off_err = np.array([x["offset"] - delta for x in rows])
    b_err = np.array([np.asarray(x["bias"]) - bias for x in rows])
    k_err = np.array([np.asarray(x["intrinsics"]) - K_TRUE for x in rows])
    rec = {
        "runs": runs, "offset_true": delta, "bias_true": bias.tolist(), "gyro_std": gyro_std, "gyro_rate_hz": 200.0,
        "successful": int(sum(x["successful"] for x in rows)),
        "offset_abs_error_max_s": float(np.max(np.abs(off_err))), "offset_rmse_s": float(np.sqrt(np.mean(off_err**2))),
        "offset_mean_reported_std_s": float(np.mean([x["offset_std"] for x in rows])),
        "bias_abs_error_max": np.max(np.abs(b_err), axis=0).tolist(), "bias_rmse": np.sqrt(np.mean(b_err**2, 0)).tolist(),
        "bias_mean_reported_std": np.mean([x["bias_std"] for x in rows], axis=0).tolist(),
        "intrinsics_rmse": np.sqrt(np.mean(k_err**2, 0)).tolist(),
        "intrinsics_mean_reported_std": np.mean([x["std"] for x in rows], axis=0).tolist(),
        "crlb": np.asarray(cj.crlb(tracks, sigma, intrinsics=K_TRUE, estimate_gyro_bias=True, estimate_time_offset=True,
                                time_offset=delta, gyro_t=gt, gyro=np.asarray(jax.vmap(cj.PaperAngularVelocity())(
                                    jnp.asarray(gt)))[:, :2], gyro_std=gyro_std).std).tolist(),
        "fit_s_first": t_fit[0], "fit_s_median_later": float(np.median(t_fit[1:])) if runs > 1 else None,
        "per_run": rows,
    }
    print(f"\n=== offset {delta * 1e3:g} ms and bias {bias.tolist()} rad/s, 200 Hz gyro with noise {gyro_std}, "
          f"{runs} runs ===")
    print(f"successful {rec['successful']}/{runs}; offset |err| max {rec['offset_abs_error_max_s'] * 1e3:.3f} ms, "
          f"RMSE {rec['offset_rmse_s'] * 1e3:.3f} ms, mean reported std {rec['offset_mean_reported_std_s'] * 1e3:.3f} ms")
    print(f"bias |err| max {rec['bias_abs_error_max']}, RMSE {rec['bias_rmse']}, mean std {rec['bias_mean_reported_std']}")
    print("intrinsics RMSE " + " ".join(f"{v:.3f}" for v in rec["intrinsics_rmse"]) + ", mean std "
          + " ".join(f"{v:.3f}" for v in rec["intrinsics_mean_reported_std"]) + ", CRLB "
          + " ".join(f"{v:.3f}" for v in rec["crlb"]))
    print(f"fit time: first {rec['fit_s_first']:.1f} s (compile), later median {rec['fit_s_median_later']} s")
    return rec


def study_user_case(levels=(0.001, 0.003, 0.01), sigma=0.5, duration=10.0):
    sc = cj.paper_scenario(POINTS, duration=duration)
    pts, ok = cj.random_scene(jax.random.PRNGKey(1), eqx.tree_at(lambda s: s.points, sc, jnp.zeros((8, 3))), 8)
    assert bool(ok)
    sc8 = cj.paper_scenario(np.asarray(pts), n_points=8, duration=duration)
    truth = cj.simulate_truth(sc8)
    out = []
    for sg in levels:
        meas = cj.measure(truth, jax.random.PRNGKey(7), pixel_noise=cj.GaussianNoise(sigma), gyro_std=sg)
        tracks = meas
        rec = {"gyro_std": sg}
        for name, kw in (("exact_gyro", {}), ("modelled", {"gyro_std": sg})):
            res = cj.calibrate_batch(tracks, throw=False, **kw)
            err = np.asarray(res.intrinsics) - K_TRUE
            rec[name] = {"error": err.tolist(), "std": np.asarray(res.std).tolist(),
                         "error_over_std": (err / np.asarray(res.std)).tolist()}
        rec["crlb_gyro"] = np.asarray(cj.crlb(sc8, sigma, gyro_std=sg).std).tolist()
        out.append(rec)
        print(f"8 points, σ = {sigma} px, gyro {sg}: fy error/std exact gyro "
              f"{rec['exact_gyro']['error'][1]:+.2f}/{rec['exact_gyro']['std'][1]:.2f} px, modelled "
              f"{rec['modelled']['error'][1]:+.2f}/{rec['modelled']['std'][1]:.2f} px (CRLB {rec['crlb_gyro'][1]:.2f})")
    return out


def checks(doc) -> dict:
    """The must-show targets, per gyro noise level and intrinsic (modelled fit)."""
    out = {}
    for rec in doc["gyro_noise"]:
        m = rec["modelled"]
        for i, name in enumerate(NAMES):
            out[f"gyro {rec['gyro_std']}: {name} RMSE/CRLB <= {RMSE_OVER_CRLB_MAX}"] = bool(
                m["rmse_over_crlb"][i] <= RMSE_OVER_CRLB_MAX)
            r = m["reported_over_rmse"][i]
            out[f"gyro {rec['gyro_std']}: {name} std/RMSE in {STD_OVER_RMSE}"] = bool(
                STD_OVER_RMSE[0] <= r <= STD_OVER_RMSE[1])
        out[f"gyro {rec['gyro_std']}: all runs successful"] = m["successful"] == rec["runs"]
    ob = doc["offset_bias"]
    out[f"offset within {OFFSET_TOL_S * 1e3:g} ms (every run)"] = ob["offset_abs_error_max_s"] <= OFFSET_TOL_S
    out[f"bias within {BIAS_TOL:g} rad/s (every run, both axes)"] = bool(max(ob["bias_abs_error_max"]) <= BIAS_TOL)
    out["offset runs all successful"] = ob["successful"] == ob["runs"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--offset-runs", type=int, default=20)
    ap.add_argument("--chunk", type=int, default=10, help="runs per vmapped call")
    ap.add_argument("--quick", action="store_true", help="10 runs per level, 3 offset runs")
    ap.add_argument("--out", default=os.path.join(HERE, "batch_gyro_noise.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.offset_runs, args.chunk = 10, 3, 10
    t0 = time.perf_counter()
    doc = {"config": {"jax": jax.__version__, "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
                      "runs": args.runs, "offset_runs": args.offset_runs, "pixel_std": 0.316}}
    doc["gyro_noise"] = study_gyro_noise(runs=args.runs, chunk=args.chunk)
    doc["offset_bias"] = study_offset_bias(runs=args.offset_runs)
    doc["user_case"] = study_user_case()
    doc["checks"] = checks(doc)
    for name, ok in doc["checks"].items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    doc["total_s"] = time.perf_counter() - t0
    with open(args.out, "w") as fh:
        json.dump(doc, fh, indent=1)
    print(f"\nwrote {args.out} ({doc['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
