"""What a user waits for: a repeated ``camobs-jax estimate`` as a whole process.

A 10 s recording of the paper's motion (30 fps, 8 points, σ = 0.3 px, the gyro at
the frames) is written as a tracks file; then
``camobs-jax estimate TRACKS --method M --out R.json`` runs ``--runs`` times as a
fresh process for each method, with the compilation cache in a fresh folder (the
first run fills it). Printed: the first run, and the median and min of the others,
whole process (import, load, fit, judge, write), beside ``python -c "import
camobs_jax"`` as the floor every command pays; and the ratio of the EKF's median to
the batch fit's in the same run.

    .venv/bin/python benchmarks/bench_estimate_cli.py [--runs 6] [--methods ekf batch]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp

import camobs_jax as cj

K = (710.0, 700.0, 390.0, 290.0)


def recording(path: pathlib.Path) -> None:
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), cj.PaperAngularVelocity(), jnp.zeros((8, 3)))
    pts, ok = cj.random_scene(jax.random.PRNGKey(0), sc, 8)
    truth = cj.simulate_truth(cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), cj.PaperAngularVelocity(), pts))
    cj.save_tracks(str(path), cj.measure(truth, jax.random.PRNGKey(1), pixel_noise=cj.GaussianNoise(0.3)))


def timed(cmd, env) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--methods", nargs="+", default=["ekf", "batch"])
    ap.add_argument("--out", type=pathlib.Path, default=None)
    args = ap.parse_args(argv)
    exe = str(pathlib.Path(sys.executable).with_name("camobs-jax"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        tracks = tmp / "tracks.npz"
        recording(tracks)
        env = dict(os.environ, CAMOBS_JAX_CACHE_DIR=str(tmp / "cache"))
        floor = statistics.median(timed([sys.executable, "-c", "import camobs_jax"], env) for _ in range(3))
        rows = {}
        for m in args.methods:
            ts = [timed([exe, "estimate", str(tracks), "--method", m, "--out", str(tmp / f"{m}.json")], env)
                  for _ in range(args.runs)]
            rows[m] = {"first_s": ts[0], "median_s": statistics.median(ts[1:]), "min_s": min(ts[1:]),
                       "status": json.loads((tmp / f"{m}.json").read_text())["status"]}
            print(f"estimate --method {m:<6} first {ts[0]:6.2f} s   repeated: median {rows[m]['median_s']:5.2f} s, "
                  f"min {rows[m]['min_s']:5.2f} s  ({rows[m]['status']})", flush=True)
        print(f"import camobs_jax alone: {floor:.2f} s (median of 3)")
        if "ekf" in rows and "batch" in rows:
            print(f"ekf / batch (repeated, median): {rows['ekf']['median_s'] / rows['batch']['median_s']:.2f}")
    if args.out:
        args.out.write_text(json.dumps({"import_s": floor, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
