"""``camobs-jax track VIDEO [--gyro GYRO] --out TRACKS.npz``: tracks from a video file.

Needs the ``video`` extra (``pip install camobs-jax[video]``: OpenCV), and for a
video's own motion track the ``telemetry`` extra. The output is the recorded-tracks
NPZ of ``camobs-jax estimate`` plus the raw gyro stream and where it came from."""

from __future__ import annotations

from ._io import check_not_input, check_output_file


def register(sub):
    p = sub.add_parser("track", help="track features in a video file (or image folder) and attach a gyro log",
                       description=__doc__.splitlines()[0])
    p.add_argument("video", help="a video file OpenCV can decode, or a folder of images (then --fps)")
    p.add_argument("--gyro", default=None,
                   help="gyro log: a CSV t, omega_x, omega_y, omega_z (s, rad/s, camera frame), a Gyroflow .gcsv, or "
                        "a file with telemetry (default: the video's own motion track, read by telemetry-parser)")
    p.add_argument("--out", required=True, help="output tracks .npz")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (required for an image folder; overrides a video's container)")
    p.add_argument("--max-tracks", type=int, default=60, help="tracks alive at one time (default 60)")
    p.add_argument("--max-output-tracks", type=int, default=None,
                   help="keep only this many of the longest tracks (default: all)")
    p.add_argument("--min-track-length", type=int, default=10, help="drop tracks seen in fewer frames (default 10)")
    p.add_argument("--quality", type=float, default=0.01,
                   help="Shi-Tomasi quality level, relative to the best corner (default 0.01)")
    p.add_argument("--min-distance", type=float, default=20.0, help="minimum spacing of tracks in px (default 20)")
    p.add_argument("--fb-threshold", type=float, default=0.5,
                   help="forward-backward error above which a track ends, px (default 0.5)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_main, library_flags={"gyro_csv": "--gyro"})   # track_video's argument


def _main(args) -> int:
    from .._errors import CamobsInputError

    check_not_input(args.out, args.video, *([] if args.gyro is None else [args.gyro]))
    check_output_file(args.out)
    if not args.out.lower().endswith(".npz"):
        raise CamobsInputError(f"--out {args.out!r}: tracks are written as .npz")
    for name in ("max_tracks", "min_track_length"):
        if getattr(args, name) < 2:
            raise CamobsInputError(f"--{name.replace('_', '-')} must be >= 2, got {getattr(args, name)}")
    if args.max_output_tracks is not None and args.max_output_tracks < 4:
        raise CamobsInputError(f"--max-output-tracks must be >= 4 (Assumption 1), got {args.max_output_tracks}")
    if not 0 < args.quality < 1:
        raise CamobsInputError(f"--quality must be in (0, 1), got {args.quality}")
    if not args.min_distance > 0 or not args.fb_threshold > 0:
        raise CamobsInputError("--min-distance and --fb-threshold must be > 0")
    if args.fps is not None and not args.fps > 0:
        raise CamobsInputError(f"--fps must be > 0, got {args.fps}")
    try:
        from ..video import track_video, write_tracks_npz
    except ImportError as err:   # OpenCV is an optional extra
        raise CamobsInputError(str(err)) from None
    try:
        res = track_video(args.video, args.gyro, fps=args.fps, max_tracks=args.max_tracks,
                          min_track_length=args.min_track_length, quality=args.quality,
                          min_distance=args.min_distance, fb_threshold=args.fb_threshold,
                          max_output_tracks=args.max_output_tracks, progress=not args.no_progress)
    except ImportError as err:
        raise CamobsInputError(str(err)) from None
    write_tracks_npz(args.out, res)
    print(res.stats.summary())
    m = res.motion
    camera = " ".join(v for v in (m.get("camera_brand"), m.get("camera_model"), m.get("lens_mode")) if v)
    print(f"gyro: {m.get('gyro_source')} ({m.get('gyro_rate_hz') or 0:.1f} Hz, {m.get('imu_frame')})"
          + (f"; camera: {camera}" if camera else "") + "".join(f"; {n}" for n in m.get("gyro_notes", [])))
    print(f"wrote {args.out} ({res.n_points} tracks, {res.t.shape[0]} frames, {res.gyro_t.shape[0]} gyro samples)")
    return 0
