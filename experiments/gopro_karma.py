"""The real GoPro HERO5 Black clip end to end: MP4 -> tracks -> calibration.

``tests/data/gopro-karma/karma.mp4`` (12 s, 854x480 at 29.97 fps, GPMF gyro at
397.5 Hz, stabilisation off, FOV "Medium", on a Karma drone; no ground truth):

1. ``camobs-jax track karma.mp4`` with no other input (the gyro from the file's
   telemetry, the camera named from it);
2. the coarse sync (``camobs_jax._sync``): the offset, its correlation curve;
3. ``camobs-jax estimate --distortion kb4 --rolling-shutter`` (IMU rotation ``auto``,
   the default for telemetry) on the whole clip, on its first 6 s and on its last 6 s,
   and whether the halves agree within their combined std; the same with one focal
   length (``--square-pixels``: a pan carries no fy information), and with the lens of
   the clip's FOV mode held (``--prior`` the HERO5 Black Medium profile ``--fix
   distortion``);
4. beside: OpenCV's ``calibrateRotatingCamera`` on homographies of the same tracks,
   and the three HERO5 Black Gyroflow profiles (tests/data) scaled to 854x480 — a
   reference of scale (they disagree with each other), not a truth.

Writes ``experiments/gopro_karma.json``, ``gopro_karma_sync.png`` (the sync),
``gopro_karma_frame.png`` (a frame with its tracks, undistorted by the clip's FOV
mode's profile) and ``gopro_karma_estimates.png`` (every fit's estimates with their
std), and prints a table. What it cannot determine is said in the JSON's ``limits``.

    PYTHONPATH=. .venv/bin/python experiments/gopro_karma.py [--work runs/karma] [--tracks 100]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from _opencv import rotating_camera  # noqa: E402

import camobs_jax as cj  # noqa: E402
from camobs_jax.cli import main as cli  # noqa: E402

CLIP = os.path.join(ROOT, "tests", "data", "gopro-karma", "karma.mp4")
PROFILES = os.path.join(ROOT, "tests", "data", "gyroflow-lens-profiles")
NAMES = ("fx", "fy", "u0", "v0")


def half(rec, lo: float, hi: float):
    """The recording's frames in [lo, hi] s (tracks seen there), with the whole gyro log."""
    ts = np.asarray(rec.ts)
    keep = (ts >= lo) & (ts <= hi)
    px = np.asarray(rec.pixels_nan())[keep]
    return cj.recording_from_arrays(ts[keep], np.asarray(rec.omega)[keep], px, rec.image_size,
                                    gyro_t=np.asarray(rec.gyro_t), gyro=np.asarray(rec.gyro))


def estimate(tracks: str, out: str, extra=(), reuse: bool = False):
    if reuse and os.path.exists(out):   # a result of an earlier run on the same tracks
        with open(out) as fh:
            return {**json.load(fh), "rc": None, "seconds": None}
    t0 = time.perf_counter()
    rc = cli(["estimate", tracks, "--out", out, "--distortion", "kb4", "--rolling-shutter", *extra])
    with open(out) as fh:
        res = json.load(fh)
    res["rc"], res["seconds"] = rc, time.perf_counter() - t0
    return res


MEDIUM = os.path.join(PROFILES, "GoPro_HERO5_Black_Medium_EIS-Y_2.7k_16by9_2704x1520-29.97fps.json")
# The fits, each on the whole clip and its halves: the command; with one focal
# length (the pan carries no fy); and with the clip's own FOV mode's lens profile held.
CONFIGS = {
    "free": (),
    "square pixels": ("--square-pixels",),
    "medium lens held": ("--square-pixels", "--prior", MEDIUM, "--fix", "distortion"),
}
SUMMARY_KEYS = ("status", "rc", "fx", "fy", "u0", "v0", "fx_std", "fy_std", "u0_std", "v0_std", "readout",
                "readout_std", "time_offset", "time_offset_std", "imu_rotation", "imu_rotation_description",
                "gyro_bias", "distortion",
                "identification", "residual_rms", "message", "seconds", "camera_model", "tracks_split",
                "constraints")


def summary(res: dict) -> dict:
    f = {k: res.get(k) for k in SUMMARY_KEYS}
    search = res.get("imu_rotation_search") or {}
    f["identified_camera_axes"] = search.get("identified_camera_axes")
    f["identified"] = sorted(n for n, row in (res.get("identification") or {}).items() if row.get("identified"))
    if res.get("readout") is not None and res.get("time_offset") is not None:
        # The offset of the middle row, comparable with a by-eye alignment that has no shutter model.
        f["mid_frame_offset"] = res["time_offset"] + 0.5 * res["readout"]
    return f


def cross_prediction(fit: dict, path: str) -> dict | None:
    """How well a half's calibration predicts the other half's tracks from the gyro
    alone: every shared parameter of ``fit`` held (intrinsics, lens, readout, clock
    offset, IMU rotation, gyro bias), only the bearings fitted (``calibrate_batch``
    with ``fix`` everything), robust as the fits themselves. Returns the residual RMS
    over the tracks kept and how many were kept, or None when ``fit`` has no IMU
    rotation or lens to predict with."""
    if fit.get("imu_rotation") is None or not fit.get("distortion"):
        return None
    rec = cj.load_tracks(path)
    r = np.asarray(fit["imu_rotation"], float)
    bias = np.zeros(3)
    bias[: len(fit.get("gyro_bias") or [])] = fit.get("gyro_bias") or []
    gyro = np.asarray(rec.gyro, float)[:, :3] - bias
    held = ["focal_length", "principal_point", "distortion"]
    rho = fit.get("readout") or 0.0
    if rho:
        held.append("readout")
    res = cj.calibrate_batch(rec, gyro_t=np.asarray(rec.gyro_t), gyro=gyro, imu_rotation=r,
                             initial_intrinsics=[fit[n] for n in NAMES], distortion=fit["distortion"]["model"],
                             initial_distortion=fit["distortion"]["coefficients"], initial_readout=rho,
                             initial_time_offset=fit.get("time_offset") or 0.0, fix=tuple(held), loss="huber",
                             throw=False)
    kept = int(np.sum(~np.asarray(res.rejected_tracks)))
    return {"residual_rms_px": float(res.residual_rms), "tracks_kept": kept, "tracks": int(rec.n_points)}


def halves_agreement(a: dict, b: dict) -> dict:
    """(first - last) / combined std for every row both halves estimate, and which of
    them both call identified: the must-show compares those."""
    z, both = {}, sorted(set(a["identified"]) & set(b["identified"]))
    ta, tb = a.get("identification") or {}, b.get("identification") or {}
    for n in sorted(set(ta) & set(tb)):
        sa, sb = ta[n].get("std"), tb[n].get("std")
        if sa and sb and np.isfinite(sa) and np.isfinite(sb) and not ta[n].get("held"):
            z[n] = (ta[n]["value"] - tb[n]["value"]) / float(np.hypot(sa, sb))
    worst = max((abs(z[n]) for n in both if n in z), default=None)
    return {"z": z, "identified_in_both": both, "max_abs_z_identified": worst,
            "agree_within_3": None if worst is None else bool(worst <= 3.0)}


def profiles(size):
    out = {}
    for name in sorted(os.listdir(PROFILES)):
        if not name.endswith(".json"):
            continue
        with open(os.path.join(PROFILES, name)) as fh:
            d = json.load(fh)
        cw, ch = d["calib_dimension"]["w"], d["calib_dimension"]["h"]
        m = np.asarray(d["fisheye_params"]["camera_matrix"], float)
        sx, sy = size[0] / cw, size[1] / ch
        out[name.removesuffix(".json")] = {"fx": m[0, 0] * sx, "fy": m[1, 1] * sy, "u0": m[0, 2] * sx,
                                           "v0": m[1, 2] * sy, "k": d["fisheye_params"]["distortion_coeffs"],
                                           "readout_ms": d.get("frame_readout_time")}
    return out


def sync_figure(rec, sync, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from camobs_jax.pipeline import (
        axis_evidence,
        flow_rotations,
        image_speed,
        mean_rate_norm,
        mean_rate_vector,
    )

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 3.8))
    a.plot(1e3 * sync.lags, sync.curve, lw=1)
    a.axvline(1e3 * sync.offset, color="C3", ls="--", label=f"coarse offset {1e3 * sync.offset:.1f} ms")
    a.set_xlabel("clock offset δ (ms): frames exposed at t + δ on the gyro clock")
    a.set_ylabel("correlation of image speed and gyro rate")
    a.legend(loc="lower center")
    tm, speed = image_speed(rec)
    ts = np.asarray(rec.ts)
    rate = mean_rate_norm(rec, ts[:-1] + sync.offset, ts[1:] + sync.offset)
    ok = np.isfinite(speed)
    scale = float(np.sum(speed[ok] * rate[ok]) / np.sum(rate[ok] ** 2))   # px per rad (a focal length)
    b.plot(tm, speed, lw=1, label="median track speed (px/s)")
    b.plot(tm, scale * rate, lw=1, label=f"|mean gyro rate over the interval at t + δ| × {scale:.0f} px/rad")
    b.set_xlabel("frame time t (s)")
    b.set_ylabel("image speed (px/s)")
    b.set_yscale("log")
    b.legend(loc="upper right", fontsize=8)
    # Per axis: the camera's rotation rate the tracks show (eq 9's rotational columns,
    # focal guessed as half the width) against the gyro axis the regression maps to it.
    ev = axis_evidence(rec, sync.offset)
    flow = flow_rotations(rec) / np.diff(ts)[:, None]
    gyro = mean_rate_vector(rec, ts[:-1] + sync.offset, ts[1:] + sync.offset)
    for cam, colour in zip(range(3), ("C0", "C1", "C2")):
        j = int(np.argmax(np.abs(ev.t[:, cam])))
        mutual = int(np.argmax(np.abs(ev.t[j]))) == cam and abs(ev.t[j, cam]) > 50
        sign = np.sign(ev.t[j, cam])
        label = (f"camera {'xyz'[cam]}: tracks; dashed {'-' if sign < 0 else ''}gyro {'xyz'[j]} (t = "
                 f"{ev.t[j, cam]:.0f})" if mutual else f"camera {'xyz'[cam]}: tracks (no gyro axis stands out)")
        c.plot(tm, flow[:, cam], color=colour, lw=1.2, label=label)
        if mutual:
            c.plot(tm, sign * gyro[:, j], color=colour, lw=0.8, ls="--")
    c.set_xlabel("frame time t (s)")
    c.set_ylabel("camera rotation rate (rad/s)")
    c.set_xlim(max(float(ts[0]), float(ts[-1]) - 2.0), float(ts[-1]))
    c.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def frame_figure(rec, path, t_frame: float | None = None):
    """A frame of the clip with its tracks, as recorded and undistorted through the
    HERO5 Black Medium profile (the clip's FOV mode; a reference lens, not this clip's
    calibration): how strong the lens is, and where the tracks are."""
    import cv2

    plt = _plt()
    ts = np.asarray(rec.ts)
    k = int(np.argmin(np.abs(ts - (ts[-1] - 1.0 if t_frame is None else t_frame))))
    cap = cv2.VideoCapture(CLIP)
    cap.set(cv2.CAP_PROP_POS_FRAMES, k)
    ok, bgr = cap.read()
    cap.release()
    if not ok:
        return None
    img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    with open(MEDIUM) as fh:
        prof = json.load(fh)
    cw, ch = prof["calib_dimension"]["w"], prof["calib_dimension"]["h"]
    w, h = rec.image_size
    m = np.asarray(prof["fisheye_params"]["camera_matrix"], float)
    kk = np.array([[m[0, 0] * w / cw, 0, w / 2.0], [0, m[1, 1] * h / ch, h / 2.0], [0, 0, 1]])
    d = np.asarray(prof["fisheye_params"]["distortion_coeffs"], float)
    und = cv2.fisheye.undistortImage(img, kk, d, Knew=kk)
    px = np.asarray(rec.pixels_nan())[k]
    seen = np.all(np.isfinite(px), axis=1)
    pu = cv2.fisheye.undistortPoints(px[seen][None].astype(np.float64), kk, d, P=kk)[0]
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.0))
    for ax, im, pts, title in ((axes[0], img, px[seen], "as recorded"),
                               (axes[1], und, pu, "undistorted (HERO5 Black Medium profile, scaled)")):
        ax.imshow(im)
        ax.plot(pts[:, 0], pts[:, 1], "o", ms=4, mfc="none", mec="yellow", mew=1.0,
                label=f"{len(pts)} tracked points")
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.set_title(f"frame {k} (t = {ts[k]:.2f} s), {title}", fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def estimates_figure(out: dict, path):
    """The estimates with their std for each configuration and part of the clip (filled:
    identified; hollow: not), beside the HERO5 Black profiles' focal lengths scaled to
    the clip (a reference of scale, not a truth)."""
    plt = _plt()
    w, h = out["clip"]["image_size"]
    rows = [("fx", 1.0, "fx (px)", (0.0, 1200.0)), ("u0", 1.0, "u0 (px)", (0.0, float(w))),
            ("v0", 1.0, "v0 (px)", (0.0, float(h))), ("time_offset", 1e3, "clock offset δ (ms)", (-200.0, 60.0)),
            ("readout", 1e3, "readout ρ (ms)", (-100.0, 700.0))]
    sets = [("free", out["fits"])] + list((out.get("constrained_fits") or {}).items())
    fig, axes = plt.subplots(1, len(rows), figsize=(16, 4.2))
    parts = ("whole", "first 6 s", "last 6 s")
    for ax, (name, scale, label, (lo, hi)) in zip(axes, rows):
        for j, (config, fits) in enumerate(sets):
            for i, part in enumerate(parts):
                f = fits.get(part) or {}
                row = (f.get("identification") or {}).get(name) or {}
                v, sd = row.get("value"), row.get("std")
                if v is None:
                    continue
                y = j + 0.22 * (i - 1)
                filled = bool(row.get("identified"))
                x = scale * v
                if not lo <= x <= hi:   # off the plausible range: an arrow at the edge, its value written
                    edge = hi if x > hi else lo
                    ax.plot(edge, y, ">" if x > hi else "<", color=f"C{i}", ms=6)
                    ax.text(edge, y + 0.08, f"{x:.0f}", fontsize=6, color=f"C{i}", ha="right" if x > hi else "left")
                    continue
                ax.errorbar(x, y, xerr=None if not sd else min(scale * sd, hi - lo), fmt="o", color=f"C{i}",
                            mfc=f"C{i}" if filled else "white", ms=5, capsize=2)
        if name == "fx":
            for pname, p in out.get("gyroflow_profiles_scaled", {}).items():
                mode = pname.split("_")[3]
                ax.axvline(p["fx"], color="0.5", ls=":", lw=1)
                ax.text(p["fx"], len(sets) - 0.4, mode, rotation=90, fontsize=7, color="0.35", va="top")
            ax.axvline(out["coarse_sync"]["focal_px_per_rad"], color="C3", ls="--", lw=1)
            ax.text(out["coarse_sync"]["focal_px_per_rad"], -0.6, "sync", fontsize=7, color="C3")
        if name == "time_offset":
            ax.axvline(1e3 * out["coarse_sync"]["offset"], color="C3", ls="--", lw=1, label="coarse sync")
            ax.axvspan(-43, -23, color="0.85", zorder=0, label="-33 ± 10 ms")
            ax.legend(loc="lower right", fontsize=7)
        if name == "readout":
            ax.axvspan(0, 1e3 / 29.97, color="0.85", zorder=0, label="possible: 0 to 1 frame")
            ax.legend(loc="lower right", fontsize=7)
        ax.set_xlabel(label)
        ax.set_xlim(lo, hi)
        ax.set_yticks(range(len(sets)))
        ax.set_yticklabels([c for c, _ in sets] if name == "fx" else [""] * len(sets), fontsize=8)
        ax.set_ylim(-0.8, len(sets) - 0.2)
        ax.grid(axis="x", alpha=0.3)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="o", ls="", color=f"C{i}", mfc="white", label=part) for i, part in enumerate(parts)]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, title="part of the clip (hollow: not "
               "identified)", title_fontsize=8)
    fig.suptitle("GoPro HERO5 Black clip: estimates ± 1 std per fit (hollow: not identified; no fit here explains "
                 "its tracks)", fontsize=10)
    fig.tight_layout(rect=(0, 0.13, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="runs/karma")
    ap.add_argument("--tracks", type=int, default=100, help="--max-output-tracks of track (default 100)")
    ap.add_argument("--reuse", action="store_true", help="keep the tracks and fits already in --work")
    ap.add_argument("--pieces", type=float, default=1.0, help="--max-track-duration of the pan's fit (s)")
    ap.add_argument("--skip-pan", action="store_true", help="leave out the pan's own fit (10 GB and ~15 min here)")
    ap.add_argument("--figures-only", action="store_true",
                    help="redraw the frame and estimates figures from gopro_karma.json and --work's tracks")
    args = ap.parse_args(argv)
    if args.figures_only:
        with open(os.path.join(HERE, "gopro_karma.json")) as fh:
            out = json.load(fh)
        frame_figure(cj.load_tracks(os.path.join(args.work, "tracks.npz")), os.path.join(HERE, "gopro_karma_frame.png"))
        estimates_figure(out, os.path.join(HERE, "gopro_karma_estimates.png"))
        return
    os.makedirs(args.work, exist_ok=True)
    tracks = os.path.join(args.work, "tracks.npz")
    if not (args.reuse and os.path.exists(tracks)):
        if os.path.exists(tracks):
            os.remove(tracks)
        assert cli(["track", CLIP, "--out", tracks, "--no-progress", "--max-tracks", "100",
                    "--max-output-tracks", str(args.tracks)]) == 0
    rec = cj.load_tracks(tracks)
    from camobs_jax.pipeline import coarse_offset

    sync = coarse_offset(rec)
    sync_figure(rec, sync, os.path.join(HERE, "gopro_karma_sync.png"))
    out = {"clip": {"n_tracks": rec.n_points, "n_frames": rec.n_frames, "image_size": list(rec.image_size)},
           "coarse_sync": sync.to_dict(), "fits": {}}
    from camobs_jax.pipeline import tracks_metadata

    meta = tracks_metadata(tracks)   # the halves keep "gyro from telemetry": the axes are searched
    parts = {"whole": (tracks, ())}
    dur = float(rec.ts[-1])
    pieces = ("--max-track-duration", str(args.pieces))
    halves = [("first 6 s", (0.0, 6.0), ()), ("last 6 s", (dur - 6.0, dur), ())]
    if not args.skip_pan:
        halves.append((f"the pan: last 2 s, tracks in {args.pieces:g} s pieces", (dur - 2.0, dur), pieces))
    for name, (lo, hi), extra in halves:
        path = os.path.join(args.work, f"{name.split()[0].rstrip(':')}.npz")
        # Always written (cheap): a half must carry the telemetry tag, else estimate takes the
        # IMU's axes for the camera's (an earlier file without it gave fits in the wrong frame).
        cj.save_tracks(path, half(rec, lo, hi), meta=meta)
        parts[name] = (path, extra)
    out["configurations"] = {c: " ".join(os.path.relpath(f, ROOT) if os.path.isabs(f) else f for f in flags)
                             or "(none)" for c, flags in CONFIGS.items()}
    for config, flags in CONFIGS.items():
        fits = out["fits"] if config == "free" else out.setdefault("constrained_fits", {}).setdefault(config, {})
        for name, (path, extra) in parts.items():
            tag = name.split()[0].rstrip(":") + ("" if config == "free" else "-" + config.split()[0])
            res = estimate(path, os.path.join(args.work, f"{tag}.json"), (*extra, *flags), reuse=args.reuse)
            fits[name] = summary(res)
        fits_a, fits_b = fits["first 6 s"], fits["last 6 s"]
        h = out.setdefault("halves", {})[config] = halves_agreement(fits_a, fits_b)
        # Each half's calibration on the other half's tracks, against that half's own fit.
        h["cross_prediction"] = {}
        for (name, f), other in ((("first 6 s", fits_a), "last 6 s"), (("last 6 s", fits_b), "first 6 s")):
            pred = cross_prediction(f, parts[other][0])
            if pred is not None:
                pred["own_fit_residual_rms_px"] = fits[other]["residual_rms"]
            h["cross_prediction"][f"{name} -> {other}"] = pred
    out["halves_z"] = out["halves"]["free"]["z"]
    out["opencv_rotating_camera"] = rotating_camera(rec)
    out["gyroflow_profiles_scaled"] = profiles(rec.image_size)
    out["limits"] = ["no ground truth: agreement between halves and with references is consistency, not accuracy",
                     "pan dominates: tilt and roll are weakly excited, so fy and the IMU axes other than the pan "
                     "axis are poorly determined (see each fit's identification table)",
                     "the scene has moving water and clouds, and the drone translates: both are outside the model",
                     "one focal length (--square-pixels) and the clip's FOV mode's profile held (--fix distortion) "
                     "do not make any fit explain its tracks: each is model_mismatch or a solver failure, so no row "
                     "is identified and the halves are not compared on any"]
    with open(os.path.join(HERE, "gopro_karma.json"), "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    frame_figure(rec, os.path.join(HERE, "gopro_karma_frame.png"))
    estimates_figure(out, os.path.join(HERE, "gopro_karma_estimates.png"))
    print(f"coarse sync: {1e3 * sync.offset:.2f} ms (correlation {sync.correlation:.4f}, width "
          f"{1e3 * sync.width:.1f} ms)")
    for config in CONFIGS:
        fits = out["fits"] if config == "free" else out["constrained_fits"][config]
        print(f"-- {config}: {out['configurations'][config]}")
        for name, f in fits.items():
            print(f"{name:<10} {f['status']:<18} fx {f['fx']:.1f} fy {f['fy']:.1f} u0 {f['u0']:.1f} "
                  f"v0 {f['v0']:.1f} offset {1e3 * (f['time_offset'] or 0):.1f} ms  readout "
                  f"{1e3 * (f['readout'] or 0):.1f} ms  identified {f['identified']}")
        h = out["halves"][config]
        print("   halves z:", {k: round(v, 2) for k, v in h["z"].items()}, "identified in both:",
              h["identified_in_both"], "agree within 3:", h["agree_within_3"])
        for k, v in h["cross_prediction"].items():
            print(f"   {k}: " + ("no IMU rotation to predict with" if v is None else
                                 f"{v['residual_rms_px']:.2f} px RMS over {v['tracks_kept']}/{v['tracks']} tracks "
                                 f"(its own fit: {v['own_fit_residual_rms_px']:.2f} px)"))
    print("OpenCV rotating camera:", {k: round(v, 1) if isinstance(v, float) else v
                                      for k, v in out["opencv_rotating_camera"].items()})
    for name, p in out["gyroflow_profiles_scaled"].items():
        print(f"{name}: fx {p['fx']:.1f} fy {p['fy']:.1f} u0 {p['u0']:.1f} v0 {p['v0']:.1f}")


if __name__ == "__main__":
    main()
