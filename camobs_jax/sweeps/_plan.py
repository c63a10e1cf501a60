"""A sweep's plan: items (point, trajectory) cut into chunks within static groups,
sized to device memory. The plan is written first and fixes the chunking, so a
resumed sweep recomputes exactly the missing chunks."""

from __future__ import annotations

import hashlib
import json

import jax
import numpy as np

from .._json import jsonable
from .._limits import check_budget
from .._metrics import METRIC_FIELDS
from .._results import NAMES
from ._spec import SweepSpec

PLAN_VERSION = 2
# A chunk's entry in the plan: a Python list of 3 ints, and its JSON text (twice).
PLAN_BYTES_PER_CHUNK = 256


def make_plan(spec: SweepSpec, chunk_size: int) -> dict:
    """Chunks of at most ``chunk_size`` items (point, trajectory) within a group."""
    r = spec.trajectories
    chunks = []
    groups = spec.groups()
    n_chunks = sum(-(-len(pts) * r // chunk_size) for _, pts in groups)
    check_budget(f"the sweep's plan ({n_chunks} chunks of {chunk_size} runs)", PLAN_BYTES_PER_CHUNK * n_chunks,
                 "use a larger --chunk-size")
    for g, (_, pts) in enumerate(groups):
        n_items = len(pts) * r
        for start in range(0, n_items, chunk_size):
            chunks.append([g, start, min(chunk_size, n_items - start)])
    fields = {k: [list(s), "bool" if k in ("converged", "diverged") else ("int32" if k == "status" else "float64")]
              for k, s in METRIC_FIELDS.items()}
    fields["scene_ok"] = [[], "bool"]
    ts = None
    if spec.save_trajectories:
        cfg = spec.group_config(groups[0][0])
        n_frames = cfg.motion.n_frames
        ts = (np.arange(n_frames) / cfg.motion.fps).tolist()
        fields["intrinsics_hat"] = [[n_frames, 4], "float64"]
        fields["intrinsics_true"] = [[n_frames, 4], "float64"]
    plan = {
        "version": PLAN_VERSION, "fingerprint": spec.fingerprint(), "mode": spec.mode, "axes": list(spec.axes),
        "value_axes": list(spec.value_axes), "dims": list(spec.dims), "coords": jsonable(spec.coords()),
        "point_shape": list(spec.point_shape), "n_points": spec.n_points, "trajectories": r, "seed": spec.seed,
        "common_random_numbers": spec.common_random_numbers,
        "groups": [{"static": jsonable(s), "points": pts} for s, pts in groups],
        "chunk_size": chunk_size, "n_chunks": len(chunks), "chunks": chunks, "fields": fields,
        "spec": jsonable(spec.source),
        "metrics": {"epsilon": spec.metrics.epsilon, "settle": spec.metrics.settle,
                    "diverge": spec.metrics.diverge, "hold": spec.metrics.hold},
        "status_names": list(NAMES), "ts": ts,
    }
    plan["plan_id"] = plan_id(plan)
    return plan


def plan_id(plan: dict) -> str:
    """The plan's fingerprint (spec, seed, chunking: everything but the code hash), which
    every chunk carries: a chunk of another plan is refused, not merged."""
    if "plan_id" in plan:
        return plan["plan_id"]
    body = {k: v for k, v in plan.items() if k not in ("code", "plan_id")}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]


def chunk_items(plan: dict, chunk_id: int) -> np.ndarray:
    """Flat item indices (point · R + trajectory) of one chunk."""
    g, start, count = plan["chunks"][chunk_id]
    pts = np.asarray(plan["groups"][g]["points"], dtype=np.int64)
    r = plan["trajectories"]
    items = (pts[:, None] * r + np.arange(r)[None, :]).reshape(-1)
    return items[start:start + count]


def _bytes_per_trajectory(spec: SweepSpec, statics: dict) -> int:
    """Rough peak bytes per trajectory of one batch (float64): the random-scene
    search keeps 16 candidate scenes of (T, N, 5) values alive, the truth and
    measurements a few (T, N, 2) arrays, the Gramian gain (T, 2N-2, 6) regressors
    and the saved observer states (T, 2N+4); ×2 for temporaries."""
    cfg = spec.group_config(statics)
    t = cfg.motion.n_frames
    n = cfg.n_points
    cand = 16 * t * n * 5 if not hasattr(cfg.scene, "points") else 0
    per = cand + t * (10 * n * 2 + (2 * n - 2) * 6 * 2 + 3 * (2 * n + 4) + (2 * n - 2) + 32)
    if spec.save_trajectories:
        per += t * 8
    return 2 * 8 * per


def _available_bytes(device) -> int:
    try:
        st = device.memory_stats()
    except Exception:       # some backends do not implement it
        st = None
    if st and "bytes_limit" in st:
        return int(st["bytes_limit"] - st.get("bytes_in_use", 0))
    try:   # CPU: the host's available memory, shared by all local CPU devices
        with open("/proc/meminfo") as f:
            info = {ln.split(":")[0]: int(ln.split()[1]) * 1024 for ln in f}
        avail = info.get("MemAvailable", info.get("MemFree", 2**31))
    except OSError:
        avail = 2**31
    return avail // max(1, len(jax.local_devices()))


def auto_chunk_size(spec: SweepSpec, devices=None, memory_fraction: float = 0.25) -> int:
    """Items per chunk: what a quarter of each device's free memory holds, capped so a
    chunk finishes in seconds to a minute (frequent checkpoints, a live ETA)."""
    devices = list(devices or jax.local_devices())
    per = max(_bytes_per_trajectory(spec, s) for s, _ in spec.groups())
    fit = max(1, int(_available_bytes(devices[0]) * memory_fraction // per))
    cap = 2048 if devices[0].platform == "cpu" else 8192
    per_device = min(fit, cap)
    return int(min(per_device * len(devices), spec.n_points * spec.trajectories))
