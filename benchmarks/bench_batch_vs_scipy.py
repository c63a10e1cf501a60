"""Batch calibration: ``calibrate_batch``'s Levenberg-Marquardt against
``scipy.optimize.least_squares`` on the same problem, in one process; one fit at a
time, and 1024 Monte Carlo trials in one vmapped call against a loop of scipy fits.

Both minimise the same residual vector: ``ReprojectionModel.residuals`` of
``camobs_jax._batch`` (observed minus predicted pixels over all frames, unknowns
fx, fy, u0, v0 and one bearing per track), in the same Jacobi-scaled coordinates
x = x0 + scale·z from the same start x0 (``rotation_guess`` + first-frame
bearings), exactly as ``calibrate_batch`` sets them up. For scipy the residual and
its Jacobian (``jax.jacfwd``) are ``jax.jit``-compiled JAX functions whose results
are copied to NumPy on every call; scipy runs MINPACK's LM (``method="lm"``) and
its trust-region reflective method (``method="trf"``), with xtol = ftol = gtol =
1e-10 (``calibrate_batch``: rtol = atol = 1e-10, its defaults; the stopping rules
differ, so the final costs are compared, not step counts). ``calibrate_batch`` runs
its own Levenberg-Marquardt on normal equations assembled track by track (until
2026-12 it ran ``optimistix.LevenbergMarquardt``, whose results this file kept
under ``optimistix_lm``: 0.022 s warm, 32 steps, 27 trials/s vmapped).

Problems: the paper scenario (780×582, eq 26 intrinsics, eq 27 motion, 10 s at
30 fps, the 4 points of the tests) and one random 4-point scene with the same
camera, each with one draw of white Gaussian pixel noise of std 0.316 px on every
coordinate; gyro exact.

Times are wall-clock on this machine: "first call" includes JIT compilation (and,
for scipy, building the model and compiling residual + Jacobian); "warm" is a
whole later call (setup + solve, as a user calls ``calibrate_batch``), "solve only"
the solver alone on a model, start and scaling built beforehand; both are the
median (and minimum, less sensitive to other load on the machine) of ``--repeats``
rounds in which the solvers run interleaved.

Monte Carlo (``--trials``, default 1024): that many draws of the noise on the paper
problem, fitted (i) in one call of ``jax.jit(jax.vmap(calibrate_batch))``, compiled
beforehand (its compile time reported apart), with the linear loss and with the
robust (Huber) loss, and (ii) by a Python loop of ``least_squares(method="lm")``,
each trial with its own setup (model, start, scaling: jitted once) and the jitted
residual and Jacobian taking the trial's model as an argument (compiled once), in
the same process, the same trials. Reported: trials/s of each, their ratio, and the
largest |Δk| between the vmapped linear fits and scipy's. Results go to
``benchmarks/bench_batch_vs_scipy.json`` (``--trials 0`` skips the Monte Carlo,
``--skip-single`` the single fits, keeping their previous results in the file).

    .venv/bin/python benchmarks/bench_batch_vs_scipy.py [--repeats 15] [--trials 1024]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy
from scipy.optimize import least_squares

import camobs_jax as cj
from camobs_jax import paper
from camobs_jax.pipeline import (
    DEFAULT_SUBSTEPS,
    fit_frame_model,
    frame_model,
    initial_bearings,
    rotation_guess,
)

POINTS = [list(p) for p in paper.POINTS]
SIGMA = 0.316
TOL = 1e-10
HERE = os.path.dirname(os.path.abspath(__file__))


def problems():
    """name -> (tracks, true intrinsics)."""
    out = {}
    sc = cj.paper_scenario(POINTS)
    out["paper"] = sc
    pts, ok = cj.random_scene(jax.random.PRNGKey(1), sc, 4)
    assert bool(ok)
    out["random_scene"] = cj.paper_scenario(np.asarray(pts))
    res = {}
    for i, (name, scenario) in enumerate(out.items()):
        truth = cj.simulate_truth(scenario)
        meas = cj.measure(truth, jax.random.PRNGKey(100 + i), pixel_noise=cj.GaussianNoise(SIGMA))
        res[name] = (meas, np.asarray(truth.intrinsics[0]))
    return res


def run_camobs(tracks):
    res = cj.calibrate_batch(tracks, rtol=TOL, atol=TOL)
    jax.block_until_ready(res.intrinsics)
    return res


def camobs_answer(res):
    return {"intrinsics": np.asarray(res.intrinsics).tolist(),
            "cost": float(0.5 * jnp.sum(res.residuals**2)),
            "num_steps": int(res.num_steps), "successful": bool(res.successful)}


@eqx.filter_jit
def _setup(tracks):
    """The model, start x0 and Jacobi scaling of ``calibrate_batch`` (``pipeline.fit_frame_model``)."""
    model = cj.ReprojectionModel.from_tracks(tracks)
    k0 = rotation_guess(model, tracks.image_size)
    x0 = model.pack(k0, initial_bearings(k0, model))
    col = jnp.sqrt(jnp.sum(model.jacobian(x0) ** 2, axis=0))
    return model, x0, 1.0 / jnp.where(col > 0, col, 1.0)


class ScipyProblem:
    """The residual of ``calibrate_batch``'s fit as NumPy callables for scipy."""

    def __init__(self, tracks):
        model, x0, scale = _setup(tracks)
        self.model, self.x0, self.scale = model, x0, scale
        self._fun = jax.jit(lambda z: model.residuals(x0 + scale * z))
        self._jac = jax.jit(jax.jacfwd(lambda z: model.residuals(x0 + scale * z)))
        self.z0 = np.zeros(x0.shape[0])

    def compile(self):
        jax.block_until_ready(self._fun(jnp.asarray(self.z0)))
        jax.block_until_ready(self._jac(jnp.asarray(self.z0)))

    def fun(self, z):
        return np.asarray(self._fun(jnp.asarray(z)))

    def jac(self, z):
        return np.asarray(self._jac(jnp.asarray(z)))

    def solve(self, method):
        sol = least_squares(self.fun, self.z0, jac=self.jac, method=method, xtol=TOL, ftol=TOL, gtol=TOL,
                            max_nfev=2000)
        x = np.asarray(self.x0) + np.asarray(self.scale) * sol.x
        return {"intrinsics": x[:4].tolist(), "cost": float(sol.cost), "nfev": int(sol.nfev),
                "njev": None if sol.njev is None else int(sol.njev), "status": int(sol.status),
                "message": str(sol.message), "successful": bool(sol.success)}


def bench(tracks, repeats):
    """First calls (with compilation), then ``repeats`` rounds in which the solvers
    run one after another (interleaved, so that other load on the machine hits all
    of them alike): each whole (``warm``: setup + solve, as a user calls it) and its
    solve alone (``solve_only``: the model, start and scaling built beforehand)."""
    rec, calls = {}, {}
    t0 = time.perf_counter()
    res = run_camobs(tracks)
    rec["camobs_lm"] = {**camobs_answer(res), "first_call_s": time.perf_counter() - t0}
    model = frame_model(tracks, 0, DEFAULT_SUBSTEPS)
    fit = functools.partial(fit_frame_model, model, None, tracks.image_size, 200, TOL, TOL)
    calls[("camobs_lm", "warm")] = lambda: camobs_answer(run_camobs(tracks))
    calls[("camobs_lm", "solve_only")] = lambda: camobs_answer(jax.block_until_ready(fit()))
    for method in ("lm", "trf"):
        t0 = time.perf_counter()
        prob = ScipyProblem(tracks)
        prob.compile()
        setup = time.perf_counter() - t0
        t1 = time.perf_counter()
        ans = prob.solve(method)
        rec[f"scipy_{method}"] = {**ans, "first_call_s": setup + time.perf_counter() - t1,
                                  "compile_and_setup_s": setup}

        def again(prob=prob, method=method):
            p = ScipyProblem(tracks)  # setup (model, start, scaling) is part of a call, as in calibrate_batch
            p._fun, p._jac = prob._fun, prob._jac  # ... but reuse the compiled residual and Jacobian
            return p.solve(method)

        calls[(f"scipy_{method}", "warm")] = again
        calls[(f"scipy_{method}", "solve_only")] = functools.partial(prob.solve, method)
    times = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            t0 = time.perf_counter()
            ans = fn()
            times[k].append(time.perf_counter() - t0)
            rec[k[0]].update({n: v for n, v in ans.items() if n in ("intrinsics", "cost")})
    for (name, kind), ts in times.items():
        rec[name].update({f"{kind}_s": float(np.median(ts)), f"{kind}_min_s": float(np.min(ts)),
                          f"{kind}_all_s": ts})
    return rec


def report(name, truth, rec):
    names = cj.INTRINSIC_NAMES
    print(f"\n=== {name}: σ = {SIGMA} px, one noise draw; truth " + " ".join(f"{n}={v:g}" for n, v in zip(names, truth)))
    print("times in s; warm/solve: median [min] of the repeats")
    print(f"{'solver':<14}{'first call':>11}{'warm':>17}{'solve only':>19}" + "".join(f"{n:>12}" for n in names)
          + f"{'cost':>14}  evals/steps")
    for key, r in rec.items():
        steps = f"{r['num_steps']} steps" if "num_steps" in r else f"{r['nfev']} f, {r['njev']} J"
        print(f"{key:<14}{r['first_call_s']:11.3f}{r['warm_s']:9.4f} [{r['warm_min_s']:.4f}]"
              f"{r['solve_only_s']:10.4f} [{r['solve_only_min_s']:.4f}]"
              + "".join(f"{v:12.5f}" for v in r["intrinsics"]) + f"{r['cost']:14.8f}  {steps}")
    ref = rec["camobs_lm"]
    for key in ("scipy_lm", "scipy_trf"):
        r = rec[key]
        d = np.asarray(r["intrinsics"]) - np.asarray(ref["intrinsics"])
        r["intrinsics_minus_camobs"] = d.tolist()
        r["cost_minus_camobs"] = r["cost"] - ref["cost"]
        for kind in ("first_call", "warm", "warm_min", "solve_only", "solve_only_min"):
            r[f"time_ratio_{kind}_scipy_over_camobs"] = r[f"{kind}_s"] / ref[f"{kind}_s"]
        print(f"{key} - camobs: " + " ".join(f"{n} {v:+.1e}" for n, v in zip(names, d))
              + f", cost {r['cost_minus_camobs']:+.1e};  time scipy/camobs: first call "
              f"{r['time_ratio_first_call_scipy_over_camobs']:.2f}, warm "
              f"{r['time_ratio_warm_scipy_over_camobs']:.2f}, solve only "
              f"{r['time_ratio_solve_only_scipy_over_camobs']:.2f}")


# ---------------------------------------------------------------------------------
# Monte Carlo: one vmapped call against a loop of scipy fits


def mc_trials(n_trials: int, seed: int = 2024):
    """``n_trials`` noise draws (σ = SIGMA on every coordinate) on the paper problem,
    as stacked arrays (ts, pixels (B, T, N, 2), omega, mask) and the truth."""
    truth = cj.simulate_truth(cj.paper_scenario(POINTS))
    keys = jax.random.split(jax.random.PRNGKey(seed), n_trials)
    meas = eqx.filter_jit(eqx.filter_vmap(lambda k: cj.measure(truth, k, pixel_noise=cj.GaussianNoise(SIGMA))))(keys)
    arrays = tuple(np.asarray(a) for a in (meas.ts, meas.pixels, meas.omega, meas.mask))
    return arrays, np.asarray(truth.intrinsics[0]), meas.image_size


def vmapped_fit(image_size, loss):
    """``jax.jit(jax.vmap(calibrate_batch))`` over stacked arrays, as the trials'
    intrinsics, std, steps, success and rejected tracks."""

    def one(ts, pixels, omega, mask):
        rec = cj.Recording(ts, pixels, omega, mask, image_size=image_size)
        res = cj.calibrate_batch(rec, rtol=TOL, atol=TOL, loss=loss, throw=False)
        return {"k": res.intrinsics, "std": res.std, "steps": res.num_steps, "ok": res.successful,
                "rejected": res.rejected_tracks}

    return jax.jit(jax.vmap(one))


@jax.jit
def _scipy_fun(z, model, x0, scale):
    return model.residuals(x0 + scale * z)


_scipy_jac = jax.jit(jax.jacfwd(_scipy_fun))


def scipy_loop(arrays, image_size):
    """``least_squares(method="lm")`` trial by trial: each trial's setup (``_setup``:
    model, start, scaling) and solve, the residual and Jacobian jitted once with the
    model as an argument. Returns the intrinsics (B, 4) and successes."""
    ts, pixels, omega, mask = arrays
    ks, ok = np.zeros((pixels.shape[0], 4)), np.zeros(pixels.shape[0], bool)
    for i in range(pixels.shape[0]):
        rec = cj.Recording(ts[i], pixels[i], omega[i], mask[i], image_size=image_size)
        model, x0, scale = _setup(rec)

        def fun(z, model=model, x0=x0, scale=scale):
            return np.asarray(_scipy_fun(jnp.asarray(z), model, x0, scale))

        def jac(z, model=model, x0=x0, scale=scale):
            return np.asarray(_scipy_jac(jnp.asarray(z), model, x0, scale))

        sol = least_squares(fun, np.zeros(x0.shape[0]), jac=jac, method="lm", xtol=TOL, ftol=TOL, gtol=TOL,
                            max_nfev=2000)
        ks[i] = (np.asarray(x0) + np.asarray(scale) * sol.x)[:4]
        ok[i] = sol.success
    return ks, ok


def monte_carlo(n_trials: int, repeats: int):
    """Time ``n_trials`` fits: the vmapped call (linear and Huber loss; compile timed
    apart, then ``repeats`` warm calls) and the scipy loop (compiled on one trial
    first, then ``repeats`` loops, interleaved with the vmapped calls)."""
    arrays, truth, size = mc_trials(n_trials)
    out = {"n_trials": n_trials, "truth": truth.tolist(), "n_frames": int(arrays[1].shape[1]),
           "n_points": int(arrays[1].shape[2]), "sigma_px": SIGMA, "load_avg_before": os.getloadavg()}
    fits, results = {}, {}
    for loss in ("linear", "huber"):
        t0 = time.perf_counter()
        compiled = vmapped_fit(size, loss).lower(*arrays).compile()
        out[f"jax_vmap_{loss}"] = {"compile_s": time.perf_counter() - t0}
        fits[loss] = compiled
    one = tuple(a[:1] for a in arrays)
    t0 = time.perf_counter()
    scipy_loop(one, size)
    out["scipy_lm_loop"] = {"compile_and_first_s": time.perf_counter() - t0}
    times = {"linear": [], "huber": [], "scipy": []}
    for _ in range(repeats):
        for loss, fn in fits.items():
            t0 = time.perf_counter()
            res = jax.block_until_ready(fn(*arrays))
            times[loss].append(time.perf_counter() - t0)
            results[loss] = jax.tree_util.tree_map(np.asarray, res)
        t0 = time.perf_counter()
        ks, ok = scipy_loop(arrays, size)
        times["scipy"].append(time.perf_counter() - t0)
    out["load_avg_after"] = os.getloadavg()
    best = {k: float(np.min(v)) for k, v in times.items()}
    med = {k: float(np.median(v)) for k, v in times.items()}
    for key, name in (("linear", "jax_vmap_linear"), ("huber", "jax_vmap_huber"), ("scipy", "scipy_lm_loop")):
        out[name].update({"time_s": med[key], "time_min_s": best[key], "time_all_s": times[key],
                          "trials_per_s": n_trials / med[key], "trials_per_s_best": n_trials / best[key]})
    for loss in ("linear", "huber"):
        r = results[loss]
        err = r["k"] - truth
        out[f"jax_vmap_{loss}"].update({
            "successful": int(r["ok"].sum()), "max_steps": int(r["steps"].max()), "mean_steps": float(r["steps"].mean()),
            "rmse": np.sqrt(np.mean(err**2, axis=0)).tolist(), "mean_reported_std": r["std"].mean(axis=0).tolist(),
            "trials_with_rejected_tracks": int(np.any(r["rejected"], axis=1).sum()),
            "ratio_trials_per_s_over_scipy": med["scipy"] / med[loss],
            "ratio_best_over_scipy_best": best["scipy"] / best[loss]})
    d = results["linear"]["k"] - ks
    out["scipy_lm_loop"].update({"successful": int(ok.sum()), "rmse": np.sqrt(np.mean((ks - truth) ** 2, axis=0)).tolist()})
    out["max_abs_dk_jax_linear_minus_scipy"] = np.max(np.abs(d), axis=0).tolist()
    dh = (results["huber"]["k"] - results["linear"]["k"]) / results["linear"]["std"]
    out["huber_minus_linear_in_std"] = {"rms": np.sqrt(np.mean(dh**2, axis=0)).tolist(),
                                        "max_abs": np.max(np.abs(dh), axis=0).tolist()}
    return out


def report_mc(mc):
    print(f"\n=== Monte Carlo: {mc['n_trials']} trials of the paper problem, σ = {SIGMA} px "
          f"(load avg before {mc['load_avg_before'][0]:.2f}, after {mc['load_avg_after'][0]:.2f})")
    for name in ("jax_vmap_linear", "jax_vmap_huber", "scipy_lm_loop"):
        r = mc[name]
        extra = (f"compile {r['compile_s']:.1f} s, steps max {r['max_steps']} mean {r['mean_steps']:.1f}, "
                 f"{r['successful']} successful, ratio over scipy {r['ratio_trials_per_s_over_scipy']:.1f}x "
                 f"(best/best {r['ratio_best_over_scipy_best']:.1f}x)") if "compile_s" in r else \
            f"{r['successful']} successful"
        print(f"{name:<16} {r['time_s']:8.3f} s [{r['time_min_s']:.3f}]  {r['trials_per_s']:8.0f} trials/s  {extra}")
    print("max |Δk| JAX linear - scipy lm: " + " ".join(f"{v:.1e}" for v in mc["max_abs_dk_jax_linear_minus_scipy"])
          + "; huber - linear rms in std: " + " ".join(f"{v:.2f}" for v in mc["huber_minus_linear_in_std"]["rms"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="warm calls per solver (median and min reported)")
    ap.add_argument("--trials", type=int, default=1024, help="Monte Carlo trials (0: skip)")
    ap.add_argument("--mc-repeats", type=int, default=3, help="timed Monte Carlo rounds (median and min reported)")
    ap.add_argument("--skip-single", action="store_true", help="skip the single fits (keep their old results)")
    ap.add_argument("--out", default=os.path.join(HERE, "bench_batch_vs_scipy.json"))
    args = ap.parse_args(argv)
    previous = {}
    if os.path.isfile(args.out):
        with open(args.out) as fh:
            previous = json.load(fh)
    out = {"config": {"sigma_px": SIGMA, "tol": TOL, "repeats": args.repeats, "jax": jax.__version__,
                      "scipy": scipy.__version__, "platform": platform.platform(), "cpu_count": os.cpu_count(),
                      "device": str(jax.devices()[0]),
                      "notes": "same residual (ReprojectionModel.residuals), same scaled coordinates and start; "
                               "scipy gets jax.jit residual and jax.jacfwd Jacobian copied to NumPy; "
                               "cost = 0.5 * sum of squared residuals (px^2); first call includes JIT compile"},
           "problems": previous.get("problems", {}) if args.skip_single else {}}
    if "monte_carlo" in previous:
        out["monte_carlo"] = previous["monte_carlo"]
    for name, (tracks, truth) in ({} if args.skip_single else problems()).items():
        rec = bench(tracks, args.repeats)
        report(name, truth, rec)
        out["problems"][name] = {"truth": truth.tolist(), "n_frames": tracks.n_frames,
                                 "n_points": tracks.n_points, "n_residuals": 2 * tracks.n_frames * tracks.n_points,
                                 **rec}
    if args.trials:
        out["monte_carlo"] = monte_carlo(args.trials, args.mc_repeats)
        report_mc(out["monte_carlo"])
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
