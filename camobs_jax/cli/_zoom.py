"""``camobs-jax zoom TRACKS --out ZOOM.json``: piecewise-constant intrinsics of a zooming recording.

Fits fx(t), fy(t), u0(t), v0(t) by the batch fit on each constant segment
(:func:`camobs_jax.calibrate_zoom`): the transitions given by ``--breakpoints`` (±
``--guard`` s) or detected from ``--window`` s fits. The JSON holds the status, the
transitions, each segment's intrinsics with their std and adequacy verdict, and the
per-frame fx(t) ... with ``in_transition``. Exit status 0 when successful (every
segment explained and identified), 1 when it ran but is not (the JSON says why), 2
on bad input."""

from __future__ import annotations

import argparse

from ._io import check_not_input, check_output_file, write_json


def _times(text: str):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected times in s separated by commas (e.g. 2.2,5.6), got {text!r}") \
            from None


def register(subparsers) -> None:
    from .._zoom import CHANGE_Z, DEFAULT_GUARD, DEFAULT_WINDOW

    p = subparsers.add_parser("zoom", help="fit a zooming recording: intrinsics constant between transitions",
                              description=__doc__.splitlines()[0])
    p.add_argument("tracks", help="tracks file: .npz (t, omega, pixels, image_size) or .csv")
    p.add_argument("--breakpoints", type=_times, default=None, metavar="T1,T2,...",
                   help="the transitions' times (s), strictly increasing; '' fits one constant segment (default: "
                        "detect them)")
    p.add_argument("--guard", type=float, default=DEFAULT_GUARD, metavar="S",
                   help=f"with --breakpoints: frames within S s of a breakpoint are the transition (default {DEFAULT_GUARD:g})")
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW, metavar="S",
                   help=f"detection: window length in s (default {DEFAULT_WINDOW:g})")
    p.add_argument("--stride", type=float, default=None, metavar="S", help="detection: window step in s (default "
                                                                         "half the window)")
    p.add_argument("--change-z", type=float, default=CHANGE_Z, metavar="Z",
                   help=f"detection: a jump of more than Z combined std between windows is a change (default {CHANGE_Z:g})")
    p.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                   help="image size in px (required for CSV; overrides the NPZ's)")
    p.add_argument("--pixel-std", type=float, default=None, metavar="S",
                   help="pixel noise std in px (default: estimated)")
    p.add_argument("--bias", action="store_true", help="estimate a constant gyro bias in each segment")
    p.add_argument("--out", required=True, help="result JSON path")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from .._tracks import load_tracks
    from .._zoom import calibrate_zoom

    check_output_file(args.out)
    check_not_input(args.out, args.tracks)
    rec = load_tracks(args.tracks, image_size=args.image_size)
    options = {"pixel_std": args.pixel_std, "estimate_gyro_bias": args.bias or None}
    if args.breakpoints is None:
        res = calibrate_zoom(rec, window=args.window, stride=args.stride, change_z=args.change_z, **options)
    else:
        res = calibrate_zoom(rec, breakpoints=args.breakpoints, guard=args.guard, **options)
    out = dict(res.to_dict(), input=args.tracks, n_frames=rec.n_frames, n_points=rec.n_points,
               image_size=list(rec.image_size))
    write_json(args.out, out)
    print(f"zoom: {len(res.segments)} segment(s), transitions {np.round(res.transitions, 3).tolist()} s, "
          f"status={res.status} -> {args.out}")
    for s in res.segments:
        k, e = s.intrinsics, s.std
        print(f"  {s.start:8.3f} - {s.stop:8.3f} s  fx={k[0]:.2f}±{e[0]:.2f} fy={k[1]:.2f}±{e[1]:.2f} "
              f"u0={k[2]:.2f}±{e[2]:.2f} v0={k[3]:.2f}±{e[3]:.2f}  {s.status}")
    for r in res.reasons:
        print(f"camobs-jax zoom: {r}")
    return 0 if res.successful else 1
