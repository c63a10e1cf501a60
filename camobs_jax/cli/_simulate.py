"""``camobs-jax simulate CONFIG.toml --out RUN.npz``: one configured run."""

from __future__ import annotations

import json

import numpy as np

from ._io import check_output_file


def register(sub):
    p = sub.add_parser("simulate", help="simulate a configured scenario and run the configured estimator on it")
    p.add_argument("config", help="run configuration (TOML; keys in README.md)")
    p.add_argument("--out", required=True, help="output .npz")
    p.set_defaults(func=_main)


def _main(args) -> int:
    from .._config import load_config
    from .._results import RESULTS, result_name
    from .._run import run_config
    from .._version import __version__

    check_output_file(args.out)
    cfg = load_config(args.config)
    res = run_config(cfg)
    sol, meas, truth = res.solution, res.measurements, res.truth
    status = result_name(sol.result)
    with open(args.out, "wb") as fh:   # a handle: np.savez would append ".npz" to other names
        np.savez(
            fh,
            t=np.asarray(meas.ts),
            pixels=np.asarray(meas.pixels_nan()),
            pixels_true=np.asarray(truth.pixels),
            omega=np.asarray(meas.omega),
            state_hat=np.asarray(sol.state),
            intrinsics_hat=np.asarray(sol.intrinsics),
            principal_point_alt_hat=np.asarray(sol.principal_point_alt),
            intrinsics_true=np.asarray(truth.intrinsics),
            output_error=np.asarray(sol.output_error),
            image_size=np.asarray(truth.image_size),
            result=np.asarray(status),
            solver_successful=np.asarray(bool(sol.successful)),
            config=np.asarray(json.dumps(cfg.to_doc())),
            camobs_jax_version=np.asarray(__version__),
        )
    k, kt = np.asarray(sol.intrinsics[-1]), np.asarray(truth.intrinsics[-1])
    names = ("fx", "fy", "u0", "v0")
    print("final  " + "  ".join(f"{n}={a:.3f} (true {b:.3f}, error {a - b:+.3f})" for n, a, b in zip(names, k, kt)))
    print(f"estimator {cfg.observer.TAG}: {status}" + ("" if status == "successful" else f" ({RESULTS[sol.result]})"))
    print(f"wrote {args.out}")
    return 0 if status == "successful" else 1
