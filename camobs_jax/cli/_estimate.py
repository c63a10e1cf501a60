"""``camobs-jax estimate TRACKS --method M --out RESULT.json``: intrinsics from recorded tracks.

The JSON holds fx, fy, u0, v0, their standard deviations (fx_std, ...; null where
the method gives none), method, status (a result name) and message, plus
method-specific details. Exit status 0 when the estimate is successful, 1 when it
ran but is not to be trusted (the JSON is still written and says why), 2 on bad input."""

from __future__ import annotations

import os

from ._io import check_output_file, write_json


def register(subparsers) -> None:
    from .._estimate import METHODS

    p = subparsers.add_parser("estimate", help="estimate the intrinsics from recorded tracks and gyro",
                              description=__doc__.splitlines()[0])
    p.add_argument("tracks", help="tracks file: .npz (t, omega, pixels, image_size) or .csv")
    p.add_argument("--method", choices=METHODS, default="batch",
                   help="batch: maximum likelihood (default); linear: filtered LS of eq 14-15; observer: the "
                        "recommended online estimator; or any [observer] kind")
    p.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                   help="image size in px (required for CSV; overrides the NPZ's)")
    p.add_argument("--bias", action="store_true", help="batch, ekf: also estimate a constant gyro bias")
    p.add_argument("--time-offset", action="store_true",
                   help="batch: also estimate a constant camera-gyro time offset (frames exposed at t + delta on "
                        "the gyro clock), from the raw gyro stream when the tracks file has one")
    p.add_argument("--loss", choices=("huber", "cauchy", "linear"), default=None,
                   help="batch: robust loss on each track's reprojection error, with outlier tracks rejected "
                        "(default huber); linear: plain maximum likelihood")
    p.add_argument("--pixel-std", type=float, default=None, metavar="S",
                   help="ekf: pixel noise std in px (default: estimated from the tracks' second differences)")
    p.add_argument("--gyro-std", type=float, default=None, metavar="G",
                   help="batch, ekf: gyro noise std per sample in rad/s, modelled in the fit (default: exact gyro)")
    p.add_argument("--initial", nargs=4, type=float, metavar=("FX", "FY", "U0", "V0"),
                   help="initial intrinsics (default: closed form for batch, linear or generic for online)")
    p.add_argument("--bandwidth", type=float, default=None, help="linear: filter corner λ in rad/s (default 2)")
    p.add_argument("--out", required=True, help="result JSON path")
    p.set_defaults(func=run)


def run(args) -> int:
    from .._camera import INTRINSIC_NAMES
    from .._estimate import estimate
    from .._tracks import load_tracks

    check_output_file(args.out)
    rec = load_tracks(args.tracks, image_size=args.image_size)
    res = estimate(rec, args.method, initial=args.initial, bias=args.bias, bandwidth=args.bandwidth,
                   pixel_std=args.pixel_std, gyro_std=args.gyro_std, time_offset=args.time_offset, loss=args.loss)
    out = {"method": res.method}
    for i, name in enumerate(INTRINSIC_NAMES):
        out[name] = float(res.intrinsics[i])
    for i, name in enumerate(INTRINSIC_NAMES):
        out[f"{name}_std"] = None if res.std is None else float(res.std[i])
    out.update(status=res.status, message=None if res.successful else res.message, **res.details,
               n_frames=rec.n_frames, n_points=rec.n_points, image_size=list(rec.image_size),
               has_omega_z=rec.has_omega_z, input=os.path.abspath(args.tracks))
    write_json(args.out, out)
    k = res.intrinsics
    print(f"{args.method}: fx={k[0]:.3f} fy={k[1]:.3f} u0={k[2]:.3f} v0={k[3]:.3f} status={res.status} -> {args.out}")
    if not res.successful:
        print(f"camobs-jax estimate: {res.status}: {res.message}")
    return 0 if res.successful else 1
