"""The lens clip of issue 17 beside OpenCV's two calibrations.

Renders (``tests/_clips.py:lens_video_clip``) a 1280x720 rotating-camera video
through the GoPro HERO9 Black Linear KB4 lens (Gyroflow's profile, scaled), with a
20 ms rolling-shutter readout, sensor noise of 1 grey level, and a 200 Hz gyro log
with bias (0.006, -0.004, 0.003) rad/s and a 15 ms clock offset; tracks it with
``camobs-jax track``; and compares on that clip:

- ``camobs-jax estimate`` with the paper's pinhole (the default) and with
  ``--distortion kb4 --rolling-shutter`` (and ``--pixel-std`` at the tracker's
  error, which the residuals' second differences cannot see);
- OpenCV's ``cv2.detail.calibrateRotatingCamera`` on homographies fitted
  (``cv2.findHomography``, RANSAC) to the same tracks between frame pairs 10 frames
  apart (a pinhole with a global shutter; it gives one focal length f and takes the
  principal point at the image centre);
- OpenCV's ``cv2.fisheye.calibrate`` on 20 checkerboard views rendered through the
  same lens with the same sensor noise (a global shutter: a board does not move
  during a frame), corners from ``cv2.findChessboardCornersSB``.

Also the residual of the tracks at the true parameters (the tracker's own error).
Writes ``experiments/lens_clip.json``.

    PYTHONPATH=. .venv/bin/python experiments/lens_clip.py [--work runs/lens]

About 4 minutes on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import cv2  # noqa: E402
from _opencv import rotating_camera  # noqa: E402

import camobs_jax as cj  # noqa: E402
from camobs_jax.cli import main as cli  # noqa: E402
from tests import _clips  # noqa: E402

NAMES = ("fx", "fy", "u0", "v0")


def estimate(tracks, out, extra):
    t0 = time.perf_counter()
    rc = cli(["estimate", tracks, "--out", out, *extra])
    with open(out) as fh:
        res = json.load(fh)
    res["seconds"] = time.perf_counter() - t0
    res["rc"] = rc
    return res


def board_views(cam: cj.KannalaBrandt, size, n_views: int = 20, seed: int = 0, noise: float = 1.0):
    """Checkerboard images (9x6 inner corners, 60 mm squares) through ``cam``."""
    rng = np.random.default_rng(seed)
    w, h = size
    cols, rows, sq = 9, 6, 0.06
    px_per_m = 4000.0
    bw, bh = int((cols + 1) * sq * px_per_m), int((rows + 1) * sq * px_per_m)
    yy, xx = np.mgrid[0:bh, 0:bw]
    board = (((xx // int(sq * px_per_m)) + (yy // int(sq * px_per_m))) % 2 * 200 + 30).astype(np.float32)
    board = cv2.GaussianBlur(board, (0, 0), 1.5)
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.asarray(cam.unproject(np.stack([uu, vv], -1)))
    obj = np.zeros((rows * cols, 3))
    obj[:, :2] = np.mgrid[1 : cols + 1, 1 : rows + 1].T.reshape(-1, 2) * sq
    images, objs, imgs = [], [], []
    while len(objs) < n_views:
        rvec = rng.normal(0, 0.35, 3)
        r, _ = cv2.Rodrigues(rvec)
        centre = np.array([rng.uniform(-0.35, 0.35), rng.uniform(-0.2, 0.2), rng.uniform(0.45, 0.8)])
        t = centre - r @ np.array([(cols + 1) * sq / 2, (rows + 1) * sq / 2, 0.0])
        # Ray-plane intersection in board coordinates: X = s ray, n·(Rᵀ(X - t)) = 0.
        rt = rays @ r            # rows: Rᵀ ray
        tb = r.T @ t
        s = tb[2] / np.where(np.abs(rt[..., 2]) > 1e-9, rt[..., 2], 1e-9)
        xb, yb = s * rt[..., 0] - tb[0], s * rt[..., 1] - tb[1]
        valid = s > 0
        mx = np.where(valid, xb * px_per_m, -1e6).astype(np.float32)
        my = np.where(valid, yb * px_per_m, -1e6).astype(np.float32)
        img = cv2.remap(board, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)
        img = np.clip(np.rint(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)
        found, corners = cv2.findChessboardCornersSB(img, (cols, rows), flags=cv2.CALIB_CB_ACCURACY)
        if not found:
            continue
        images.append(img)
        objs.append(obj.reshape(-1, 1, 3).astype(np.float64))
        imgs.append(corners.reshape(-1, 1, 2).astype(np.float64))
    return objs, imgs


def fisheye_calibrate(cam, size):
    objs, imgs = board_views(cam, size)
    k0 = np.array([[600.0, 0, size[0] / 2], [0, 600.0, size[1] / 2], [0, 0, 1]])
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    rms, k, d, _, _ = cv2.fisheye.calibrate(objs, imgs, size, k0, np.zeros(4), flags=flags,
                                           criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12))
    return {"rms": float(rms), "K": np.asarray(k).tolist(), "D": np.asarray(d).ravel().tolist(), "n_views": len(objs)}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="runs/lens")
    args = ap.parse_args(argv)
    clip = _clips.lens_video_clip(args.work)
    truth = clip.truth
    k_true = np.asarray(truth.intrinsics)
    out = {"truth": {"intrinsics": k_true.tolist(), "kb4": list(_clips.LENS_KB4), "readout": _clips.LENS_READOUT,
                     "clock_offset": _clips.CLOCK_OFFSET, "bias": list(_clips.LENS_BIAS)},
           "clip": {"n_tracks": clip.stats.n_tracks, "n_frames": clip.stats.n_frames,
                    "n_observations": clip.stats.n_observations, "render_s": clip.stats.render_s,
                    "track_s": clip.stats.track_s}, "rows": {}}
    runs = {"pinhole (default)": [],
            "kb4 + rolling shutter": ["--distortion", "kb4", "--rolling-shutter"],
            "kb4 + rolling shutter, --pixel-std 0.35": ["--distortion", "kb4", "--rolling-shutter",
                                                        "--pixel-std", "0.35"]}
    for label, extra in runs.items():
        res = estimate(clip.tracks, os.path.join(args.work, "r.json"), extra)
        k = np.array([res[n] for n in NAMES])
        out["rows"][label] = {"status": res["status"], "rc": res["rc"], "intrinsics": k.tolist(),
                              "std": [res[f"{n}_std"] for n in NAMES], "residual_rms": res["residual_rms"],
                              "readout": res.get("readout"), "readout_std": res.get("readout_std"),
                              "distortion": res.get("distortion", {}).get("coefficients"),
                              "distortion_std": res.get("distortion", {}).get("std"), "seconds": res["seconds"]}
    rot = rotating_camera(cj.load_tracks(clip.tracks))
    out["rows"]["OpenCV calibrateRotatingCamera"] = {"status": "ok" if rot["ok"] else "failed",
                                                     "intrinsics": [rot.get(n, np.nan) for n in NAMES],
                                                     "n_homographies": rot["n_homographies"]}
    fe = fisheye_calibrate(cj.KannalaBrandt(k_true, _clips.LENS_KB4), tuple(truth.image_size))
    kf = np.asarray(fe["K"])
    out["rows"]["OpenCV fisheye.calibrate (20 boards)"] = {"status": f"rms {fe['rms']:.3f} px",
                                                          "intrinsics": [kf[0, 0], kf[1, 1], kf[0, 2], kf[1, 2]],
                                                          "distortion": fe["D"], "n_views": fe["n_views"]}
    print(f"{'method':<42} {'status':<22} {'fx %':>8} {'fy %':>8} {'u0 px':>7} {'v0 px':>7}  readout ms  k1..k4")
    for label, row in out["rows"].items():
        k = np.asarray(row["intrinsics"], float)
        e = [(k[0] / k_true[0] - 1) * 100, (k[1] / k_true[1] - 1) * 100, k[2] - k_true[2], k[3] - k_true[3]]
        ro = "" if row.get("readout") is None else f"{1e3 * row['readout']:.2f}"
        dist = "" if row.get("distortion") is None else " ".join(f"{v:.3f}" for v in row["distortion"])
        print(f"{label:<42} {row['status']:<22} {e[0]:>8.3f} {e[1]:>8.3f} {e[2]:>7.2f} {e[3]:>7.2f}  {ro:>9}  {dist}")
        row["errors"] = {"fx_percent": e[0], "fy_percent": e[1], "u0_px": e[2], "v0_px": e[3]}
    with open(os.path.join(HERE, "lens_clip.json"), "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
