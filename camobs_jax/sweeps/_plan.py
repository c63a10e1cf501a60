"""A sweep's plan (:class:`SweepPlan`, a frozen type): items (point, trajectory) cut
into chunks within static groups, sized to device memory. The plan is written first
and fixes the chunking, so a resumed sweep recomputes exactly the missing chunks."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import NamedTuple

import jax
import numpy as np

from .._errors import CamobsInputError
from .._json import jsonable
from .._limits import check_budget
from .._metrics import METRIC_FIELDS
from .._results import NAMES
from ._spec import SweepSpec

PLAN_VERSION = 2
# A chunk's entry in the plan: a Python list of 3 ints, and its JSON text (twice).
PLAN_BYTES_PER_CHUNK = 256


class Chunk(NamedTuple):
    """``count`` items of one group, from its ``start``-th item (point-major, then trajectory)."""

    group: int
    start: int
    count: int


@dataclasses.dataclass(frozen=True)
class Group:
    """Points that share their static-axis values (``static``): one compiled program."""

    static: dict
    points: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    """A sweep's plan: what its points and chunks are, fixed when the sweep starts
    (``sweep.json``), so that a resumed sweep recomputes exactly the missing chunks.

    ``plan_id`` is its fingerprint (spec, seed, chunking: everything but ``code``, the
    package's source hash), which every chunk carries: a chunk of another plan is
    refused, not merged. A plan read from ``dataset.json`` (:meth:`from_json` with
    ``labels=True``) has no groups or chunks: the merged dataset needs only its labels."""

    fingerprint: str                      # the spec's (``SweepSpec.fingerprint``)
    mode: str
    axes: tuple[str, ...]
    value_axes: tuple[str, ...]
    dims: tuple[str, ...]
    coords: dict                          # axis -> its levels (grid) or values (random)
    point_shape: tuple[int, ...]
    trajectories: int
    seed: int
    common_random_numbers: bool
    groups: tuple[Group, ...]
    chunk_size: int
    chunks: tuple[Chunk, ...]
    fields: dict                          # stored variable -> (trailing shape, dtype name)
    spec: dict                            # the spec as given
    metrics: dict
    status_names: tuple[str, ...]
    ts: tuple[float, ...] | None          # frame times of saved trajectories
    plan_id: str = ""
    code: str = ""

    @property
    def n_points(self) -> int:
        return int(np.prod(self.point_shape))

    @property
    def n_chunks(self) -> int:
        return len(self.chunks)

    def body(self, labels: bool = False) -> dict:
        """The plan as JSON values, without ``plan_id`` and ``code`` (what ``plan_id``
        hashes); ``labels``: without the groups and chunks too."""
        doc = {"version": PLAN_VERSION, "n_points": self.n_points, "n_chunks": self.n_chunks,
               **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                  if f.name not in ("plan_id", "code", "groups", "chunks")}}
        if not labels:
            doc.update(groups=[{"static": g.static, "points": g.points} for g in self.groups], chunks=self.chunks)
        return jsonable(doc)

    def to_json(self, labels: bool = False) -> dict:
        return dict(self.body(labels), plan_id=self.plan_id, code=self.code)

    @classmethod
    def from_json(cls, doc: dict, where, labels: bool = False) -> SweepPlan:
        """A plan as :meth:`to_json` wrote it; one of another version, or not a plan, is
        refused by name (never read by position)."""
        if doc.get("version") != PLAN_VERSION:
            raise CamobsInputError(f"{where} holds a sweep plan of version {doc.get('version')!r}, and this "
                                   f"camobs-jax reads version {PLAN_VERSION}: run the sweep again with overwrite=True")
        try:
            kw = {f.name: doc[f.name] for f in dataclasses.fields(cls)
                  if f.name not in ("groups", "chunks", "plan_id", "code")}
            groups = () if labels else tuple(Group(g["static"], tuple(g["points"])) for g in doc["groups"])
            chunks = () if labels else tuple(Chunk(*c) for c in doc["chunks"])
            for name in ("axes", "value_axes", "dims", "point_shape", "status_names"):
                kw[name] = tuple(kw[name])
            kw["fields"] = {k: (tuple(shape), dtype) for k, (shape, dtype) in kw["fields"].items()}
            kw["ts"] = None if kw["ts"] is None else tuple(kw["ts"])
        except KeyError as err:
            raise CamobsInputError(f"{where} is not a sweep plan (no {err.args[0]!r}); run the sweep again with "
                                   "overwrite=True") from None
        except (TypeError, ValueError, AttributeError):
            raise CamobsInputError(f"{where} is not a sweep plan (a malformed entry); run the sweep again "
                                   "with overwrite=True") from None
        plan = cls(**kw, groups=groups, chunks=chunks, code=doc.get("code", ""))
        return dataclasses.replace(plan, plan_id=doc.get("plan_id") or plan.digest())

    def digest(self) -> str:
        """The fingerprint of :meth:`body` (16 hex digits): the ``plan_id`` chunks carry."""
        return hashlib.sha256(json.dumps(self.body(), sort_keys=True).encode()).hexdigest()[:16]


def make_plan(spec: SweepSpec, chunk_size: int) -> SweepPlan:
    """Chunks of at most ``chunk_size`` items (point, trajectory) within a group."""
    r = spec.trajectories
    groups = spec.groups()
    n_chunks = sum(-(-len(pts) * r // chunk_size) for _, pts in groups)
    check_budget(f"the sweep's plan ({n_chunks} chunks of {chunk_size} runs)", PLAN_BYTES_PER_CHUNK * n_chunks,
                 "use a larger chunk_size=")
    chunks = []
    for g, (_, pts) in enumerate(groups):
        n_items = len(pts) * r
        for start in range(0, n_items, chunk_size):
            chunks.append(Chunk(g, start, min(chunk_size, n_items - start)))
    fields = {k: (s, "bool" if k in ("converged", "failed") else ("int32" if k == "status" else "float64"))
              for k, s in METRIC_FIELDS.items()}
    fields["scene_ok"] = ((), "bool")
    ts = None
    if spec.save_trajectories:
        cfg = spec.group_config(groups[0][0])
        n_frames = cfg.motion.n_frames
        ts = tuple((np.arange(n_frames) / cfg.motion.fps).tolist())
        fields["intrinsics_hat"] = ((n_frames, 4), "float64")
        fields["intrinsics_true"] = ((n_frames, 4), "float64")
    plan = SweepPlan(
        fingerprint=spec.fingerprint(), mode=spec.mode, axes=tuple(spec.axes), value_axes=tuple(spec.value_axes),
        dims=tuple(spec.dims), coords=jsonable(spec.coords()), point_shape=tuple(spec.point_shape),
        trajectories=r, seed=spec.seed, common_random_numbers=spec.common_random_numbers,
        groups=tuple(Group(jsonable(s), tuple(pts)) for s, pts in groups), chunk_size=int(chunk_size),
        chunks=tuple(chunks), fields=fields, spec=jsonable(spec.source),
        metrics={f.name: getattr(spec.metrics, f.name) for f in dataclasses.fields(spec.metrics)},
        status_names=tuple(NAMES), ts=ts)
    return dataclasses.replace(plan, plan_id=plan.digest())


def chunk_items(plan: SweepPlan, chunk_id: int) -> np.ndarray:
    """Flat item indices (point · R + trajectory) of one chunk."""
    g, start, count = plan.chunks[chunk_id]
    pts = np.asarray(plan.groups[g].points, dtype=np.int64)
    r = plan.trajectories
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
