"""``camobs-jax estimate``: intrinsics from a recorded tracks file (NPZ or CSV).

    camobs-jax estimate TRACKS --method batch|linear|observer [--image-size W H]
                        [--bias] [--initial FX FY U0 V0] --out RESULT.json

The JSON holds fx, fy, u0, v0, their standard deviations (fx_std, ...; null where
the method gives none), method, status, iterations and residual_rms, plus
method-specific details. Exit status 0 when the estimate succeeded, 1 when it ran
but did not converge (the JSON is still written), 2 on bad input."""

from __future__ import annotations

import json
import os

import jax.numpy as jnp
import numpy as np

from ._batch import calibrate_batch, result_name
from ._camera import INTRINSIC_NAMES
from ._errors import CamobsInputError
from ._io import Tracks, load_tracks, tracks_to_measurements
from ._linear import DEFAULT_BANDWIDTH, calibrate_linear
from ._scene import COLLINEAR_TOL, assumption_1_margin

METHODS = ("batch", "linear", "observer")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "estimate", help="estimate the intrinsics from recorded tracks and gyro",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("tracks", help="tracks file: .npz (t, omega, pixels, image_size) or .csv")
    p.add_argument("--method", choices=METHODS, default="batch",
                   help="batch: maximum likelihood (default); linear: filtered LS of eq 14-15; "
                        "observer: the paper's observer with the recommended gain")
    p.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                   help="image size in px (required for CSV; overrides the NPZ's)")
    p.add_argument("--bias", action="store_true", help="batch: also estimate a constant gyro bias")
    p.add_argument("--initial", nargs=4, type=float, metavar=("FX", "FY", "U0", "V0"),
                   help="initial intrinsics (default: closed form for batch, linear or generic for observer)")
    p.add_argument("--bandwidth", type=float, default=None,
                   help=f"linear: filter corner λ in rad/s (default {DEFAULT_BANDWIDTH})")
    p.add_argument("--out", required=True, help="result JSON path")
    p.set_defaults(func=run)


def _floats(x) -> list[float]:
    return [float(v) for v in np.asarray(x).reshape(-1)]


def _intrinsics_fields(k, std=None) -> dict:
    out = {name: float(v) for name, v in zip(INTRINSIC_NAMES, _floats(k))}
    for i, name in enumerate(INTRINSIC_NAMES):
        out[f"{name}_std"] = None if std is None else float(np.asarray(std)[i])
    return out


def _json_safe(obj):
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


def estimate_batch(tracks: Tracks, *, bias: bool = False, initial=None) -> dict:
    res = calibrate_batch(tracks, estimate_gyro_bias=bias, initial_intrinsics=initial)
    ok = bool(res.successful)
    out = {"method": "batch", **_intrinsics_fields(res.intrinsics, res.std),
           "status": "successful" if ok else result_name(res.result),
           "iterations": int(res.num_steps), "residual_rms": float(res.residual_rms),
           "noise_std": float(res.noise_std), "covariance": np.asarray(res.covariance).tolist(),
           "initial": _floats(res.initial_intrinsics)}
    if bias:
        n_b = 3 if tracks.has_omega_z else 2
        out["gyro_bias"] = _floats(res.gyro_bias)[:n_b]
        out["gyro_bias_std"] = _floats(np.sqrt(np.diag(np.asarray(res.full_covariance))[-n_b:]))
    return out


def estimate_linear(tracks: Tracks, *, bandwidth: float = DEFAULT_BANDWIDTH) -> dict:
    res = calibrate_linear(tracks, bandwidth=bandwidth)
    if bool(res.successful):
        status = "successful"
    elif not bool(res.valid) and result_name(res.result) == "successful":
        status = "invalid_theta"  # solved, but 1/fx or 1/fy came out non-positive
    else:
        status = result_name(res.result)
    return {"method": "linear", **_intrinsics_fields(res.intrinsics),
            "status": status, "iterations": 0, "residual_rms": float(res.residual_rms),
            "residual_units": "px/s (filtered regression)",
            "principal_point_alt": _floats(res.principal_point_alt), "bandwidth": float(bandwidth)}


def plausible(k, image_size) -> bool:
    """A guess the observer may start from: finite, f within (0.05, 20) image widths,
    principal point inside the image."""
    k = np.asarray(k, float)
    w, h = image_size
    return bool(np.all(np.isfinite(k)) and 0.05 * w < k[0] < 20 * w and 0.05 * w < k[1] < 20 * w
                and 0 <= k[2] <= w and 0 <= k[3] <= h)


def observer_guess(tracks: Tracks) -> tuple[np.ndarray, str]:
    """The observer's start: the linear estimate when plausible, else the generic
    (f = image width, principal point = image centre)."""
    w, h = tracks.image_size
    lin = calibrate_linear(tracks)
    if bool(lin.successful) and plausible(lin.intrinsics, tracks.image_size):
        return np.asarray(lin.intrinsics, float), "linear"
    return np.array([w, w, w / 2, h / 2], float), "generic"


def estimate_observer(tracks: Tracks, *, initial=None) -> dict:
    """Run the paper's observer (recommended gain, ``_gains.recommended_observer``).

    It starts at the first frame with at least 4 tracks and follows the tracks seen
    there (its points 1..N); tracks that start later are not used. Any of them,
    point 1 included, may drop out and return (see ``Fang2011Observer``)."""
    from ._gains import recommended_observer
    from ._solve import solve_observer

    mask, px = np.asarray(tracks.mask), np.asarray(tracks.pixels)
    # The first frame whose seen tracks satisfy Assumption 1 (N >= 4, not collinear).
    start = next((k for k in range(mask.shape[0]) if mask[k].sum() >= 4
                  and assumption_1_margin(px[k][mask[k]]) >= COLLINEAR_TOL), None)
    if start is None:
        raise CamobsInputError("observer: no frame has 4 or more tracks that are not collinear (Assumption 1)")
    sel = np.nonzero(mask[start])[0]
    meas = tracks_to_measurements(tracks)
    meas = type(meas)(meas.ts[start:], meas.pixels[start:, sel], meas.omega[start:],
                      meas.mask[start:, sel], meas.image_size)
    if initial is None:
        guess, source = observer_guess(tracks)
    else:
        guess, source = np.asarray(initial, float), "given"
    guess = jnp.asarray(guess)
    obs = recommended_observer(meas, guess)
    sol = solve_observer(obs, meas, guess, throw=False)
    k = np.asarray(sol.intrinsics[-1])
    ok = bool(sol.successful) and bool(np.all(np.isfinite(k)))
    sane = ok and plausible(k, tracks.image_size)
    err = np.asarray(sol.output_error)
    rms = float(np.sqrt(np.nanmean(err**2))) if np.any(np.isfinite(err)) else float("nan")
    return {"method": "observer", **_intrinsics_fields(k),
            "status": "successful" if sane else ("implausible" if ok else (
                "non_finite" if bool(sol.successful) else result_name(sol.result))),
            "iterations": int(sol.num_steps), "residual_rms": rms,
            "residual_units": "px (output error y - ŷ)",
            "initial": _floats(guess), "initial_source": source,
            "start_time": float(meas.ts[0]), "tracks_used": [int(tracks.track_ids[i]) + 1 for i in sel]}


def estimate(tracks: Tracks, method: str, *, bias: bool = False, initial=None,
             bandwidth: float = DEFAULT_BANDWIDTH) -> dict:
    """The result dictionary of ``camobs-jax estimate`` for loaded tracks."""
    if bias and method != "batch":
        raise CamobsInputError("--bias is only available with --method batch")
    if method == "batch":
        out = estimate_batch(tracks, bias=bias, initial=initial)
    elif method == "linear":
        if initial is not None:
            raise CamobsInputError("--initial has no effect with --method linear (it is closed form)")
        out = estimate_linear(tracks, bandwidth=bandwidth)
    elif method == "observer":
        out = estimate_observer(tracks, initial=initial)
    else:
        raise CamobsInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    out["n_frames"] = tracks.n_frames
    out["n_tracks"] = tracks.n_tracks
    out["image_size"] = list(tracks.image_size)
    out["has_omega_z"] = tracks.has_omega_z
    return out


def run(args) -> int:
    if args.bias and args.method != "batch":
        raise CamobsInputError("--bias is only available with --method batch")
    if args.bandwidth is not None and args.method != "linear":
        raise CamobsInputError("--bandwidth is only available with --method linear")
    if args.bandwidth is not None and not (np.isfinite(args.bandwidth) and args.bandwidth > 0):
        raise CamobsInputError(f"--bandwidth must be a finite number > 0 rad/s, got {args.bandwidth}")
    if args.initial is not None and (not np.all(np.isfinite(args.initial)) or min(args.initial[:2]) <= 0):
        raise CamobsInputError(f"--initial must be finite with positive focal lengths, got {args.initial}")
    tracks = load_tracks(args.tracks, image_size=args.image_size)
    bandwidth = DEFAULT_BANDWIDTH if args.bandwidth is None else args.bandwidth
    out = estimate(tracks, args.method, bias=args.bias, initial=args.initial, bandwidth=bandwidth)
    out["input"] = os.path.abspath(args.tracks)
    with open(args.out, "w") as fh:
        json.dump(_json_safe(out), fh, indent=2)
    k = [out[n] for n in INTRINSIC_NAMES]
    print(f"{args.method}: fx={k[0]:.3f} fy={k[1]:.3f} u0={k[2]:.3f} v0={k[3]:.3f} "
          f"status={out['status']} -> {args.out}")
    return 0 if out["status"] == "successful" else 1
