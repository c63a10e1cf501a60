"""A sweep spec: a run config plus ``[sweep]`` and ``[metrics]`` tables, validated in one pass.

Two kinds of axes, told apart by the config's types (``_options.value_paths``):

- *value axes*: keys the config declares traceable (numbers and arrays that decide
  no shape or code path: ``noise.std``, ``observer.k``, ``observer.k_param[j]``,
  ``camera.fx``, ``scene.seed`` ...). They are vmapped inside one compiled batch.
- *static axes*: any other dotted key (``scene.n_points``, ``observer.kind``,
  ``observer.gains``, ``motion.duration`` ...). Each value is validated like a
  config and runs as its own compiled group.

A value axis must be a key of every group's config (``noise.std`` does not exist for
``[noise] kind = "off"``): that is checked here, before any compute."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json

import numpy as np

from .._config import RunConfig, parse_config, read_toml
from .._errors import CamobsInputError
from .._json import jsonable
from .._limits import check_budget
from .._metrics import METRIC_FIELDS, MetricSpec
from .._options import check_value, value_paths
from ._tables import parse_metrics_table, parse_sweep_table

SEED_AXES = ("scene.seed", "noise.seed")


def _err(msg):
    raise CamobsInputError(msg)


def set_dotted(doc: dict, key: str, value) -> dict:
    """A copy of ``doc`` with ``doc[a][b]... = value`` for key "a.b....". An element
    ``a.b[j]`` of a list is set in a copy of the list."""
    out = json.loads(json.dumps(doc))
    parts = key.split(".")
    d = out
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            _err(f"sweep axis {key!r}: {p!r} is not a table in the config")
    last = parts[-1]
    if last.endswith("]") and "[" in last:
        name, idx = last[:-1].split("[")
        lst = list(d.get(name, []))
        j = int(idx)
        if j >= len(lst):
            _err(f"sweep axis {key!r}: the config has no {name}[{j}] (set {name} in the base config)")
        lst[j] = value
        d[name] = lst
    else:
        d[last] = value
    return out


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: base config document, axes and their point values."""

    doc: dict                              # the run config without [sweep]/[metrics]
    axes: tuple[str, ...]
    value_axes: tuple[str, ...]
    points: dict                           # axis -> list of values, one per point
    grid_values: dict                      # grid mode: axis -> its levels
    point_shape: tuple[int, ...]           # grid shape, or (samples,)
    mode: str
    trajectories: int
    seed: int
    common_random_numbers: bool
    save_trajectories: bool
    chunk_size: int | None
    metrics: MetricSpec
    source: dict = dataclasses.field(repr=False, default_factory=dict)   # the spec as given

    @property
    def n_points(self) -> int:
        return int(np.prod(self.point_shape))

    @property
    def static_axes(self) -> tuple[str, ...]:
        return tuple(a for a in self.axes if a not in self.value_axes)

    @property
    def dims(self) -> tuple[str, ...]:
        return (self.axes if self.mode == "grid" else ("sample",)) + ("trajectory",)

    def coords(self) -> dict:
        if self.mode == "grid":
            return {a: list(v) for a, v in self.grid_values.items()}
        return {a: list(self.points[a]) for a in self.axes}

    def fingerprint(self) -> str:
        """Hash of everything that determines the results (not chunk_size)."""
        sw = dict(self.source.get("sweep", {}))
        sw.pop("chunk_size", None)
        src = dict(self.source, sweep=sw)
        return hashlib.sha256(json.dumps(jsonable(src), sort_keys=True).encode()).hexdigest()[:16]

    def groups(self) -> list[tuple[dict, list[int]]]:
        """Points grouped by their static-axis values, in order of first appearance."""
        groups: dict[str, tuple[dict, list[int]]] = {}
        for p in range(self.n_points):
            statics = {a: self.points[a][p] for a in self.static_axes}
            key = json.dumps(statics, sort_keys=True)
            groups.setdefault(key, (statics, []))[1].append(p)
        return list(groups.values())

    def group_config(self, statics: dict) -> RunConfig:
        doc = self.doc
        for a, v in statics.items():
            doc = set_dotted(doc, a, v)
        return parse_config(doc)


def _axis_values(name: str, raw, mode: str, rng, samples: int | None, integer: bool):
    """Grid: a list, or {start, stop, num, log}. Random: a list (uniform choice) or
    {min, max, log} (uniform / log-uniform; integers for seeds and counts)."""
    if isinstance(raw, list):
        if not raw:
            _err(f"sweep axis {name!r} has no values")
        vals = list(raw)
        if mode == "grid":
            return vals
        pick = rng.integers(0, len(vals), size=samples)
        return [vals[i] for i in pick]
    if not isinstance(raw, dict):
        _err(f"sweep axis {name!r} must be a list of values or a table, got {raw!r}")
    log = bool(raw.get("log", False))
    if mode == "grid":
        unknown = set(raw) - {"start", "stop", "num", "log"}
        if unknown or not {"start", "stop", "num"} <= set(raw):
            _err(f"grid axis {name!r} table needs start, stop, num (and optional log), got {sorted(raw)}")
        num = raw["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            _err(f"grid axis {name!r}: num must be a positive integer, got {num!r}")
        lo, hi = float(raw["start"]), float(raw["stop"])
        if log and (lo <= 0 or hi <= 0):
            _err(f"grid axis {name!r}: log spacing needs positive start and stop")
        v = np.geomspace(lo, hi, num) if log else np.linspace(lo, hi, num)
        return [int(round(x)) for x in v] if integer else [float(x) for x in v]
    unknown = set(raw) - {"min", "max", "log"}
    if unknown or not {"min", "max"} <= set(raw):
        _err(f"random axis {name!r} table needs min, max (and optional log), got {sorted(raw)}")
    lo, hi = float(raw["min"]), float(raw["max"])
    if not hi >= lo:
        _err(f"random axis {name!r}: max ({hi}) must be >= min ({lo})")
    if integer:
        return [int(x) for x in rng.integers(int(lo), int(hi) + 1, size=samples)]
    if log:
        if lo <= 0:
            _err(f"random axis {name!r}: log sampling needs min > 0")
        return [float(x) for x in np.exp(rng.uniform(np.log(lo), np.log(hi), size=samples))]
    return [float(x) for x in rng.uniform(lo, hi, size=samples)]


# Bookkeeping bytes of a sweep on the host, beyond each chunk's compute (sized to device
# memory by _plan.auto_chunk_size): per point, its axis values as Python objects and its
# group entry; per item (point, trajectory), the merged dataset's metric fields (14
# numbers) in the three copies the merge holds (chunk arrays, flat arrays, the dataset)
# and the item indices of its chunk; with save_trajectories, both (T, 4) histories.
SWEEP_BYTES_PER_POINT_AXIS = 200
SWEEP_BYTES_PER_ITEM = 3 * (8 * sum(int(np.prod(s)) for s in METRIC_FIELDS.values()) + 16) + 16


def sweep_bytes(n_points: int, trajectories: int, n_axes: int, saved_frames: int = 0) -> int:
    """Host bytes a sweep of ``n_points`` points × ``trajectories`` needs besides its
    chunks' compute (the plan, the merged dataset, the summary)."""
    items = int(n_points) * int(trajectories)
    per_item = SWEEP_BYTES_PER_ITEM + 3 * 2 * 4 * 8 * int(saved_frames)
    return int(n_points) * SWEEP_BYTES_PER_POINT_AXIS * (int(n_axes) + 1) + items * per_item


def check_sweep_size(n_points: int, trajectories: int, n_axes: int, saved_frames: int = 0) -> None:
    """Refuse, before any point or chunk is built, a sweep whose dataset would exceed
    the memory budget (``_limits.check_budget``)."""
    what = (f"[sweep] {n_points} point(s) x trajectories = {trajectories} ({n_points * trajectories} runs"
            + (f", each saving {saved_frames} frames" if saved_frames else "") + ")")
    check_budget(what, sweep_bytes(n_points, trajectories, n_axes, saved_frames),
                 "run fewer trajectories or points, or split the sweep into several specs")


def _count_points(axes_raw: dict, mode: str, samples: int | None) -> int:
    """The number of points the axes make (before their values are built); malformed
    axes count as one value and are reported by _axis_values."""
    if mode == "random":
        return int(samples or 1)
    n = 1
    for raw in axes_raw.values():
        if isinstance(raw, list):
            n *= max(len(raw), 1)
        elif isinstance(raw, dict) and isinstance(raw.get("num"), int) and not isinstance(raw.get("num"), bool):
            n *= max(raw["num"], 1)
    return n


def _first(raw):
    if isinstance(raw, list):
        return raw[0] if raw else None
    if isinstance(raw, dict):
        return raw.get("start", raw.get("min"))
    return raw


def parse_sweep(doc: dict) -> SweepSpec:
    """Validate a sweep spec mapping (as read from TOML)."""
    if not isinstance(doc, dict):
        _err("a sweep spec must be a table")
    if "sweep" not in doc:
        _err("missing [sweep] table (trajectories, seed, mode, [sweep.axes])")
    sw = parse_sweep_table(doc["sweep"])
    metrics = parse_metrics_table(doc.get("metrics", {}))
    trajectories, seed, mode, samples, axes_raw = sw.trajectories, sw.seed, sw.mode, sw.samples, sw.axes

    base = {k: v for k, v in doc.items() if k not in ("sweep", "metrics")}
    base_cfg = parse_config(base)   # the base config must be valid on its own
    check_sweep_size(_count_points(axes_raw, mode, samples), trajectories, len(axes_raw),
                     base_cfg.motion.n_frames if sw.save_trajectories else 0)
    for name in axes_raw:
        if "." not in name or name.split(".")[0] in ("sweep", "metrics"):
            _err(f"sweep axis {name!r} must be a dotted key of the run config, such as 'scene.n_points'")
    # Classify with every axis at its first value: a value axis is a traceable key there.
    probe = base
    for name, raw in axes_raw.items():
        v = _first(raw)
        if v is not None:
            try:
                probe = set_dotted(probe, name, v)
            except CamobsInputError:
                pass
    try:
        traced = value_paths(parse_config(probe))
    except CamobsInputError:
        traced = value_paths(parse_config(base))
    rng = np.random.default_rng(seed)
    grid_values, value_axes = {}, []
    for name, raw in axes_raw.items():
        meta = traced.get(name)
        vals = _axis_values(name, raw, mode, rng, samples,
                            integer=(meta or {}).get("integer", False) or name == "scene.n_points")
        if meta is not None:
            value_axes.append(name)
            checked = []
            for v in vals:
                try:
                    checked.append(check_value(meta, v, name))
                except CamobsInputError as e:
                    _err(f"sweep axis {name!r}: {e}")
            vals = checked
        else:
            for v in dict.fromkeys(json.dumps(x) for x in vals):   # validate each distinct value once
                try:
                    parse_config(set_dotted(base, name, json.loads(v)))
                except CamobsInputError as e:
                    _err(f"sweep axis {name!r} = {json.loads(v)!r}: {e}")
        grid_values[name] = vals
    axes = tuple(grid_values)
    if mode == "grid":
        shape = tuple(len(v) for v in grid_values.values())
        combos = list(itertools.product(*grid_values.values())) if axes else [()]
        points = {a: [c[i] for c in combos] for i, a in enumerate(axes)}
    else:
        shape = (samples,)
        points = dict(grid_values)
    spec = SweepSpec(base, axes, tuple(value_axes), points, grid_values if mode == "grid" else {}, shape, mode,
                     trajectories, seed, sw.common_random_numbers, sw.save_trajectories, sw.chunk_size, metrics,
                     source=jsonable(doc))
    frames = set()
    for statics, _ in spec.groups():
        cfg = spec.group_config(statics)
        where = f" in the group {statics}" if statics else ""
        keys = value_paths(cfg)
        for a in spec.value_axes:
            if a not in keys:
                _err(f"sweep axis {a!r} is not a traceable key of this config{where}: "
                     + _why_not(cfg, a))
        if metrics.settle >= cfg.motion.duration:
            _err(f"[metrics] settle ({metrics.settle} s) must be shorter than the run ({cfg.motion.duration} s){where}")
        if metrics.hold >= cfg.motion.duration:
            _err(f"[metrics] hold ({metrics.hold} s) must be shorter than the run ({cfg.motion.duration} s){where}")
        frames.add(cfg.motion.n_frames)
    if spec.save_trajectories and len(frames) > 1:
        _err("[sweep] save_trajectories needs the same duration and fps in every group")
    return spec


def _why_not(cfg: RunConfig, name: str) -> str:
    table, _, key = name.partition(".")
    sub = getattr(cfg, table, None)
    if sub is None:
        return f"there is no [{table}] table"
    tag = getattr(type(sub), "TAG", None)
    variant = f" for {type(sub).__name__} ({tag!r})" if tag else ""
    return f"[{table}] has no traceable key {key!r}{variant} (e.g. a noise.std axis needs [noise] kind = " \
           "'gaussian' or 'step', a k_param axis needs explicit k_param gains, a scene.seed axis a random scene)"


def load_sweep_spec(path) -> SweepSpec:
    return parse_sweep(read_toml(path))
