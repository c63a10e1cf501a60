"""EKF throughput: the JAX ``PixelEKF`` against the NumPy EKF vectorised by hand over runs.

Workload: ``compare_estimators``' timing cell: the paper scenario (10 s at 30 fps, 301
frames, the four points of section 4), white pixel noise σ = 0.316 px with a fresh draw
per run, exact gyro, eq 28's guess; the filter as ``[observer] kind = "ekf"`` runs it
(σ_p = 0.316 px, the gate, one quadratic-interpolated RK4 step per frame, the first
second relinearised: two passes). ``--walk W`` adds a W px/√s random walk on every
intrinsic (experiment 3's model uses 3).

Measured in one process, on the same recordings, float64:

- JAX: ``solve_observer(..., method="scan")``, jitted (batch 1) and ``filter_vmap``-ed
  (batch B) over the runs on their shared time axis, as the NumPy EKF takes it (the
  frame times are not a batched input: the first pass's stop at the relinearisation
  frame is then a real skip, not a select); best of ``--repeats`` warm calls. Also
  compiled with XLA's older CPU fusion emitter (``old emitter``: the jit's
  ``compiler_options={"xla_cpu_use_fusion_emitters": False}``, as the sweeps compile on CPU),
  and, at batch B, that with the runs in chunks of ``--chunk`` (``jax.lax.map(..., batch_size=C)``: a scan
  over chunks, each chunk vmapped; its state, C covariances, stays in the core's cache
  for the whole recording, where the batch's 1024 do not fit), and the times given per
  run (``ts per run``: the first pass then does all the work, masked);
- NumPy: ``tests/_numpy_ekf.py`` (the same filter, structure of arrays with the batch
  last, one ndarray operation per term for the whole batch; tested against the JAX
  filter to 1e-12 in ``tests/test_numpy_ekf.py``); best of ``--repeats`` (1 at batch >= 1024).

It prints µs per frame per run for both (the process's CPU time, or ``--clock wall``) and
their ratio NumPy / JAX, and the largest
relative difference of the intrinsics (every frame, every run). One core is the
comparison the README quotes: ``taskset -c 0 .venv/bin/python benchmarks/bench_ekf.py``.

    .venv/bin/python benchmarks/bench_ekf.py [--batch 1 1024] [--repeats 3] [--walk 0] [--chunk 64]
        [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import camobs_jax as cj  # noqa: E402
from camobs_jax import paper, sweeps  # noqa: E402
from tests._numpy_ekf import NumpyEKF  # noqa: E402

SIGMA = float(np.sqrt(paper.EXP1_VARIANCE))
GUESS = np.array(paper.GUESS)


def recordings(batch: int, seed: int = 123):
    truth = cj.simulate_truth(cj.paper_scenario(paper.POINTS))
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    meas = jax.jit(jax.vmap(lambda k: cj.measure(truth, k, pixel_noise=cj.GaussianNoise(SIGMA))))(keys)
    return eqx.tree_at(lambda m: m.ts, meas, truth.ts)   # one shared time axis


def options(walk: float) -> dict:
    return dict(pixel_std=SIGMA, sample_period=1 / 30, intrinsics_walk=(walk,) * 4, relinearise_at=1.0,
                measures_omega_z=False)


# The clock (``--clock``): the process's CPU time by default. On a shared machine the wall
# clock also counts the time other processes held the core (the runs here are single-core:
# ``taskset -c 0``); the CPU time counts this process's work only, its threads together.
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = CLOCKS["cpu"]


def _best(fn, repeats):
    out = jax.block_until_ready(fn())
    best = np.inf
    for _ in range(repeats):
        t0 = clock()
        out = jax.block_until_ready(fn())
        best = min(best, clock() - t0)
    return best, out


# XLA's older CPU fusion emitter, the sweeps' CPU options: the EKF's loop fusions run faster
# with it (same results to round-off).
OLD_EMITTER = sweeps.compiler_options("cpu")


def _compiled(fn, *args, compiler_options=None):
    """``fn(*args)`` jitted with these XLA options (the arrays traced, the rest static)."""
    dyn, static = eqx.partition(args, eqx.is_array)
    f = jax.jit(lambda d: fn(*eqx.combine(d, static)), compiler_options=compiler_options).lower(dyn).compile()
    return lambda: f(dyn)


def bench(batch: int, meas_all, walk: float, repeats: int, chunk: int) -> dict:
    opts = options(walk)
    meas = jax.tree_util.tree_map(lambda a: a[:batch] if a.ndim and a.shape[0] == meas_all.pixels.shape[0] else a,
                                  meas_all)
    guess = jnp.asarray(GUESS)

    def solve(m):
        return cj.solve_observer(cj.PixelEKF(**opts), m, guess, method="scan", substeps=1,
                                 interpolation="quadratic", throw=False).intrinsics

    chunked_s = None
    if batch == 1:
        one = jax.tree_util.tree_map(lambda a: a[0] if a.ndim and a.shape[0] == 1 else a, meas)
        f = eqx.filter_jit(solve)
        t0 = time.perf_counter()
        jax.block_until_ready(f(one))
        compile_s = time.perf_counter() - t0
        jax_s, k_jax = _best(lambda: f(one), repeats)
        k_jax = np.asarray(k_jax)[None]
        old_s, k_old = _best(_compiled(solve, one, compiler_options=OLD_EMITTER), repeats)
        assert np.allclose(np.asarray(k_old)[None], k_jax, rtol=1e-12)
    else:
        vm = eqx.tree_at(lambda m: m.ts, meas, jnp.broadcast_to(meas.ts, (batch,) + meas.ts.shape))

        def solve_shared(m, ts):
            return solve(eqx.tree_at(lambda r: r.ts, m, ts))

        shared = eqx.filter_jit(eqx.filter_vmap(solve_shared, in_axes=(eqx.if_array(0), None)))
        t0 = time.perf_counter()
        jax.block_until_ready(shared(vm, meas.ts))
        compile_s = time.perf_counter() - t0
        jax_s, k_jax = _best(lambda: shared(vm, meas.ts), repeats)
        k_jax = np.asarray(k_jax)
        old_s, k_old = _best(_compiled(eqx.filter_vmap(solve_shared, in_axes=(eqx.if_array(0), None)), vm, meas.ts,
                                       compiler_options=OLD_EMITTER), repeats)
        assert np.allclose(np.asarray(k_old), k_jax, rtol=1e-12)
        per_run = eqx.filter_jit(eqx.filter_vmap(solve, in_axes=(eqx.if_array(0),)))
        per_run_s, k_per_run = _best(lambda: per_run(vm), repeats)
        assert np.array_equal(np.asarray(k_per_run), k_jax) or np.allclose(k_per_run, k_jax, rtol=1e-12)
        if 1 < chunk < batch:
            def chunked(m, ts):
                return jax.lax.map(lambda one: solve_shared(one, ts), m, batch_size=chunk)

            chunked_s, k_chunked = _best(_compiled(chunked, vm, meas.ts, compiler_options=OLD_EMITTER), repeats)
            assert np.allclose(np.asarray(k_chunked), k_jax, rtol=1e-12)
    args = [np.asarray(a) for a in (meas.ts, meas.pixels, meas.omega, meas.mask)]
    ekf = NumpyEKF(batch, int(args[1].shape[2]), **opts)
    np_s, ref = _best(lambda: ekf.run(*args, GUESS, substeps=1, interpolation="quadratic"),
                      1 if batch >= 1024 else repeats)
    k_np = ref["mean"][:, :, 8:12]
    n_frames = int(args[0].shape[0])
    us = lambda s: 1e6 * s / (batch * n_frames)
    per_run_us = us(per_run_s) if batch > 1 else None
    chunked_us = None if chunked_s is None else us(chunked_s)
    best_s = min(s for s in (jax_s, old_s, chunked_s) if s is not None)
    return {"batch": batch, "frames": n_frames, "jax_compile_s": compile_s, "jax_s": jax_s, "numpy_s": np_s,
            "jax_us_per_frame": us(jax_s), "jax_ts_per_run_us_per_frame": per_run_us,
            "jax_old_emitter_us_per_frame": us(old_s),
            "chunk": chunk, "jax_chunked_old_emitter_us_per_frame": chunked_us,
            "numpy_over_jax_best": np_s / best_s,
            "numpy_us_per_frame": us(np_s), "numpy_over_jax": np_s / jax_s,
            "max_rel_diff": float(np.max(np.abs(k_jax - k_np) / np.max(np.abs(k_np), axis=1, keepdims=True)))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--walk", type=float, default=0.0, help="random walk on each intrinsic (px/√s)")
    ap.add_argument("--clock", choices=tuple(CLOCKS), default="cpu",
                    help="cpu: the process's CPU time (default; robust to other load), wall: elapsed time")
    ap.add_argument("--chunk", type=int, default=64, help="also run the batch in chunks of this many runs (0: not)")
    ap.add_argument("--out", type=pathlib.Path, help="write the rows as JSON")
    args = ap.parse_args(argv)
    global clock
    clock = CLOCKS[args.clock]
    meas = recordings(max(args.batch))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"EKF, paper scene, 301 frames, walk {args.walk} px/√s; jax {jax.__version__} {jax.default_backend()}, "
          f"numpy {np.__version__}, {cores} of {os.cpu_count()} cores ({platform.processor() or platform.machine()}), "
          f"{args.clock} time, load {os.getloadavg()[0]:.1f}")
    chunks = f"+chunks {args.chunk}"
    print(f"{'batch':>6} {'compile s':>9} {'JAX µs/frame':>12} {'old emitter':>11} {chunks:>10} {'ts per run':>10} "
          f"{'NumPy µs/frame':>14} {'NumPy/JAX':>9} {'/best':>6} {'max rel diff':>12}")
    rows = []
    for b in args.batch:
        r = bench(b, meas, args.walk, args.repeats, args.chunk)
        rows.append(r)

        def cell(x, fmt=".2f"):
            return "-" if x is None else format(x, fmt)

        print(f"{b:>6} {r['jax_compile_s']:>9.1f} {r['jax_us_per_frame']:>12.2f} {r['jax_old_emitter_us_per_frame']:>11.2f} "
              f"{cell(r['jax_chunked_old_emitter_us_per_frame']):>10} {cell(r['jax_ts_per_run_us_per_frame']):>10} "
              f"{r['numpy_us_per_frame']:>14.2f} {r['numpy_over_jax']:>9.1f} {r['numpy_over_jax_best']:>6.1f} "
              f"{r['max_rel_diff']:>12.1e}", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"walk": args.walk, "cores": cores, "jax": jax.__version__, "clock": args.clock,
                                        "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
