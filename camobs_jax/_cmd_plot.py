"""``camobs-jax plot DIR``: standard figures of a sweep."""


def register(sub):
    p = sub.add_parser("plot", help="figures of a sweep directory (metric vs axis, heat maps, histograms)")
    p.add_argument("sweep_dir", help="output directory of `camobs-jax sweep`")
    p.add_argument("--out", default=None, help="figure directory (default: SWEEP_DIR/figures)")
    p.add_argument("--metric", action="append", default=None,
                   help="metric to plot against each axis (repeatable; default: converge_time, "
                        "rms_error.fx, rms_error.u0, diverged)")
    p.add_argument("--format", default="png", choices=("png", "pdf", "svg"))
    p.set_defaults(func=_main)


def _main(args) -> int:
    from .plotting_sweep import plot_sweep

    paths = plot_sweep(args.sweep_dir, args.out, metrics=args.metric, fmt=args.format)
    for p in paths:
        print(f"wrote {p}")
    return 0
