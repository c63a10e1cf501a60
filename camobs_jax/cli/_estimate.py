"""``camobs-jax estimate TRACKS --method M --out RESULT.json``: intrinsics from recorded tracks.

The JSON holds fx, fy, u0, v0, their standard deviations (fx_std, ...; null where
the method gives none), method, status (a result name) and message, the adequacy
check (does the fit explain the tracks?), the identification table, plus
method-specific details. Exit status 0 when the estimate is successful, 1 when it
ran but is not to be trusted (the JSON is still written and says why: for
``model_mismatch`` the likely causes, most evident first), 2 on bad input."""

from __future__ import annotations

import argparse
import os

from ._io import check_not_input, check_output_file, same_file, write_json


def _gyro_std(text: str):
    if text == "estimate":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (rad/s) or 'estimate', got {text!r}") from None


def _export_spec(text: str):
    from .._export import FORMATS

    fmt, sep, path = text.partition(":")
    if not sep or not path or fmt not in FORMATS:
        raise argparse.ArgumentTypeError(f"expected FORMAT:FILE with FORMAT one of {', '.join(FORMATS)}, got {text!r}")
    return fmt, path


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
    p.add_argument("--bias", action=argparse.BooleanOptionalAction, default=None,
                   help="batch, ekf: estimate a constant gyro bias (default: on when the tracks file carries a raw "
                        "gyro stream, as `camobs-jax track` writes; --no-bias turns it off)")
    p.add_argument("--time-offset", action=argparse.BooleanOptionalAction, default=None,
                   help="batch: estimate a constant camera-gyro time offset (frames exposed at t + delta on the gyro "
                        "clock), from the raw gyro stream when the tracks file has one (default: on with a raw "
                        "stream; --no-time-offset turns it off)")
    p.add_argument("--imu-rotation", default=None, metavar="R",
                   help="the gyro's axes: 'identity' (camera frame, x right, y down, z forward; the default, but "
                        "'auto' for a gyro read from a camera's telemetry by `track`), 'auto' "
                        "(search the 24 signed axis permutations by the data, then refine), an axis string as "
                        "Gyroflow's IMU orientation ('zxY': camera x = imu z, ...; lower case negates) or nine "
                        "numbers R_ci row by row (omega_camera = R_ci omega_imu)")
    p.add_argument("--loss", choices=("huber", "cauchy", "linear"), default=None,
                   help="batch: robust loss on each track's reprojection error, with outlier tracks rejected "
                        "(default huber); linear: plain maximum likelihood")
    p.add_argument("--pixel-std", type=float, default=None, metavar="S",
                   help="batch, ekf: pixel noise std in px (default: estimated; the batch fit's adequacy check then "
                        "judges the residual against it)")
    p.add_argument("--gyro-std", type=_gyro_std, default=None, metavar="G",
                   help="batch, ekf: gyro noise std per sample in rad/s, modelled in the fit, or 'estimate' (batch) "
                        "(default: exact gyro)")
    p.add_argument("--distortion", choices=("none", "kb4", "radtan"), default="none",
                   help="batch: the lens, estimated with the intrinsics: none (the paper's pinhole, default), kb4 "
                        "(Kannala-Brandt, OpenCV fisheye, Gyroflow opencv_fisheye) or radtan (OpenCV's k1 k2 p1 p2 "
                        "k3, ROS plumb_bob)")
    p.add_argument("--rolling-shutter", action="store_true",
                   help="batch: estimate a rolling shutter's readout time (rows exposed top to bottom; the frame "
                        "time is the top row's)")
    p.add_argument("--square-pixels", action="store_true",
                   help="batch: one focal length, fy = fx (OpenCV's CALIB_FIX_ASPECT_RATIO at 1): what lets a "
                        "pan-only recording identify the focal length")
    p.add_argument("--fix", default="", metavar="LIST",
                   help="batch: hold parameters at their start, a comma list of focal_length (at --initial's or "
                        "--prior's), principal_point (at --initial's or the image centre), distortion (the --prior's coefficients), readout (the --prior's "
                        "frame_readout_time, or --readout)")
    p.add_argument("--readout", type=float, default=None, metavar="S",
                   help="batch: a rolling shutter's readout time in s, the start of --rolling-shutter or the value "
                        "that --fix readout holds (default: the --prior's, where it has one)")
    p.add_argument("--max-track-duration", type=float, default=None, metavar="S",
                   help="batch: cut each track into pieces of at most S seconds, each with its own bearing, for a "
                        "camera that also moves slowly (a drone, a hand): the drift between pieces is then not "
                        "taken for rotation (default: whole tracks, the paper's model)")
    p.add_argument("--initial", nargs=4, type=float, metavar=("FX", "FY", "U0", "V0"),
                   help="initial intrinsics (default: closed form for batch, linear or generic for online)")
    p.add_argument("--bandwidth", type=float, default=None, help="linear: filter corner λ in rad/s (default 2)")
    p.add_argument("--prior", metavar="FILE",
                   help="start from a calibration: an OpenCV YAML (cv2.FileStorage), a Gyroflow lens profile or a "
                        "RESULT.json, scaled to the tracks' image size; its lens model (kb4, radtan) and coefficients "
                        "are fitted from there unless --distortion says otherwise")
    p.add_argument("--export", action="append", type=_export_spec, default=[], metavar="FORMAT:FILE",
                   help="also write the calibration as opencv, gyroflow, ros or kalibr (repeatable; as `camobs-jax "
                        "export`; only a successful estimate is written)")
    p.add_argument("--out", required=True, help="result JSON path")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (shown after 1 s)")
    # cj.estimate's arguments whose flag is not their name (errors name the flag)
    p.set_defaults(func=run, library_flags={"initial_readout": "--readout", "initial_distortion": "--prior"})


def identification_table(res) -> str:
    """The estimates with their std and whether the recording identifies them."""
    rows = [f"  {'':<16} {'estimate':>12} {'std':>10}  identified"]
    for name, row in res.details.get("identification", {}).items():
        std = "-" if row["std"] is None else f"{row['std']:.4g}"
        rows.append(f"  {name:<16} {row['value']:>12.6g} {std:>10}  {'yes' if row['identified'] else 'NO'}")
    return "\n".join(rows)


def run(args) -> int:
    from .._camera import INTRINSIC_NAMES
    from .._estimate import estimate
    from .._tracks import load_tracks

    check_output_file(args.out)
    check_not_input(args.out, args.tracks, args.prior)
    for i, (_, path) in enumerate(args.export):
        check_output_file(path, "--export")
        check_not_input(path, args.tracks, args.prior, what="--export")
        if any(same_file(path, other) for other in [args.out] + [p for _, p in args.export[:i]]):
            from .._errors import CamobsInputError

            raise CamobsInputError(f"--export {path!r} is written twice (as --out or another --export); give each "
                                   "output its own file")
    initial, distortion, initial_distortion, prior = args.initial, args.distortion, None, None
    if args.prior is not None:
        from .._errors import CamobsInputError
        from .._export import prior_start, read_prior

        if args.initial is not None:
            raise CamobsInputError("--prior and --initial both give the start; give one")
        prior = read_prior(args.prior)
    rec = load_tracks(args.tracks, image_size=args.image_size)
    from .._tracks import tracks_metadata

    meta = tracks_metadata(args.tracks)
    imu_rotation = args.imu_rotation
    if imu_rotation is None:   # telemetry's IMU axes are not the camera's: search them
        imu_rotation = "auto" if meta.get("gyro_source") == "telemetry" else "identity"
    readout = args.readout
    if prior is not None:
        prior = prior.scaled_to(rec.image_size)
        initial, distortion, initial_distortion = prior_start(prior, args.distortion, args.method)
        if readout is None and prior.readout is not None and (args.rolling_shutter or "readout" in args.fix):
            readout = prior.readout
    res = estimate(rec, args.method, initial=initial, bias=args.bias, bandwidth=args.bandwidth,
                   pixel_std=args.pixel_std, gyro_std=args.gyro_std, time_offset=args.time_offset, loss=args.loss,
                   imu_rotation=imu_rotation, distortion=distortion,
                   rolling_shutter=args.rolling_shutter, initial_distortion=initial_distortion,
                   max_track_duration=args.max_track_duration, square_pixels=args.square_pixels, fix=args.fix,
                   initial_readout=readout, progress=not args.no_progress)
    out = {"method": res.method}
    for i, name in enumerate(INTRINSIC_NAMES):
        out[name] = float(res.intrinsics[i])
    for i, name in enumerate(INTRINSIC_NAMES):
        out[f"{name}_std"] = None if res.std is None else float(res.std[i])
    out.update(status=res.status, message=None if res.successful else res.message, **res.details,
               n_frames=rec.n_frames, n_points=rec.n_points, image_size=list(rec.image_size),
               has_omega_z=rec.has_omega_z, input=os.path.abspath(args.tracks))
    if prior is not None:
        out["prior"] = prior.to_dict()
    for key in ("camera_brand", "camera_model", "lens_mode", "gyro_source", "imu_frame", "gyro_notes"):
        if meta.get(key):
            out[key] = meta[key]
    write_json(args.out, out)
    k = res.intrinsics
    print(f"{args.method}: fx={k[0]:.3f} fy={k[1]:.3f} u0={k[2]:.3f} v0={k[3]:.3f} status={res.status} -> {args.out}")
    print(identification_table(res))
    ad = res.details.get("adequacy")
    if ad is not None:
        print(f"  adequacy: residual {ad['ratio']:.3g}x the tracks' noise ({ad['noise_std']:.3g} px), "
              f"threshold {ad['threshold']:.3g}x: {ad['status']}")
    if not res.successful:
        print(f"camobs-jax estimate: {res.status}: {res.message}")
    _export(args, res)
    return 0 if res.successful else 1


def _export(args, res) -> None:
    """``--export``: the RESULT.json just written, in each format asked for; an estimate
    that is not successful is not exported (``camobs-jax export --force`` can)."""
    from .._export import export_calibration, load_result

    result = load_result(args.out) if args.export and res.successful else None
    for fmt, path in args.export:
        if result is None:
            print(f"camobs-jax estimate: not exported to {path}: the estimate is {res.status}; `camobs-jax export "
                  f"{args.out} --format {fmt} --out {path} --force` writes it anyway")
            continue
        export_calibration(result, fmt, path, where=args.out)
        print(f"  exported {fmt} -> {path}")
