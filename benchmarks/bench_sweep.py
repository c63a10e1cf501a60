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
   of 3, warm), run as the sweep runs it (the group's config, blocks of
   ``_driver.CPU_BLOCK`` trajectories, the driver's compiler options): the sweep's own
   steps (``camobs_jax.pipeline``): simulate (random scene + exact-rotation truth),
   measure, observe (``pipeline.observe``: gain design + the scan observer as
   ``[observer]`` says), metrics (the spec's ``[metrics]``). The sweep's compile time
   is its first chunk less an average chunk (``compile_estimate_s``).

Wall and CPU time (``process_time``, which other processes' load does not inflate) are
both recorded, with the load average: the machine is shared, so ratios in one run are
what counts.

    .venv/bin/python benchmarks/bench_sweep.py [--trajectories 32768]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import resource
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
    load = os.getloadavg()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([exe, "sweep", str(spec), "--out", str(work / "out"), "--no-progress"], env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"camobs-jax sweep failed:\n{r.stdout}\n{r.stderr}")
    timings = json.loads((work / "out" / "timings.json").read_text())
    shutil.rmtree(work)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    later = timings["chunks_run"] - 1
    if later > 0:   # the first chunk traces and compiles the program
        timings["compile_estimate_s"] = timings["first_chunk_s"] - timings["compute_s"] / later
    return {"wall_s": wall, "cpu_s": cpu, "trajectories_per_s": trajectories / wall,
            "cpu_ms_per_trajectory": 1e3 * cpu / trajectories, "load_average_before": load,
            "load_average_after": os.getloadavg()[0], "sweep_timings": timings}


def breakdown(batch: int = 1024) -> dict:
    """The sweep's trajectory (``pipeline.run_metrics``) cut at its stages, each its
    public step: the same config (``spec.group_config``), steps, substeps,
    interpolation, starting pixels and ``[metrics]`` as the sweep runs, each stage in
    the driver's blocks and with its compiler options."""
    import jax
    import numpy as np

    import camobs_jax as cj
    from camobs_jax import pipeline
    from camobs_jax.sweeps import blocked, blocking, compiler_options

    spec = cj.parse_sweep(pipeline.read_toml(SPEC))
    cfg = spec.group_config({})
    platform = jax.devices()[0].platform
    batch, block = blocking(batch, platform)
    opts = compiler_options(platform)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)

    def jit(f):
        return jax.jit(blocked(f, block), compiler_options=opts)

    def sim(k):
        sc, ok = pipeline.build_scenario(cfg, k)
        return cj.simulate_truth(sc), ok

    simulate = jit(sim)
    measure = jit(lambda t, k: pipeline.build_measurements(cfg, t, k))
    observe = jit(lambda m: pipeline.observe(cfg, m))
    metrics = jit(lambda s, t: cj.solution_metrics(s, t, spec.metrics))

    def timed(f, *args):
        out = jax.block_until_ready(f(*args))   # compile
        best, best_cpu = np.inf, np.inf
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(*args))
            best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
        return out, best, best_cpu

    (truth, ok), t_sim, c_sim = timed(simulate, keys)
    meas, t_meas, c_meas = timed(measure, truth, keys)
    sol, t_obs, c_obs = timed(observe, meas)
    _, t_met, c_met = timed(metrics, sol, truth)
    total, total_cpu = t_sim + t_meas + t_obs + t_met, c_sim + c_meas + c_obs + c_met
    return {"batch": batch, "block": block, "devices": 1, "simulate_s": t_sim, "measure_s": t_meas,
            "observe_s": t_obs, "metrics_s": t_met, "total_s": total,
            "cpu_s": {"simulate": c_sim, "measure": c_meas, "observe": c_obs, "metrics": c_met,
                      "total": total_cpu},
            "observer_fraction_cpu": c_obs / total_cpu,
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
    t0, c0 = time.perf_counter(), time.process_time()
    states = numpy_rk4(meas, obs, np.asarray(paper.GUESS))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    agree = float(np.max(np.abs(states - np.asarray(sol.state)) / np.maximum(
        np.max(np.abs(np.asarray(sol.state)), axis=1, keepdims=True), 1e-300)))
    return {"batch": batch, "wall_s": wall, "cpu_s": cpu, "trajectories_per_s": batch / wall,
            "cpu_ms_per_trajectory": 1e3 * cpu / batch, "max_rel_diff_vs_jax": agree}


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
    print(f"breakdown at batch {br['batch']}, one device, blocks of {br['block']} (s): " + ", ".join(
        f"{k[:-2]} {br[k]:.3f}" for k in ("simulate_s", "measure_s", "observe_s", "metrics_s"))
        + "; CPU s: " + ", ".join(f"{k} {v:.2f}" for k, v in br["cpu_s"].items()), flush=True)
    base = numpy_baseline(meas, sol)
    ratio = proc["trajectories_per_s"] / base["trajectories_per_s"]
    cpu_ratio = base["cpu_ms_per_trajectory"] / proc["cpu_ms_per_trajectory"]
    print(f"NumPy RK4 at batch 1024: {base['trajectories_per_s']:.0f} trajectories/s, "
          f"{base['cpu_ms_per_trajectory']:.2f} CPU ms each (agrees with JAX to {base['max_rel_diff_vs_jax']:.1e})")
    print(f"whole-process sweep / NumPy observer: {ratio:.2f}x in wall time; per CPU second "
          f"{cpu_ratio:.2f}x (whole process {proc['cpu_ms_per_trajectory']:.2f} CPU ms a trajectory); "
          f"load average {proc['load_average_before']:.1f} -> {os.getloadavg()[0]:.1f}")
    result = {"whole_process": proc, "breakdown": br, "numpy_rk4": base, "ratio_sweep_over_numpy": ratio,
              "ratio_per_cpu_second": cpu_ratio,
              "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                          "python": platform.python_version()}}
    pathlib.Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
