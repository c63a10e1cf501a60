"""Baseline of ``camobs-jax estimate`` on the trust clips of issue 16 (``tests/_clips.py``).

Builds, under ``--work`` (default ``runs/trust/``), one folder per clip:

- ``crossing``, ``diagonal``: the two moving-object scenes at 1280×720
  (:func:`tests._clips.moving_object_clip`): a textured square carrying ≥ 35 % of
  the tracked observations, 200 Hz gyro, bias 0.008 rad/s per axis, 15 ms offset;
- ``crossing_small``, ``diagonal_small``: the same scenes at 960×540 (``--small``;
  the size for the default test suite);
- ``bias_offset``: :func:`tests._clips.bias_offset_clip`, no moving object, bias
  0.01 rad/s per axis, 15 ms offset.

Then runs ``camobs-jax estimate`` (in-process, whatever the library's defaults are
today) on each tracks file: the default (``--out`` only), ``--bias --time-offset``,
``--bias --gyro-std 0.002 --time-offset`` and, on the moving-object clips, the last
with ``--loss linear``. Prints one table (status, exit code, intrinsics and their
errors, residual RMS, rejected tracks against the true object tracks, seconds) and
writes it, with every RESULT.json's summary and the clips' statistics, to
``<work>/summary.json``.

    PYTHONPATH=. .venv/bin/python experiments/trust_clips.py [--small] [--only crossing bias_offset]

Times on the 2-core CPU (2026-12-19): rendering and tracking take 5-30 s a clip,
but the batch fits 3-17 min each on the moving-object clips; the whole run with
``--small`` about 2 h. To measure another version of the library, put its
``camobs_jax`` first on the import path ahead of the editable install (whose
finder otherwise wins), e.g. a ``git archive <commit> camobs_jax`` extracted to
/tmp/base and ``python -c "import sys; sys.meta_path[:] = [f for f in sys.meta_path
if 'editable' not in type(f).__module__]; sys.path.insert(0, '/tmp/base');
sys.argv[0] = 'experiments/trust_clips.py'; import runpy;
runpy.run_path(sys.argv[0], run_name='__main__')" --work /tmp/trust_base``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
# Appended, not prepended: with another checkout's camobs_jax first on sys.path (see
# the docstring), that one is measured, with these clips.
if ROOT not in sys.path:
    sys.path.append(ROOT)

from camobs_jax.cli import main as cli  # noqa: E402
from tests import _clips  # noqa: E402

NAMES = ("fx", "fy", "u0", "v0")
G = ["--gyro-std", str(_clips.GYRO_NOISE)]
# Label in the table -> (RESULT.json name, estimate's arguments besides the tracks and --out).
RUNS = {
    "default": ("default", []),
    "--bias --time-offset": ("bias_offset", ["--bias", "--time-offset"]),
    "--bias --gyro-std 0.002 --time-offset": ("bias_gyrostd_offset", ["--bias", *G, "--time-offset"]),
    "same, --loss linear": ("bias_gyrostd_offset_linear", ["--bias", *G, "--time-offset", "--loss", "linear"]),
}
LINEAR = "same, --loss linear"   # only on the moving-object clips
CLIPS = ("crossing", "diagonal", "crossing_small", "diagonal_small", "bias_offset")


def build(name: str, folder: str, seed: int) -> _clips.Clip:
    if name == "bias_offset":
        return _clips.bias_offset_clip(folder, seed=seed)
    if name.endswith("_small"):
        return _clips.moving_object_clip(folder, scene=name[:-len("_small")], image_size=_clips.SMALL_SIZE, seed=seed)
    return _clips.moving_object_clip(folder, scene=name, seed=seed)


def estimate(tracks: str, out: str, extra: list[str]) -> tuple[int | None, dict, str, float]:
    """Run ``camobs-jax estimate`` in-process; returns (exit code, RESULT.json or {},
    its stdout + stderr, seconds). An exception is recorded, not raised."""
    argv = ["estimate", tracks, "--out", out, *extra]
    if os.path.exists(out):
        os.remove(out)
    buf = io.StringIO()
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            rc = cli(argv)
    except SystemExit as err:  # argparse: a flag this version does not know
        rc = err.code if isinstance(err.code, int) else 2
    except Exception as err:  # noqa: BLE001  (a crash is a row of the table, not the end of the script)
        rc, buf = None, io.StringIO(f"{type(err).__name__}: {err}")
    seconds = time.perf_counter() - t0
    result = {}
    if os.path.exists(out):
        with open(out) as fh:
            result = json.load(fh)
    return rc, result, buf.getvalue(), seconds


def row(clip: str, run: str, clip_obj: _clips.Clip, rc, res: dict, seconds: float) -> dict:
    truth = np.asarray(clip_obj.truth.intrinsics, float)
    k = np.array([res.get(n, np.nan) if res.get(n) is not None else np.nan for n in NAMES], float)
    st = clip_obj.stats
    out = {"clip": clip, "run": run, "status": res.get("status", "(no result)"), "rc": rc,
           "intrinsics": k.tolist(), "fx_rel": (k[0] - truth[0]) / truth[0], "fy_rel": (k[1] - truth[1]) / truth[1],
           "u0_px": k[2] - truth[2], "v0_px": k[3] - truth[3], "residual_rms": res.get("residual_rms"),
           "time_offset": res.get("time_offset"), "gyro_bias": res.get("gyro_bias"), "seconds": seconds}
    if "rejected_tracks" in res:
        rej = np.zeros(st.n_tracks, bool)
        cols = np.asarray(res["rejected_tracks"], int) - 1   # RESULT.json: 1-based file columns
        rej[cols[(cols >= 0) & (cols < st.n_tracks)]] = True
        mixed = st.touched_tracks & ~st.object_tracks
        static = ~st.touched_tracks
        out.update(rejected=int(rej.sum()), rejected_object=int((rej & st.object_tracks).sum()),
                   rejected_mixed=int((rej & mixed).sum()), rejected_static=int((rej & static).sum()),
                   n_object=int(st.object_tracks.sum()), n_mixed=int(mixed.sum()), n_static=int(static.sum()))
    return out


def fmt(v, spec: str) -> str:
    return "—" if v is None or not np.isfinite(v) else format(v, spec)


def table(rows: list[dict]) -> str:
    lines = ["| clip | run | status | rc | fx (err) | fy (err) | u0 (err) | v0 (err) | residual RMS | "
             "object tracks rejected | static tracks rejected | s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        k = r["intrinsics"]
        if "rejected" in r:
            obj = f"{r['rejected_object']}/{r['n_object']}" if r["n_object"] else "— (none)"
            static = f"{r['rejected_static']}/{r['n_static']}"
            if r["n_mixed"]:
                static += f" (+{r['rejected_mixed']}/{r['n_mixed']} touched)"
        else:
            obj = static = "—"
        lines.append(
            f"| {r['clip']} | {r['run']} | {r['status']} | {r['rc']} | "
            f"{fmt(k[0], '.1f')} ({fmt(100 * r['fx_rel'], '+.2f')} %) | {fmt(k[1], '.1f')} ({fmt(100 * r['fy_rel'], '+.2f')} %) | "
            f"{fmt(k[2], '.1f')} ({fmt(r['u0_px'], '+.1f')}) | {fmt(k[3], '.1f')} ({fmt(r['v0_px'], '+.1f')}) | "
            f"{fmt(r['residual_rms'], '.3f')} | {obj} | {static} | {r['seconds']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=os.path.join(ROOT, "runs", "trust"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--small", action="store_true", help="also the 960×540 clips of both scenes")
    ap.add_argument("--only", nargs="+", choices=CLIPS, help="only these clips")
    ap.add_argument("--runs", nargs="+", choices=[slug for slug, _ in RUNS.values()],
                    help="only these estimate runs (by their RESULT.json name)")
    args = ap.parse_args(argv)
    names = args.only or [c for c in CLIPS if not c.endswith("_small") or args.small]
    runs = [label for label, (slug, _) in RUNS.items() if args.runs is None or slug in args.runs]
    os.makedirs(args.work, exist_ok=True)
    rows, clips = [], {}
    for name in names:
        folder = os.path.join(args.work, name)
        clip = build(name, folder, args.seed)
        st = clip.stats
        clips[name] = {"intrinsics": np.asarray(clip.truth.intrinsics).tolist(),
                       "image_size": list(clip.truth.image_size), "n_tracks": st.n_tracks, "n_frames": st.n_frames,
                       "n_observations": st.n_observations, "n_object_tracks": st.n_object_tracks,
                       "n_touched_tracks": int(st.touched_tracks.sum()),
                       "object_observation_fraction": st.object_observation_fraction,
                       "object_track_fraction": st.object_track_fraction,
                       "gyro_bias": np.asarray(clip.truth.gyro_bias).tolist(), "clock_offset": clip.truth.clock_offset,
                       "render_s": st.render_s, "track_s": st.track_s}
        print(f"{name}: A = {np.round(clip.truth.intrinsics, 2).tolist()}, {st.summary()}", flush=True)
        for run in runs:
            if run == LINEAR and clip.truth.moving_object is None:
                continue
            slug, extra = RUNS[run]
            rc, res, log, seconds = estimate(clip.tracks, os.path.join(folder, f"{slug}.json"), extra)
            r = row(name, run, clip, rc, res, seconds)
            r["message"] = res.get("message")
            r["log_tail"] = log[-2000:]
            rows.append(r)
            print(f"  {run}: rc {rc}, {r['status']}, fx {r['intrinsics'][0]:.1f} fy {r['intrinsics'][1]:.1f} "
                  f"u0 {r['intrinsics'][2]:.1f} v0 {r['intrinsics'][3]:.1f} ({seconds:.0f} s)", flush=True)
    text = table(rows)
    print(text)
    with open(os.path.join(args.work, "summary.json"), "w") as fh:
        json.dump({"clips": clips, "runs": {k: RUNS[k][1] for k in runs}, "rows": rows, "table": text}, fh, indent=1,
                  default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
