"""``camobs-jax tune SPEC.toml --out DIR``: gradient-based gain tuning."""

from __future__ import annotations

import os

from ._io import check_not_input, check_output_dir, write_json

WRITES = ("tuned.toml", "report.json", "tune.png")   # into --out


def register(sub):
    p = sub.add_parser("tune", help="tune an estimator's gains by gradient descent on simulated runs",
                       description="Tune the [observer]'s gains (Adam on the reverse-mode gradient of a "
                                   "time-weighted relative intrinsic error over random scenes and noise "
                                   "draws). Writes DIR/tuned.toml (a runnable simulate config), "
                                   "DIR/report.json and DIR/tune.png.")
    p.add_argument("spec", help="tune spec (TOML): a simulate config plus a [tune] table (keys in README.md)")
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_main)


def _main(args) -> int:
    from .. import plotting
    from .._tune import config_toml, load_tune_spec, report, tune

    check_not_input(args.out, args.spec, writes=WRITES)
    check_output_dir(args.out)
    spec = load_tune_spec(args.spec)          # validate before any compute
    os.makedirs(args.out, exist_ok=True)
    res = tune(spec, progress=not args.no_progress)
    header = (f"Tuned by camobs-jax tune from {args.spec} ({res.n_train} training runs, best of "
              f"{len(res.losses) - 1} Adam steps at step {res.best_step}).\n"
              f"Run it: camobs-jax simulate {os.path.join(args.out, 'tuned.toml')} --out run.npz")
    with open(os.path.join(args.out, "tuned.toml"), "w") as fh:
        fh.write(config_toml(res.doc, header))
    write_json(os.path.join(args.out, "report.json"), report(res, spec))
    plotting.save_tune_figure(res, os.path.join(args.out, "tune.png"))
    line = f"training loss {res.train_before:.4g} -> {res.train_after:.4g}"
    if res.held_out_before is not None:
        line += f"; held-out loss {res.held_out_before:.4g} -> {res.held_out_after:.4g}"
    print(line)
    print(f"wrote {args.out}/tuned.toml, report.json and tune.png")
    return 0
