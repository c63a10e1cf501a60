"""The pixel EKF under gyro noise it models (issue 8): the paper scene, eq 27 motion,
white pixel noise σ = 0.316 px on every coordinate, white gyro noise σ_g = 0.002 rad/s
per frame-rate sample of ωx, ωy; ``--runs`` runs (default 200). The EKF is given both
σ (``pixel_std``, ``gyro_std``; quadratic interpolation, 1 RK4 step per frame). Its
RMSE at 2 s and 10 s against ``crlb(scene, σ, gyro_std=σ_g, times=...)``, and its
reported std against its RMSE. Writes ``experiments/ekf_gyro_noise.json``.

    PYTHONPATH=. .venv/bin/python experiments/ekf_gyro_noise.py [--runs 200]
"""

import argparse
import json
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import paper

SIGMA, GYRO = float(np.sqrt(paper.EXP1_VARIANCE)), 0.002
TIMES = (2.0, 10.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "ekf_gyro_noise.json"))
    args = ap.parse_args(argv)
    scene = cj.paper_scenario()
    truth = cj.simulate_truth(scene)
    guess = jnp.asarray(paper.GUESS)
    opts = cj.EKFOptions(initial=cj.Intrinsics.of(list(paper.GUESS)), pixel_std=SIGMA, gyro_std=GYRO)

    @eqx.filter_jit
    def run(keys):
        def one(key):
            rec = cj.measure(truth, key, pixel_noise=cj.GaussianNoise(SIGMA), gyro_std=GYRO)
            sol = cj.solve_observer(opts.design(rec), rec, guess, method="scan", interpolation="quadratic",
                                    substeps=1, throw=False)
            return sol.intrinsics, sol.std, sol.successful
        return jax.vmap(one)(keys)

    ks, sd, ok = run(jax.random.split(jax.random.PRNGKey(2002), args.runs))
    ks, sd, ok = np.asarray(ks), np.asarray(sd), np.asarray(ok)
    ts = np.asarray(truth.ts)
    k_true = np.asarray(truth.intrinsics[0])
    bound = cj.crlb(scene, SIGMA, gyro_std=GYRO, times=list(TIMES))
    curve = np.asarray(bound.curve.std)
    out = {"runs": args.runs, "successful": int(ok.sum()), "pixel_std": SIGMA, "gyro_std": GYRO, "at": {}}
    for i, t in enumerate(TIMES):
        f = int(np.argmin(np.abs(ts - t)))
        err = ks[:, f] - k_true
        rmse = np.sqrt(np.mean(err**2, axis=0))
        out["at"][f"{t:g}s"] = {"rmse": rmse.tolist(), "crlb": curve[i].tolist(), "rmse_over_crlb": (rmse / curve[i]).tolist(),
                                "reported_std_over_rmse": (np.sqrt(np.mean(sd[:, f] ** 2, axis=0)) / rmse).tolist()}
        print(f"t = {t:g} s: RMSE {np.round(rmse, 3)}, CRLB {np.round(curve[i], 3)}, ratio {np.round(rmse / curve[i], 3)}, "
              f"std/RMSE {np.round(out['at'][f'{t:g}s']['reported_std_over_rmse'], 3)}")
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
