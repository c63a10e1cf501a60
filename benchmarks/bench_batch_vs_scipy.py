"""Batch calibration: optimistix Levenberg-Marquardt (``calibrate_batch``) against
``scipy.optimize.least_squares`` on the same problem, in one process.

Both minimise the same residual vector: ``ReprojectionModel.residuals`` of
``camobs_jax._batch`` (observed minus predicted pixels over all frames, unknowns
fx, fy, u0, v0 and one bearing per track), in the same Jacobi-scaled coordinates
x = x0 + scale·z from the same start x0 (``rotation_guess`` + first-frame
bearings), exactly as ``calibrate_batch`` sets them up. For scipy the residual and
its Jacobian (``jax.jacfwd``) are ``jax.jit``-compiled JAX functions whose results
are copied to NumPy on every call; scipy runs MINPACK's LM (``method="lm"``) and
its trust-region reflective method (``method="trf"``), with xtol = ftol = gtol =
1e-10 (optimistix: rtol = atol = 1e-10, the ``calibrate_batch`` defaults; the two
libraries' stopping rules differ, so the final costs are compared, not step counts).

Problems: the paper scenario (780×582, eq 26 intrinsics, eq 27 motion, 10 s at
30 fps, the 4 points of the tests) and one random 4-point scene with the same
camera, each with one draw of white Gaussian pixel noise of std 0.316 px on every
coordinate; gyro exact.

Times are wall-clock on this machine: "first call" includes JIT compilation (and,
for scipy, building the model and compiling residual + Jacobian); "warm" is a
whole later call (setup + solve, as a user calls ``calibrate_batch``), "solve only"
the solver alone on a model, start and scaling built beforehand; both are the
median (and minimum, less sensitive to other load on the machine) of ``--repeats``
rounds in which the solvers run interleaved. Results go to
``benchmarks/bench_batch_vs_scipy.json``.

    .venv/bin/python benchmarks/bench_batch_vs_scipy.py [--repeats 15]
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
from camobs_jax import _batch, _paper
from camobs_jax._batch import ReprojectionModel, calibrate_batch, initial_bearings, rotation_guess

POINTS = [list(p) for p in _paper.POINTS]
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


def run_optimistix(tracks):
    res = calibrate_batch(tracks, rtol=TOL, atol=TOL)
    jax.block_until_ready(res.intrinsics)
    return res


def optimistix_answer(res):
    return {"intrinsics": np.asarray(res.intrinsics).tolist(),
            "cost": float(0.5 * jnp.sum(res.residuals**2)),
            "num_steps": int(res.num_steps), "successful": bool(res.successful)}


@eqx.filter_jit
def _setup(tracks):
    """The model, start x0 and Jacobi scaling of ``calibrate_batch`` (``_batch._fit``)."""
    model = ReprojectionModel.from_tracks(tracks)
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
    res = run_optimistix(tracks)
    rec["optimistix_lm"] = {**optimistix_answer(res), "first_call_s": time.perf_counter() - t0}
    model = _batch._build_model(tracks, 0, _batch.DEFAULT_SUBSTEPS)
    fit = functools.partial(_batch._fit, model, None, tracks.image_size, 200, TOL, TOL)
    calls[("optimistix_lm", "warm")] = lambda: optimistix_answer(run_optimistix(tracks))
    calls[("optimistix_lm", "solve_only")] = lambda: optimistix_answer(jax.block_until_ready(fit()))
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
    ref = rec["optimistix_lm"]
    for key in ("scipy_lm", "scipy_trf"):
        r = rec[key]
        d = np.asarray(r["intrinsics"]) - np.asarray(ref["intrinsics"])
        r["intrinsics_minus_optimistix"] = d.tolist()
        r["cost_minus_optimistix"] = r["cost"] - ref["cost"]
        for kind in ("first_call", "warm", "warm_min", "solve_only", "solve_only_min"):
            r[f"time_ratio_{kind}_scipy_over_optimistix"] = r[f"{kind}_s"] / ref[f"{kind}_s"]
        print(f"{key} - optimistix: " + " ".join(f"{n} {v:+.1e}" for n, v in zip(names, d))
              + f", cost {r['cost_minus_optimistix']:+.1e};  time scipy/optimistix: first call "
              f"{r['time_ratio_first_call_scipy_over_optimistix']:.2f}, warm "
              f"{r['time_ratio_warm_scipy_over_optimistix']:.2f}, solve only "
              f"{r['time_ratio_solve_only_scipy_over_optimistix']:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="warm calls per solver (median and min reported)")
    ap.add_argument("--out", default=os.path.join(HERE, "bench_batch_vs_scipy.json"))
    args = ap.parse_args(argv)
    out = {"config": {"sigma_px": SIGMA, "tol": TOL, "repeats": args.repeats, "jax": jax.__version__,
                      "scipy": scipy.__version__, "platform": platform.platform(), "cpu_count": os.cpu_count(),
                      "device": str(jax.devices()[0]),
                      "notes": "same residual (ReprojectionModel.residuals), same scaled coordinates and start; "
                               "scipy gets jax.jit residual and jax.jacfwd Jacobian copied to NumPy; "
                               "cost = 0.5 * sum of squared residuals (px^2); first call includes JIT compile"},
           "problems": {}}
    for name, (tracks, truth) in problems().items():
        rec = bench(tracks, args.repeats)
        report(name, truth, rec)
        out["problems"][name] = {"truth": truth.tolist(), "n_frames": tracks.n_frames,
                                 "n_points": tracks.n_points, "n_residuals": 2 * tracks.n_frames * tracks.n_points,
                                 **rec}
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
