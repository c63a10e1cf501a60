"""Demo: from a video file and a gyro log to intrinsics, beside OpenCV (issue 9, items 6-7).

1. **Render** (``camobs_jax.video.render_demo``): a 640×480, 30 fps FFV1 video of a
   rotating camera, the warp A R(t) A⁻¹ of scikit-image's ``astronaut`` photograph
   (the tests' clips use ``chelsea`` and a mosaic), sensor noise 1 grey level, with
   an 80 px textured square moving on its own (tracks on it are outliers); a 200 Hz
   gyro log with white noise ``GYRO_NOISE`` rad/s, bias ``GYRO_BIAS`` rad/s and a
   15 ms camera-gyro clock offset.
2. **Track**: ``camobs-jax track VIDEO --gyro GYRO.csv --out tracks.npz``.
3. **Calibrate** with ``camobs-jax estimate`` on that file:
   - ``--method batch --bias --time-offset --gyro-std G``: the robust fit (the
     default loss), and ``--loss linear`` (plain ML) for contrast;
   - ``--method ekf --bias --gyro-std G``: the online filter with its innovation gate.
4. **OpenCV on the same data**:
   - ``cv2.detail.calibrateRotatingCamera`` (Hartley's self-calibration of a
     rotating camera, no gyro) on homographies frame 0 → k from the same tracks
     (``cv2.findHomography``, RANSAC 1 px), in image-centred coordinates (where it
     is exact on exact homographies; it returns the centre as principal point);
   - ``cv2.calibrateCamera`` (Zhang) on ``--boards`` rendered views of a 9×6
     checkerboard seen by the same camera with the same sensor noise, corners by
     ``findChessboardCorners`` + ``cornerSubPix``, distortion fixed at zero (the
     camera has none).

Writes ``experiments/video_demo.json``, ``paper_figs/video_demo.png`` and prints the
README table. Intermediate files go to ``runs/video_demo/``.

    PYTHONPATH=. .venv/bin/python experiments/video_demo.py
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
import camobs_jax.video as cjv
from camobs_jax.cli import main as cli

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
NAMES = ("fx", "fy", "u0", "v0")
# Neither the paper's camera nor a test's.
K_TRUE = np.array([760.0, 750.0, 322.0, 246.0])
IMAGE_SIZE = (640, 480)
FPS, DURATION = 30.0, 8.0
GYRO_RATE, GYRO_NOISE = 200.0, 0.002
GYRO_BIAS = (0.010, -0.008, 0.006)
CLOCK_OFFSET = 0.015
IMAGE = "astronaut"
# The targets on this demo.
TARGETS = {"f_rel": 0.003, "pp_px": 3.0, "offset_s": 2e-3, "bias": 1e-3, "online_rel": 0.01}


def motion():
    """Pan and tilt of about ±9° and ±7°, a little roll: two tones per axis."""
    return cj.MultisineAngularVelocity(
        jnp.array([[0.22, 0.10], [0.20, 0.12], [0.04, 0.02]]),
        jnp.array([[0.31, 0.83], [0.37, 0.71], [0.23, 0.53]]),
        jnp.array([[np.pi / 2, 1.0], [np.pi / 2, 2.0], [0.3, 1.1]]),
    )


def render(folder: str, seed: int):
    return cjv.render_demo(os.path.join(folder, "demo.avi"), K_TRUE, motion(), image=IMAGE,
                              image_size=IMAGE_SIZE, fps=FPS, duration=DURATION, gyro_rate=GYRO_RATE,
                              gyro_noise_std=GYRO_NOISE, gyro_bias=GYRO_BIAS, clock_offset=CLOCK_OFFSET,
                              seed=seed)


def run_cli(argv, reuse: str | None = None) -> None:
    if reuse is not None and os.path.exists(reuse):
        print(f"(reusing {reuse})")
        return
    print("$ camobs-jax " + " ".join(argv))
    rc = cli(argv)
    if rc not in (0, 1):
        raise SystemExit(f"camobs-jax {argv[0]} failed with status {rc}")


def estimate(tracks: str, folder: str, name: str, extra, reuse: bool = False) -> dict:
    out = os.path.join(folder, f"{name}.json")
    run_cli(["estimate", tracks, "--out", out, *extra], out if reuse else None)
    with open(out) as fh:
        return json.load(fh)


def errors(k, truth=K_TRUE) -> dict:
    k = np.asarray(k, float)
    return {"fx_rel": float((k[0] - truth[0]) / truth[0]), "fy_rel": float((k[1] - truth[1]) / truth[1]),
            "u0_px": float(k[2] - truth[2]), "v0_px": float(k[3] - truth[3])}


def rotating_camera(rec: cj.Recording, step: int = 3, min_common: int = 12) -> dict:
    """Hartley's rotating-camera self-calibration (OpenCV) on homographies from
    frame 0 (or the first frame with enough tracks) to every ``step``-th frame."""
    import cv2

    px, mask = np.asarray(rec.pixels), np.asarray(rec.mask)
    w, h = rec.image_size
    centre = np.array([w / 2, h / 2])
    t_c = np.array([[1, 0, centre[0]], [0, 1, centre[1]], [0, 0, 1.0]])
    hs, ref, used = [], 0, []
    for k in range(step, px.shape[0], step):
        common = mask[ref] & mask[k]
        if common.sum() < min_common:
            ref = k   # too few shared tracks: start a new reference frame
            continue
        hmat, inl = cv2.findHomography(px[ref, common], px[k, common], cv2.RANSAC, 1.0)
        if hmat is None:
            continue
        hs.append(np.linalg.inv(t_c) @ hmat @ t_c)
        used.append((ref, k, int(inl.sum()), int(common.sum())))
    ok, kmat = cv2.detail.calibrateRotatingCamera(hs)
    kmat = np.asarray(kmat) / kmat[2, 2]
    k = np.array([kmat[0, 0], kmat[1, 1], centre[0] + kmat[0, 2], centre[1] + kmat[1, 2]])
    return {"intrinsics": k.tolist(), "ok": bool(ok), "n_homographies": len(hs), "skew": float(kmat[0, 1]),
            "inlier_fraction": float(np.mean([u[2] / u[3] for u in used]))}


def checkerboard(n_views: int, seed: int, noise_std: float = 1.0, cols: int = 9, rows: int = 6) -> dict:
    """Zhang's method (OpenCV ``calibrateCamera``) on rendered checkerboard views of
    the demo camera: 9×6 inner corners of 25 mm squares, at 0.45-0.7 m, tilted up to
    ±35°, the same sensor noise as the video."""
    import cv2
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    w, h = IMAGE_SIZE
    kmat = np.array([[K_TRUE[0], 0, K_TRUE[2]], [0, K_TRUE[1], K_TRUE[3]], [0, 0, 1.0]])
    sq, tex_sq = 0.025, 40         # square side (m), texture px per square
    board = np.kron((np.indices((rows + 1, cols + 1)).sum(0) % 2) * 255, np.ones((tex_sq, tex_sq)))
    board = np.pad(board, tex_sq, constant_values=255).astype(np.float32)   # white border, one square wide
    # texture pixel centre (x, y) -> board plane (m): inner corner (j, i) lies on the
    # pixel edge x = (j + 2)·tex_sq - 1/2 and sits at (j·sq, i·sq)
    off = 0.5 * sq / tex_sq - 2 * sq
    s_map = np.array([[sq / tex_sq, 0, off], [0, sq / tex_sq, off], [0, 0, 1.0]])
    obj = np.zeros((rows * cols, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * sq
    objs, imgs, tries = [], [], 0
    centre_board = np.array([(cols - 1) * sq / 2, (rows - 1) * sq / 2, 0.0])
    while len(objs) < n_views and tries < 20 * n_views:
        tries += 1
        rot = Rotation.from_euler("xyz", rng.uniform(-35, 35, 3) * np.array([1, 1, 0.5]), degrees=True).as_matrix()
        dist = rng.uniform(0.45, 0.7)
        shift = rng.uniform(-0.06, 0.06, 2)
        t = np.array([shift[0], shift[1], dist]) - rot @ centre_board
        hom = kmat @ np.column_stack([rot[:, 0], rot[:, 1], t]) @ s_map
        img = cv2.warpPerspective(board, hom, (w, h), flags=cv2.INTER_CUBIC, borderValue=128.0)
        img = np.clip(img + rng.normal(0.0, noise_std, img.shape), 0, 255).astype(np.uint8)
        found, corners = cv2.findChessboardCorners(img, (cols, rows))
        if not found:
            continue
        corners = cv2.cornerSubPix(img, corners, (7, 7), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
        corners = corners.reshape(-1, 1, 2)
        proj = (kmat @ (rot @ obj.T.astype(float) + t[:, None])).T
        proj = proj[:, :2] / proj[:, 2:]
        if np.median(np.linalg.norm(corners[:, 0] - proj, axis=1)) > 2.0:   # reversed ordering: flip
            corners = corners[::-1]
        objs.append(obj)
        imgs.append(corners)
    flags = (cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    rms, kcal, _, _, _ = cv2.calibrateCamera(objs, imgs, (w, h), None, np.zeros(5), flags=flags)
    k = np.array([kcal[0, 0], kcal[1, 1], kcal[0, 2], kcal[1, 2]])
    return {"intrinsics": k.tolist(), "reprojection_rms_px": float(rms), "n_views": len(objs),
            "n_tries": tries}


def outlier_truth(demo, rec: cj.Recording) -> np.ndarray:
    """(N,) True for a track that spends frames on the moving object (2 px margin)."""
    on = demo.on_object(np.asarray(rec.pixels), margin=2.0) & np.asarray(rec.mask)
    return on.sum(0) >= 3


def figure(path, demo, rec, results, ekf_history, outliers, rejected) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import cv2
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1.25, 1.2, 1.0]})
    ax = axes[0]
    cap = cv2.VideoCapture(demo.video_path)
    frame_no = int(rec.n_frames // 2)
    for _ in range(frame_no + 1):
        ok, img = cap.read()
    cap.release()
    ax.imshow(img[..., 0], cmap="gray", vmin=0, vmax=255)
    mask = np.asarray(rec.mask)
    px = np.where(mask[..., None], np.asarray(rec.pixels), np.nan)
    lo = max(frame_no - 20, 0)
    for i in range(px.shape[1]):
        if not mask[frame_no, i]:
            continue
        seg = px[lo:frame_no + 1, i]
        colour = "tab:red" if rejected[i] else "tab:green"
        ax.plot(seg[:, 0], seg[:, 1], color=colour, lw=1.2)
        ax.plot(*px[frame_no, i], "o", ms=3, color=colour, mfc="none" if outliers[i] else colour)
    ax.plot([], [], color="tab:green", label="track used")
    ax.plot([], [], color="tab:red", label="track rejected by the robust fit")
    ax.plot([], [], "o", color="k", mfc="none", ms=4, label="on the moving object (truth)")
    ax.set_title(f"frame {frame_no} (t = {float(rec.ts[frame_no]):.2f} s), last 20 frames of each track")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.legend(loc="lower left", fontsize=7, framealpha=0.85)

    ax = axes[1]
    t = np.asarray(ekf_history["t"])
    for name, colour, truth in (("fx", "tab:blue", K_TRUE[0]), ("fy", "tab:orange", K_TRUE[1])):
        ax.plot(t, 100 * (np.asarray(ekf_history[name]) - truth) / truth, color=colour, label=f"EKF {name}")
        if f"std_{name}" in ekf_history:
            sd = 100 * np.asarray(ekf_history[f"std_{name}"]) / truth
            ax.fill_between(t, -sd, sd, color=colour, alpha=0.12)
    for label, marker in (("batch (robust)", "*"), ("batch (plain ML)", "x")):
        e = results[label]["errors"]
        ax.plot([t[-1]] * 2, [100 * e["fx_rel"], 100 * e["fy_rel"]], marker, color="k", ms=9, ls="none",
                label=f"{label}: fx, fy at the end")
    ax.axhline(0.0, color="k", lw=0.8, label="truth")
    ax.axhspan(-1, 1, color="0.85", zorder=0, label="±1 %")
    ax.set_ylim(-5, 5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("focal length error (%)")
    ax.set_title("online EKF (gated; band: its reported ±1σ)")
    ax.legend(fontsize=7, loc="upper right")

    ax = axes[2]
    labels = list(results)
    x = np.arange(len(labels))
    fx = [100 * abs(results[n]["errors"]["fx_rel"]) for n in labels]
    fy = [100 * abs(results[n]["errors"]["fy_rel"]) for n in labels]
    ax.bar(x - 0.2, fx, 0.4, label="|fx error|")
    ax.bar(x + 0.2, fy, 0.4, label="|fy error|")
    ax.set_yscale("log")
    ax.axhline(100 * TARGETS["f_rel"], color="k", ls="--", lw=0.8, label="0.3 % (target, batch robust)")
    ax.set_xticks(x, labels, rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("focal length error (%)")
    ax.set_title("every method against the truth")
    ax.legend(fontsize=7)
    fig.suptitle(f"Demo video: A = ({', '.join(f'{v:g}' for v in K_TRUE)}) px, gyro bias "
                 f"{np.linalg.norm(GYRO_BIAS):.3f} rad/s, clock offset {1e3 * CLOCK_OFFSET:.0f} ms, moving object")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table(results) -> str:
    lines = ["| method | data | fx error | fy error | u0 error | v0 error | other |", "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        e = r["errors"]
        lines.append(f"| {name} | {r['data']} | {100 * e['fx_rel']:+.3f} % | {100 * e['fy_rel']:+.3f} % | "
                     f"{e['u0_px']:+.2f} px | {e['v0_px']:+.2f} px | {r.get('note', '')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=os.path.join(ROOT, "runs", "video_demo"))
    ap.add_argument("--out", default=os.path.join(HERE, "video_demo.json"))
    ap.add_argument("--figure", default=os.path.join(ROOT, "paper_figs", "video_demo.png"))
    ap.add_argument("--boards", type=int, default=15)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--reuse", action="store_true", help="keep the tracks and estimates already in --work")
    args = ap.parse_args(argv)
    os.makedirs(args.work, exist_ok=True)
    t0 = time.perf_counter()
    demo = render(args.work, args.seed)
    tracks = os.path.join(args.work, "tracks.npz")
    run_cli(["track", demo.video_path, "--gyro", demo.gyro_path, "--out", tracks, "--no-progress"],
            tracks if args.reuse else None)
    rec = cj.load_tracks(tracks)
    outliers = outlier_truth(demo, rec)
    g = ["--gyro-std", str(GYRO_NOISE)]
    robust = estimate(tracks, args.work, "batch_robust", ["--method", "batch", "--bias", "--time-offset", *g],
                      args.reuse)
    plain = estimate(tracks, args.work, "batch_linear", ["--method", "batch", "--bias", "--time-offset",
                                                         "--loss", "linear", *g], args.reuse)
    ekf = estimate(tracks, args.work, "ekf", ["--method", "ekf", "--bias", *g], args.reuse)
    # RESULT.json names tracks by their 1-based file column (rec.track_ids + 1).
    rejected = np.isin(np.asarray(rec.track_ids) + 1, robust.get("rejected_tracks", []))
    dropped = np.isin(np.asarray(rec.track_ids) + 1, ekf.get("tracks_dropped", []))

    true_bias = np.asarray(GYRO_BIAS)
    results = {}
    for label, r in (("batch (robust)", robust), ("batch (plain ML)", plain), ("EKF (gated)", ekf)):
        k = [r[n] for n in NAMES]
        entry = {"data": "tracks + gyro", "intrinsics": k, "std": [r.get(f"{n}_std") for n in NAMES],
                 "errors": errors(k), "status": r["status"]}
        notes = []
        if "time_offset" in r:
            entry["time_offset_error_s"] = r["time_offset"] - CLOCK_OFFSET
            notes.append(f"offset {1e3 * (r['time_offset'] - CLOCK_OFFSET):+.2f} ms")
        if "gyro_bias" in r:
            b = np.asarray(r["gyro_bias"])
            entry["bias_error"] = (b - true_bias[: b.size]).tolist()
            notes.append(f"bias max {np.max(np.abs(b - true_bias[: b.size])):.1e} rad/s")
        entry["note"] = ", ".join(notes)
        results[label] = entry
    rot = rotating_camera(rec)
    results["OpenCV calibrateRotatingCamera"] = {
        "data": "homographies from the same tracks", "intrinsics": rot["intrinsics"],
        "errors": errors(rot["intrinsics"]),
        "note": f"{rot['n_homographies']} homographies, principal point = image centre", **rot}
    zhang = checkerboard(args.boards, args.seed + 1)
    results["OpenCV calibrateCamera (Zhang)"] = {
        "data": f"{zhang['n_views']} checkerboard views", "intrinsics": zhang["intrinsics"],
        "errors": errors(zhang["intrinsics"]), "note": f"reprojection RMS {zhang['reprojection_rms_px']:.3f} px",
        **zhang}

    e_rob = results["batch (robust)"]
    checks = {
        "robust_f_rel": max(abs(e_rob["errors"]["fx_rel"]), abs(e_rob["errors"]["fy_rel"])),
        "robust_pp_px": max(abs(e_rob["errors"]["u0_px"]), abs(e_rob["errors"]["v0_px"])),
        "robust_offset_s": abs(e_rob.get("time_offset_error_s", np.nan)),
        "robust_bias": float(np.max(np.abs(e_rob.get("bias_error", [np.nan])))),
        "ekf_rel_end": max(abs(results["EKF (gated)"]["errors"][n]) for n in ("fx_rel", "fy_rel")),
        "ekf_pp_rel_end": max(abs(results["EKF (gated)"]["errors"]["u0_px"]) / K_TRUE[2],
                              abs(results["EKF (gated)"]["errors"]["v0_px"]) / K_TRUE[3]),
    }
    holds = {  # plain bools for JSON
        "robust_f_rel": checks["robust_f_rel"] < TARGETS["f_rel"],
        "robust_pp_px": checks["robust_pp_px"] < TARGETS["pp_px"],
        "robust_offset_s": checks["robust_offset_s"] < TARGETS["offset_s"],
        "robust_bias": checks["robust_bias"] < TARGETS["bias"],
        "ekf_rel_end": max(checks["ekf_rel_end"], checks["ekf_pp_rel_end"]) < TARGETS["online_rel"],
    }
    holds = {k: bool(v) for k, v in holds.items()}
    tracking = {"n_tracks": int(rec.n_points), "n_frames": int(rec.n_frames),
                "n_on_object": int(outliers.sum()), "rejected": np.nonzero(rejected)[0].tolist(),
                "rejected_on_object": int((rejected & outliers).sum()),
                "rejected_static": int((rejected & ~outliers).sum()),
                "on_object_not_rejected": int((outliers & ~rejected).sum()),
                "ekf_dropped": int(dropped.sum()), "ekf_dropped_on_object": int((dropped & outliers).sum()),
                "ekf_dropped_static": int((dropped & ~outliers).sum())}
    figure(args.figure, demo, rec, results, ekf["history"], outliers, rejected)
    doc = {"config": {"intrinsics": K_TRUE.tolist(), "image_size": IMAGE_SIZE, "fps": FPS, "duration_s": DURATION,
                      "image": IMAGE, "gyro_rate_hz": GYRO_RATE, "gyro_noise_std": GYRO_NOISE,
                      "gyro_bias": list(GYRO_BIAS), "clock_offset_s": CLOCK_OFFSET, "seed": args.seed,
                      "boards": args.boards},
           "tracking": tracking, "results": results, "checks": checks, "targets": TARGETS, "holds": holds,
           "seconds": time.perf_counter() - t0}
    with open(args.out, "w") as fh:
        json.dump(doc, fh, indent=1)
    print(table(results))
    print(json.dumps({"tracking": tracking, "checks": checks, "holds": holds}, indent=1))
    print(f"wrote {args.out} and {args.figure} ({doc['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
