"""``camobs-jax export RESULT.json --format opencv|gyroflow|ros|kalibr --out FILE``: a calibration for other programs.

Reads the RESULT.json that ``camobs-jax estimate`` wrote and writes it as OpenCV's
calibration YAML, a Gyroflow lens profile, a ROS camera_info YAML or a Kalibr camchain
(:mod:`camobs_jax._export`, where the conventions are). A result whose status is not
``successful`` is refused unless ``--force``. Exit status 0, or 2 on bad input."""

from __future__ import annotations

from ._io import check_not_input, check_output_file


def register(subparsers) -> None:
    from .._export import FORMATS

    p = subparsers.add_parser("export", help="write an estimate as an OpenCV, Gyroflow, ROS or Kalibr calibration",
                              description=__doc__.splitlines()[0])
    p.add_argument("result", help="RESULT.json written by `camobs-jax estimate`")
    p.add_argument("--format", required=True, choices=FORMATS, dest="fmt",
                   help="opencv: OpenCV calibration YAML; gyroflow: lens profile JSON; ros: camera_info YAML; "
                        "kalibr: camchain YAML")
    p.add_argument("--out", required=True, help="the file to write")
    p.add_argument("--force", action="store_true",
                   help="export a result whose status is not successful (and, for kalibr, drop a radtan k3)")
    p.set_defaults(func=run)


def run(args) -> int:
    from .._export import export_calibration, load_result

    check_output_file(args.out)
    check_not_input(args.out, args.result)
    result = load_result(args.result)
    export_calibration(result, args.fmt, args.out, force=args.force, where=args.result)
    model = (result.get("distortion") or {}).get("model", "none")
    print(f"{args.fmt}: fx={result['fx']:.3f} fy={result['fy']:.3f} u0={result['u0']:.3f} v0={result['v0']:.3f} "
          f"lens {model} status={result['status']} -> {args.out}")
    return 0
