"""``camobs-jax simulate CONFIG.toml --out RUN.npz``."""

import numpy as np

from ._config import load_config
from ._run import run_config


def register(sub):
    p = sub.add_parser("simulate", help="simulate a configured scenario and run the observer on it")
    p.add_argument("config", help="run configuration (TOML; keys in README.md)")
    p.add_argument("--out", required=True, help="output .npz")
    p.set_defaults(func=_main)


def _main(args) -> int:
    cfg = load_config(args.config)
    res = run_config(cfg)
    sol, meas, truth = res.solution, res.measurements, res.truth
    if not bool(sol.successful):
        print(f"camobs-jax simulate: solver failed: {sol.result}")
    np.savez(
        args.out,
        t=np.asarray(meas.ts),
        pixels=np.asarray(meas.pixels),
        pixels_true=np.asarray(truth.pixels),
        omega=np.asarray(meas.omega),
        state_hat=np.asarray(sol.state),
        intrinsics_hat=np.asarray(sol.intrinsics),
        principal_point_alt_hat=np.asarray(sol.principal_point_alt),
        intrinsics_true=np.asarray(truth.intrinsics),
        output_error=np.asarray(sol.output_error),
        image_size=np.asarray(truth.image_size),
        solver_successful=np.asarray(bool(sol.successful)),
    )
    k, kt = np.asarray(sol.intrinsics[-1]), np.asarray(truth.intrinsics[-1])
    names = ("fx", "fy", "u0", "v0")
    print("final  " + "  ".join(f"{n}={a:.3f} (true {b:.3f})" for n, a, b in zip(names, k, kt)))
    print(f"wrote {args.out}")
    return 0 if bool(sol.successful) else 1
