"""Whole-job throughput: ``camobs-jax sweep`` as a process against a NumPy RK4 observer.

Workload: 32768 paper-scenario trajectories, a fresh random 4-point scene each
(``[scene] n_points = 4``), noise off, the paper's diagonal form with the example
gains (``gains = "example"``), RK4 with 10 substeps per frame, 10 s at 30 fps
(``benchmarks/sweep_32768.toml``).

Measured in one run, on this machine:

1. the whole process ``camobs-jax sweep SPEC --out DIR`` (import, compilation,
   scene drawing, simulation, observer, metrics, writing), wall clock, with a fresh
   compilation cache;
2. the baseline: the hand-vectorised NumPy RK4 observer of ``bench_observer.py``
   (same steps, stage times, interpolation and vector field) at batch 1024 on the
   same workload (1024 of the same random scenes), trajectories per second;
3. a breakdown at batch 1024 on one device, each stage jitted and timed alone (min
   of 3, warm): the sweep's own steps (``camobs_jax.pipeline``): simulate (random
   scene + exact-rotation truth), measure, observe (``pipeline.observe``: gain design
   + the scan observer as ``[observer]`` says), metrics (the spec's ``[metrics]``).

    .venv/bin/python benchmarks/bench_sweep.py [--trajectories 32768]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
SPEC = HERE / "sweep_32768.toml"


def _spec_text(trajectories: int) -> str:
    return SPEC.read_text().replace("trajectories = 32768", f"trajectories = {trajectories}")


def whole_process(trajectories: int) -> dict:
    work = pathlib.Path(tempfile.mkdtemp(prefix="camobs_bench_"))
    spec = work / "spec.toml"
    spec.write_text(_spec_text(trajectories))
    env = dict(os.environ, CAMOBS_JAX_CACHE_DIR=str(work / "cache"))
    exe = shutil.which("camobs-jax", path=str(pathlib.Path(sys.executable).parent)) or "camobs-jax"
    t0 = time.perf_counter()
    r = subprocess.run([exe, "sweep", str(spec), "--out", str(work / "out"), "--no-progress"], env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"camobs-jax sweep failed:\n{r.stdout}\n{r.stderr}")
    timings = json.loads((work / "out" / "timings.json").read_text())
    shutil.rmtree(work)
    return {"wall_s": wall, "trajectories_per_s": trajectories / wall, "sweep_timings": timings}


def breakdown(batch: int = 1024) -> dict:
    """The sweep's trajectory (``pipeline.run_metrics``) cut at its stages, each its
    public step: the same steps, substeps, interpolation and starting pixels as the
    sweep runs, and the spec's own ``[metrics]``."""
    import jax
    import numpy as np

    import camobs_jax as cj
    from camobs_jax import pipeline

    spec = cj.parse_sweep(pipeline.read_toml(SPEC))
    cfg = pipeline.traced_numbers(cj.parse_config(spec.doc))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)

    @jax.jit
    def simulate(keys):
        def one(k):
            sc, ok = pipeline.build_scenario(cfg, k)
            return cj.simulate_truth(sc), ok
        return jax.vmap(one)(keys)

    @jax.jit
    def measure(truth, keys):
        return jax.vmap(lambda t, k: pipeline.build_measurements(cfg, t, k))(truth, keys)

    @jax.jit
    def observe(meas):
        return jax.vmap(lambda m: pipeline.observe(cfg, m))(meas)

    @jax.jit
    def metrics(sol, truth):
        return jax.vmap(lambda s, t: cj.solution_metrics(s, t, spec.metrics))(sol, truth)

    def timed(f, *args):
        out = jax.block_until_ready(f(*args))   # compile
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            best = min(best, time.perf_counter() - t0)
        return out, best

    (truth, ok), t_sim = timed(simulate, keys)
    meas, t_meas = timed(measure, truth, keys)
    sol, t_obs = timed(observe, meas)
    _, t_met = timed(metrics, sol, truth)
    total = t_sim + t_meas + t_obs + t_met
    return {"batch": batch, "devices": 1, "simulate_s": t_sim, "measure_s": t_meas, "observe_s": t_obs,
            "metrics_s": t_met, "total_s": total, "non_observer_fraction_of_observe": (total - t_obs) / t_obs,
            "trajectories_per_s_one_device": batch / total}, (meas, sol, truth)


def numpy_baseline(meas, sol, batch: int = 1024) -> dict:
    """The NumPy RK4 of bench_observer.py on the same recordings and gains."""
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(HERE))
    from bench_observer import numpy_rk4

    import camobs_jax as cj
    from camobs_jax import paper
    from camobs_jax.pipeline import EXAMPLE_K_OUTPUT, EXAMPLE_K_PARAM

    obs = cj.Fang2011Observer(jnp.full((batch, 6), EXAMPLE_K_OUTPUT),
                           jnp.broadcast_to(jnp.diag(jnp.asarray(EXAMPLE_K_PARAM)), (batch, 6, 6)))
    import equinox as eqx

    meas = eqx.tree_at(lambda m: m.ts, meas, meas.ts[0])   # one shared time axis, as bench_observer's
    t0 = time.perf_counter()
    states = numpy_rk4(meas, obs, np.asarray(paper.GUESS))
    wall = time.perf_counter() - t0
    agree = float(np.max(np.abs(states - np.asarray(sol.state)) / np.maximum(
        np.max(np.abs(np.asarray(sol.state)), axis=1, keepdims=True), 1e-300)))
    return {"batch": batch, "wall_s": wall, "trajectories_per_s": batch / wall, "max_rel_diff_vs_jax": agree}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=32768)
    ap.add_argument("--out", default=str(HERE / "bench_sweep.json"))
    args = ap.parse_args()
    import camobs_jax  # noqa: F401  (float64)

    print(f"whole process: camobs-jax sweep of {args.trajectories} trajectories ...", flush=True)
    proc = whole_process(args.trajectories)
    print(f"  {proc['wall_s']:.1f} s, {proc['trajectories_per_s']:.0f} trajectories/s", flush=True)
    br, (meas, sol, truth) = breakdown()
    print("breakdown at batch 1024, one device (s): " + ", ".join(
        f"{k[:-2]} {br[k]:.3f}" for k in ("simulate_s", "measure_s", "observe_s", "metrics_s")), flush=True)
    base = numpy_baseline(meas, sol)
    ratio = proc["trajectories_per_s"] / base["trajectories_per_s"]
    print(f"NumPy RK4 at batch 1024: {base['trajectories_per_s']:.0f} trajectories/s "
          f"(agrees with JAX to {base['max_rel_diff_vs_jax']:.1e})")
    print(f"whole-process sweep / NumPy observer: {ratio:.2f}x")
    result = {"whole_process": proc, "breakdown": br, "numpy_rk4": base, "ratio_sweep_over_numpy": ratio,
              "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                          "python": platform.python_version()}}
    pathlib.Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
