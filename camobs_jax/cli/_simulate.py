"""``camobs-jax simulate CONFIG.toml --out RUN.npz``: one configured run, judged against its truth.

A simulation knows the truth, so its status is not the estimator's alone: the run is
``successful`` (exit 0) only when the estimator reports ``successful`` *and* its final
estimate of each of fx, fy, u0, v0 is within ``TRUTH_TOLERANCE`` (1 %) of the true
value at the last frame (relative error ``|estimate - truth| / |truth|``, as
``_metrics.relative_error``). A run that ends further off is ``off_truth`` (exit 1),
whatever the estimator says of itself; an estimator that failed keeps its own status
(exit 1). The estimator's own status is printed on its own line."""

from __future__ import annotations

import json

import numpy as np

from ._io import check_not_input, check_output_file

# The final estimate must be within this fraction of the truth, on every intrinsic.
TRUTH_TOLERANCE = 0.01
OFF_TRUTH = "off_truth"


def register(sub):
    p = sub.add_parser(
        "simulate", help="simulate a configured scenario, run the configured estimator on it and judge it against the truth",
        description="Simulate a configured scenario and run the configured estimator on it. The status is "
                    f"'successful' (exit 0) only when the estimator succeeded and its final fx, fy, u0, v0 are "
                    f"each within {100 * TRUTH_TOLERANCE:g} % of the truth; '{OFF_TRUTH}' (exit 1) when they are not; "
                    "the estimator's own failure status (exit 1) when it failed; exit 2 on bad input.")
    p.add_argument("config", help="run configuration (TOML; keys in README.md)")
    p.add_argument("--out", required=True, help="output .npz (never the config itself)")
    p.set_defaults(func=_main)


def truth_verdict(estimator_status: str, estimate, truth) -> tuple[str, np.ndarray, str]:
    """(status, relative errors (4,), one-line explanation) of a final ``estimate``
    against ``truth`` (both [fx, fy, u0, v0]); NaN counts as off."""
    from .._camera import INTRINSIC_NAMES
    from .._metrics import relative_error

    rel = np.asarray(relative_error(np.asarray(estimate, float)[None], np.asarray(truth, float)[None]), float)[0]
    bad = ~(rel <= TRUTH_TOLERANCE)
    worst = int(np.nanargmax(np.where(np.isnan(rel), np.inf, rel)))
    each = ", ".join(f"{n} {100 * r:.3g} %" for n, r in zip(INTRINSIC_NAMES, rel))
    if not bad.any():
        why = f"within {100 * TRUTH_TOLERANCE:g} % of the truth (largest error {100 * rel[worst]:.3g} %, {INTRINSIC_NAMES[worst]})"
    else:
        why = (f"NOT within {100 * TRUTH_TOLERANCE:g} % of the truth: {INTRINSIC_NAMES[worst]} off by "
               f"{100 * rel[worst]:.3g} % ({each})")
    if estimator_status != "successful":
        return estimator_status, rel, why
    return ("successful" if not bad.any() else OFF_TRUTH), rel, why


def _main(args) -> int:
    from .._config import load_config
    from .._results import RESULTS, result_name
    from .._run import run_config
    from .._version import __version__

    check_not_input(args.out, args.config)
    check_output_file(args.out)
    cfg = load_config(args.config)
    res = run_config(cfg)
    sol, meas, truth = res.solution, res.measurements, res.truth
    own = result_name(sol.result)
    k, kt = np.asarray(sol.intrinsics[-1]), np.asarray(truth.intrinsics[-1])
    status, rel, why = truth_verdict(own, k, kt)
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
            result=np.asarray(own),
            solver_successful=np.asarray(bool(sol.successful)),
            status=np.asarray(status),
            relative_error=rel,
            config=np.asarray(json.dumps(cfg.to_doc())),
            camobs_jax_version=np.asarray(__version__),
        )
    names = ("fx", "fy", "u0", "v0")
    print("final  " + "  ".join(f"{n}={a:.3f} (true {b:.3f}, error {a - b:+.3f})" for n, a, b in zip(names, k, kt)))
    if own == "successful":
        # The estimator's own verdict, in words that do not read as the run's status.
        print(f"estimator {cfg.observer.TAG}: no solver failure (its own status; it does not know the truth)")
    else:
        print(f"estimator {cfg.observer.TAG}: {own} ({RESULTS[sol.result]})")
    print(f"vs truth: {why}")
    print(f"status: {status}")
    print(f"wrote {args.out}")
    return 0 if status == "successful" else 1
