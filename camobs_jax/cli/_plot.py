"""``camobs-jax plot DIR|RUN.npz``: the standard figures of a sweep, or of one run."""

from __future__ import annotations

import json
import os


def register(sub):
    p = sub.add_parser("plot", help="figures of a sweep directory, or of one RUN.npz of `camobs-jax simulate`")
    p.add_argument("source", help="output directory of `camobs-jax sweep`, or a RUN.npz")
    p.add_argument("--out", default=None, help="figure directory (default: DIR/figures, or beside RUN.npz)")
    p.add_argument("--metric", action="append", default=None,
                   help="sweep: metric to plot against each axis (repeatable; default: converge_time, converged, "
                        "rms_error.fx, rms_error.u0, output_rms, failed)")
    p.add_argument("--select", action="append", default=[], metavar="AXIS=VALUE",
                   help="sweep: fix an axis to one value before plotting (repeatable)")
    p.add_argument("--format", default="png", choices=("png", "pdf", "svg"))
    p.set_defaults(func=_main)


def _parse_select(items) -> dict:
    from .._errors import CamobsInputError

    out = {}
    for item in items:
        axis, sep, value = item.partition("=")
        if not sep or not axis:
            raise CamobsInputError(f"--select needs AXIS=VALUE, got {item!r}")
        try:
            out[axis] = json.loads(value)
        except json.JSONDecodeError:
            out[axis] = value
    return out


def _main(args) -> int:
    from .._errors import CamobsInputError
    from ._io import check_not_input, check_output_dir

    if args.out is not None:
        if os.path.isfile(args.source):   # a sweep folder may take its own figures; a RUN.npz is kept
            stem = os.path.splitext(os.path.basename(args.source))[0]
            check_not_input(args.out, args.source, writes=[f"{stem}_{k}.{args.format}"
                                                           for k in ("intrinsics", "output_errors")])
        check_output_dir(args.out)
    if os.path.isfile(args.source) and args.source.lower().endswith(".npz"):
        if args.select or args.metric:
            raise CamobsInputError("--select and --metric apply to sweep directories, not to a RUN.npz")
        from .. import plotting

        paths = plotting.plot_run_file(args.source, args.out, fmt=args.format)
    else:
        from ..plotting import plot_sweep
        from ..sweeps import load_sweep, select

        ds = load_sweep(args.source)
        selection = _parse_select(args.select)
        if selection:
            ds = select(ds, selection)
        out = args.out if args.out is not None else os.path.join(args.source, "figures")
        paths = plot_sweep(ds, out, name=os.path.basename(os.path.normpath(args.source)), metrics=args.metric,
                           fmt=args.format)
    for p in paths:
        print(f"wrote {p}")
    return 0
