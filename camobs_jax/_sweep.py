"""Sweeps: spec → chunks → sharded vmap → metrics on device → written chunk by chunk.

A sweep spec is a run config (the TOML tables of ``camobs-jax simulate``) plus a
``[sweep]`` table (axes, trajectories, seed, grid or random sampling) and an optional
``[metrics]`` table (:class:`~camobs_jax._metrics.MetricSpec`).

Two kinds of axes:

- *value axes* change array values only and are vmapped inside one compiled batch:
  ``noise.std``, ``noise.variance``, ``noise.gyro_std``, ``observer.gain_scale``,
  ``observer.k``, ``observer.rate``, ``observer.k_param`` (6-vectors) and
  ``observer.k_param[j]``, ``observer.initial.{fx,fy,u0,v0}``, ``motion.amplitude``,
  ``camera.{fx,fy,u0,v0}``, ``scene.seed``, ``noise.seed``;
- any other dotted config key is a *static axis* (``scene.n_points``, ``observer.gains``,
  ``motion.duration``, ...): each value is validated by ``parse_config`` and runs as a
  separately compiled group.

Every trajectory draws its randomness from ``fold_in(fold_in(PRNGKey(seed), point), r)``
(``point`` = 0 with ``common_random_numbers``), never from its position in a chunk, so
results do not depend on chunk size, device count or process count."""

import dataclasses
import hashlib
import itertools
import json
import pathlib
import re
import sys
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ._config import (
    RunConfig,
    build_intrinsics_schedule,
    build_measurements,
    build_omega,
    parse_config,
    read_toml,
)
from ._dataset import SweepDataset, assemble, done_chunks, read_json, write_chunk, write_json
from ._errors import CamobsInputError
from ._estimators import Fang2011Observer
from ._gains import gramian_gain
from ._metrics import METRIC_FIELDS, MetricSpec, trajectory_metrics
from ._simulate import Scenario, random_scene, simulate_truth
from ._solve import solve_observer

_SWEEP_KEYS = {"trajectories", "seed", "mode", "samples", "axes", "chunk_size", "save_trajectories",
               "common_random_numbers"}
_METRIC_KEYS = {"epsilon", "settle", "diverge", "hold"}
_INTR = ("fx", "fy", "u0", "v0")
_KPARAM = re.compile(r"^observer\.k_param\[([0-5])\]$")
_INT_AXES = {"scene.seed", "noise.seed"}
# value axis -> (lower bound, bound inclusive?)
_VALUE_AXES = {
    "noise.std": (0.0, True), "noise.variance": (0.0, False), "noise.gyro_std": (0.0, True),
    "observer.gain_scale": (0.0, False), "observer.k": (0.0, False), "observer.rate": (0.0, False),
    "observer.k_param": (0.0, False), "motion.amplitude": (0.0, False),
    "scene.seed": (0, True), "noise.seed": (0, True),
    **{f"observer.initial.{n}": (0.0 if n in ("fx", "fy") else None, False) for n in _INTR},
    **{f"camera.{n}": (0.0 if n in ("fx", "fy") else None, False) for n in _INTR},
}


def _err(msg):
    raise CamobsInputError(msg)


def is_value_axis(name: str) -> bool:
    return name in _VALUE_AXES or bool(_KPARAM.match(name))


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: base config document, axes and their point values."""

    doc: dict                              # the run config without [sweep]/[metrics]
    axes: tuple[str, ...]
    points: dict                           # axis -> list of values, one per point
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
    def value_axes(self) -> tuple[str, ...]:
        return tuple(a for a in self.axes if is_value_axis(a))

    @property
    def static_axes(self) -> tuple[str, ...]:
        return tuple(a for a in self.axes if not is_value_axis(a))

    @property
    def dims(self) -> tuple[str, ...]:
        return (self.axes if self.mode == "grid" else ("sample",)) + ("trajectory",)

    def coords(self) -> dict:
        if self.mode == "grid":
            return {a: list(v) for a, v in self._grid_values.items()}
        return {a: list(self.points[a]) for a in self.axes}

    @property
    def _grid_values(self) -> dict:
        return self.source.get("_grid_values", {})

    def fingerprint(self) -> str:
        """Hash of everything that determines the results (not chunk_size)."""
        src = {k: v for k, v in self.source.items() if not k.startswith("_")}
        sw = dict(src.get("sweep", {}))
        sw.pop("chunk_size", None)
        src = dict(src, sweep=sw)
        return hashlib.sha256(json.dumps(_jsonable(src), sort_keys=True).encode()).hexdigest()[:16]


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def _set_dotted(doc: dict, key: str, value) -> dict:
    """A copy of ``doc`` with ``doc[a][b]... = value`` for key "a.b...."."""
    out = json.loads(json.dumps(doc))
    parts = key.split(".")
    d = out
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            _err(f"sweep axis {key!r}: {p!r} is not a table in the config")
    d[parts[-1]] = value
    return out


def _axis_values(name: str, raw, mode: str, rng, samples: int | None):
    """Grid: a list, or {start, stop, num, log}. Random: a list (uniform choice) or
    {min, max, log} (uniform / log-uniform; integers for seeds and counts)."""
    integer = name in _INT_AXES or name == "scene.n_points"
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


def _check_value(name: str, v):
    if name == "observer.k_param":
        a = np.asarray(v, dtype=float) if isinstance(v, list) else None
        if a is None or a.shape != (6,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
            _err(f"sweep axis 'observer.k_param' values must be lists of 6 positive numbers, got {v!r}")
        return [float(x) for x in a]
    if name in _INT_AXES:
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**31:
            _err(f"sweep axis {name!r} values must be integers in [0, 2^31), got {v!r}")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        _err(f"sweep axis {name!r} values must be finite numbers, got {v!r}")
    lo, inclusive = _VALUE_AXES.get(name, (0.0, False))
    if lo is not None and (v < lo or (v == lo and not inclusive)):
        _err(f"sweep axis {name!r} values must be {'>=' if inclusive else '>'} {lo}, got {v!r}")
    return float(v)


def _check_value_axis_applies(name: str, cfg: RunConfig, where: str):
    """A value axis must change something in every group it runs in."""
    ob, nz = cfg.observer, cfg.noise
    if name == "noise.std" and nz["kind"] not in ("gaussian", "step", "paper"):
        _err(f"sweep axis 'noise.std' needs [noise] kind = 'gaussian', 'step' or 'paper' "
             f"(got {nz['kind']!r}{where})")
    if name == "noise.variance" and nz["kind"] != "paper":
        _err(f"sweep axis 'noise.variance' needs [noise] kind = 'paper' (got {nz['kind']!r}{where}); "
             "use 'noise.std' for the other kinds")
    if name == "observer.rate" and ob["gains"] != "recommended":
        _err(f"sweep axis 'observer.rate' only acts on recommended gains (gains = {ob['gains']!r}{where})")
    if name.startswith("observer.k_param"):
        lam = ob.get("lambda")
        if lam is None or not np.allclose(lam, np.diag(np.diag(lam)), rtol=0, atol=0):
            _err(f"sweep axis {name!r} needs a diagonal Λ: gains = 'paper' or explicit k_param "
                 f"(gains = {ob['gains']!r}{where})")
    if name == "scene.seed" and "points" in cfg.scene:
        _err(f"sweep axis 'scene.seed' needs a random scene ([scene] n_points), not fixed points{where}")


def parse_sweep(doc: dict) -> SweepSpec:
    """Validate a sweep spec mapping (as read from TOML)."""
    if not isinstance(doc, dict):
        _err("a sweep spec must be a table")
    if "sweep" not in doc:
        _err("missing [sweep] table (trajectories, seed, mode, [sweep.axes])")
    sw = doc["sweep"]
    if not isinstance(sw, dict):
        _err("[sweep] must be a table")
    unknown = sorted(set(sw) - _SWEEP_KEYS)
    if unknown:
        _err(f"unknown key(s) in [sweep]: {', '.join(unknown)} (allowed: {', '.join(sorted(_SWEEP_KEYS))})")
    mt = doc.get("metrics", {})
    if not isinstance(mt, dict):
        _err("[metrics] must be a table")
    unknown = sorted(set(mt) - _METRIC_KEYS)
    if unknown:
        _err(f"unknown key(s) in [metrics]: {', '.join(unknown)} (allowed: {', '.join(sorted(_METRIC_KEYS))})")
    for k, v in mt.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            _err(f"[metrics] {k} must be a number, got {v!r}")
    metrics = MetricSpec(**{k: float(v) for k, v in mt.items()})

    def integer(key, default, lo):
        v = sw.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            _err(f"[sweep] {key} must be an integer >= {lo}, got {v!r}")
        return v

    trajectories = integer("trajectories", 1, 1)
    seed = integer("seed", 0, 0)
    mode = sw.get("mode", "grid")
    if mode not in ("grid", "random"):
        _err(f"[sweep] mode must be 'grid' or 'random', got {mode!r}")
    samples = None
    if mode == "random":
        if "samples" not in sw:
            _err("[sweep] mode = 'random' needs samples = <number of random points>")
        samples = integer("samples", 1, 1)
    elif "samples" in sw:
        _err("[sweep] samples only applies to mode = 'random'")
    chunk_size = integer("chunk_size", 1, 1) if "chunk_size" in sw else None
    for key in ("save_trajectories", "common_random_numbers"):
        if not isinstance(sw.get(key, False), bool):
            _err(f"[sweep] {key} must be true or false, got {sw[key]!r}")
    axes_raw = sw.get("axes", {})
    if not isinstance(axes_raw, dict):
        _err("[sweep.axes] must be a table of \"dotted.key\" = [values]")

    base = {k: v for k, v in doc.items() if k not in ("sweep", "metrics")}
    base_cfg = parse_config(base)   # the base config must be valid on its own
    rng = np.random.default_rng(seed)
    grid_values = {}
    for name, raw in axes_raw.items():
        if name in ("sweep", "metrics") or name.split(".")[0] in ("sweep", "metrics"):
            _err(f"sweep axis {name!r} must be a key of the run config")
        vals = _axis_values(name, raw, mode, rng, samples)
        if is_value_axis(name):
            vals = [_check_value(name, v) for v in vals]
        else:
            if "." not in name:
                _err(f"sweep axis {name!r} must be a dotted key such as 'scene.n_points'")
            for v in dict.fromkeys(json.dumps(x) for x in vals):   # validate each distinct value once
                try:
                    parse_config(_set_dotted(base, name, json.loads(v)))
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
    spec = SweepSpec(base, axes, points, shape, mode, trajectories, seed,
                     bool(sw.get("common_random_numbers", False)), bool(sw.get("save_trajectories", False)),
                     chunk_size, metrics, source=dict(doc, _grid_values=grid_values if mode == "grid" else {}))
    # Each group's config must be valid and every value axis must act on it.
    frames = set()
    for statics, _ in _groups(spec):
        cfg = group_config(spec, statics)
        where = f" in the group {statics}" if statics else ""
        for a in spec.value_axes:
            _check_value_axis_applies(a, cfg, where)
        if metrics.settle >= cfg.duration:
            _err(f"[metrics] settle ({metrics.settle} s) must be shorter than the run ({cfg.duration} s){where}")
        if metrics.hold >= cfg.duration:
            _err(f"[metrics] hold ({metrics.hold} s) must be shorter than the run ({cfg.duration} s){where}")
        frames.add(int(round(cfg.duration * cfg.fps)) + 1)
    if spec.save_trajectories and len(frames) > 1:
        _err("[sweep] save_trajectories needs the same duration and fps in every group")
    del base_cfg
    return spec


def load_sweep_spec(path) -> SweepSpec:
    return parse_sweep(read_toml(path))


# --- groups and chunks ---

def _groups(spec: SweepSpec) -> list[tuple[dict, list[int]]]:
    """Points grouped by their static-axis values, in order of first appearance."""
    groups: dict[str, tuple[dict, list[int]]] = {}
    for p in range(spec.n_points):
        statics = {a: spec.points[a][p] for a in spec.static_axes}
        key = json.dumps(statics, sort_keys=True)
        groups.setdefault(key, (statics, []))[1].append(p)
    return list(groups.values())


def group_config(spec: SweepSpec, statics: dict) -> RunConfig:
    doc = spec.doc
    for a, v in statics.items():
        doc = _set_dotted(doc, a, v)
    return parse_config(doc)


def make_plan(spec: SweepSpec, chunk_size: int) -> dict:
    """Chunks of at most ``chunk_size`` items (point, trajectory) within a group."""
    r = spec.trajectories
    chunks = []
    groups = _groups(spec)
    for g, (_, pts) in enumerate(groups):
        n_items = len(pts) * r
        for start in range(0, n_items, chunk_size):
            chunks.append([g, start, min(chunk_size, n_items - start)])
    fields = {k: [list(s), "bool" if k in ("converged", "diverged") else ("int32" if k == "status" else "float64")]
              for k, s in METRIC_FIELDS.items()}
    fields["scene_ok"] = [[], "bool"]
    ts = None
    if spec.save_trajectories:
        cfg = group_config(spec, groups[0][0])
        n_frames = int(round(cfg.duration * cfg.fps)) + 1
        ts = (np.arange(n_frames) / cfg.fps).tolist()
        fields["intrinsics_hat"] = [[n_frames, 4], "float64"]
        fields["intrinsics_true"] = [[n_frames, 4], "float64"]
    return {
        "version": 1, "fingerprint": spec.fingerprint(), "mode": spec.mode, "axes": list(spec.axes),
        "dims": list(spec.dims), "coords": _jsonable(spec.coords()), "point_shape": list(spec.point_shape),
        "n_points": spec.n_points, "trajectories": r, "seed": spec.seed,
        "common_random_numbers": spec.common_random_numbers,
        "groups": [{"static": _jsonable(s), "points": pts} for s, pts in groups],
        "chunk_size": chunk_size, "n_chunks": len(chunks), "chunks": chunks, "fields": fields,
        "spec": _jsonable({k: v for k, v in spec.source.items() if not k.startswith("_")}),
        "metrics": {"epsilon": spec.metrics.epsilon, "settle": spec.metrics.settle,
                    "diverge": spec.metrics.diverge, "hold": spec.metrics.hold},
        "ts": ts,
    }


def chunk_items(plan: dict, chunk_id: int) -> np.ndarray:
    """Flat item indices (point · R + trajectory) of one chunk."""
    g, start, count = plan["chunks"][chunk_id]
    pts = np.asarray(plan["groups"][g]["points"], dtype=np.int64)
    r = plan["trajectories"]
    items = (pts[:, None] * r + np.arange(r)[None, :]).reshape(-1)
    return items[start:start + count]


# --- memory-sized chunks ---

def _bytes_per_trajectory(cfg: RunConfig, save: bool) -> int:
    """Rough peak bytes per trajectory of one batch (float64): the random-scene
    search keeps 16 candidate scenes of (T, N, 5) values alive, the truth and
    measurements a few (T, N, 2) arrays, the Gramian gain (T, 2N-2, 6) regressors
    and the saved observer states (T, 2N+4); ×2 for temporaries."""
    t = int(round(cfg.duration * cfg.fps)) + 1
    n = cfg.n_points
    cand = 16 * t * n * 5 if "points" not in cfg.scene else 0
    per = cand + t * (10 * n * 2 + (2 * n - 2) * 6 * 2 + 3 * (2 * n + 4) + (2 * n - 2) + 32)
    if save:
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
    per = max(_bytes_per_trajectory(group_config(spec, s), spec.save_trajectories) for s, _ in _groups(spec))
    fit = max(1, int(_available_bytes(devices[0]) * memory_fraction // per))
    cap = 256 if devices[0].platform == "cpu" else 8192
    per_device = min(fit, cap)
    return int(min(per_device * len(devices), spec.n_points * spec.trajectories))


# --- one trajectory, on device ---

def _trajectory_fn(cfg: RunConfig, spec: SweepSpec) -> Callable:
    """(values, point, trajectory) -> metrics dict, for one static group; vmappable."""
    names = spec.value_axes
    n = cfg.n_points
    ob = cfg.observer
    mspec = spec.metrics
    seed, crn, save = spec.seed, spec.common_random_numbers, spec.save_trajectories

    def stream(v, name, point, traj, which):
        if name in v:   # an explicit seed axis: the stream depends on (seed value, r) only
            base = jax.random.PRNGKey(v[name])
        else:
            base = jax.random.fold_in(jax.random.PRNGKey(seed), 0 if crn else point)
        return jax.random.fold_in(jax.random.fold_in(base, traj), which)

    def one(v, point, traj):
        v = {k: v[k] for k in names}
        scene_key = stream(v, "scene.seed", point, traj, 0)
        noise_key = stream(v, "noise.seed", point, traj, 1)
        k_true = jnp.stack([v.get(f"camera.{c}", cfg.intrinsics[i]) for i, c in enumerate(_INTR)])
        noise = dict(cfg.noise, gyro_std=v.get("noise.gyro_std", cfg.noise["gyro_std"]))
        cfg_t = dataclasses.replace(cfg, intrinsics=k_true, noise=noise)
        omega = build_omega(cfg_t, v.get("motion.amplitude"))
        sched = build_intrinsics_schedule(cfg_t)
        if "points" in cfg.scene:
            pts, ok = jnp.asarray(cfg.scene["points"]), jnp.array(True)
        else:
            sc0 = Scenario(sched, omega, jnp.zeros((n, 3)), cfg.image_size, cfg.fps, cfg.duration)
            pts, ok = random_scene(scene_key, sc0, n, region=cfg.scene["region"],
                                   depth_range=tuple(float(d) for d in cfg.scene["depth"]))
        truth = simulate_truth(Scenario(sched, omega, pts, cfg.image_size, cfg.fps, cfg.duration))
        ok = ok & jnp.all(truth.visible)
        std = v.get("noise.std")
        if "noise.variance" in v:
            std = jnp.sqrt(v["noise.variance"])
        meas = build_measurements(cfg_t, truth, key=noise_key, std=std)

        # The estimator of build_estimator, with any gain as a traced value.
        k_out = jnp.full(2 * n - 2, v["observer.k"]) if "observer.k" in v else jnp.asarray(ob["k_output"])
        initial = jnp.stack([v.get(f"observer.initial.{c}", ob["initial"][i]) for i, c in enumerate(_INTR)])
        if ob["gains"] == "recommended":
            lam = gramian_gain(meas, initial, v.get("observer.rate", ob["rate"]) * jnp.mean(k_out))
        else:
            lam = jnp.asarray(ob["lambda"])
            if any(a.startswith("observer.k_param") for a in names):
                kp = v.get("observer.k_param", jnp.diag(lam))
                for j in range(6):
                    if f"observer.k_param[{j}]" in v:
                        kp = kp.at[j].set(v[f"observer.k_param[{j}]"])
                lam = jnp.diag(kp)
        scale = v.get("observer.gain_scale", ob["gain_scale"])
        est = Fang2011Observer(k_out, scale * lam)
        sol = solve_observer(est, meas, initial, substeps=ob["substeps"], interpolation=ob["interpolation"],
                             throw=False, method="scan")
        m = trajectory_metrics(sol.ts, sol.intrinsics, truth.intrinsics, sol.output_error, sol.successful, mspec,
                               sol.state)
        out = {k: getattr(m, k) for k in METRIC_FIELDS}
        out["scene_ok"] = ok
        if save:
            out["intrinsics_hat"] = sol.intrinsics
            out["intrinsics_true"] = truth.intrinsics
        return out

    return one


def _sharded_batch(fn: Callable, mesh: Mesh) -> Callable:
    """vmap over the batch, each device running its own slice (no communication)."""
    mapped = jax.shard_map(jax.vmap(fn), mesh=mesh, in_specs=P("batch"), out_specs=P("batch"),
                           check_vma=False)
    return jax.jit(mapped)


# --- progress ---

class _Progress:
    """A minimal progress bar over chunks (stderr): done/total, elapsed, ETA."""

    def __init__(self, total: int, initial: int, enabled: bool, label: str = "sweep", stream=None):
        self.total, self.done, self.enabled, self.label = total, initial, enabled, label
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.t_first = None
        self.n_session = 0
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self._last_print = -1.0
        self.render(force=True)

    def update(self):
        self.done += 1
        self.n_session += 1
        if self.n_session == 1:
            self.t_first = time.monotonic()   # the first chunk carries the compilation
        self.render(force=self.done == self.total)

    def eta(self) -> float | None:
        if self.n_session < 2:
            return None
        rate = (time.monotonic() - self.t_first) / (self.n_session - 1)
        return rate * (self.total - self.done)

    def render(self, force=False):
        if not self.enabled:
            return
        now = time.monotonic()
        if not (force or self.tty or now - self._last_print >= 10.0):
            return
        self._last_print = now
        frac = self.done / self.total if self.total else 1.0
        width = 24
        bar = "#" * int(round(frac * width)) + "." * (width - int(round(frac * width)))
        eta = self.eta()
        eta_s = "ETA ?" if eta is None else f"ETA {_hms(eta)}"
        if self.done == self.total:
            eta_s = "done"
        line = (f"{self.label} [{bar}] {self.done}/{self.total} chunks {100 * frac:5.1f}%  "
                f"elapsed {_hms(now - self.t0)}  {eta_s}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        if self.tty and self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


# --- the driver ---

@dataclasses.dataclass
class SweepRun:
    """What :func:`run_sweep` did: chunks run by this process, skipped, still missing,
    and the merged dataset (process 0, once every chunk exists)."""

    out_dir: pathlib.Path
    n_chunks: int
    ran: list[int]
    skipped: list[int]
    missing: list[int]
    dataset: SweepDataset | None


def code_fingerprint() -> str:
    """Hash of the package's source files, stored with a plan to flag resumes across code changes."""
    h = hashlib.sha256()
    for p in sorted(pathlib.Path(__file__).parent.rglob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _open_plan(spec: SweepSpec, out_dir: pathlib.Path, chunk_size: int | None, devices, overwrite: bool) -> dict:
    """The stored plan when resuming, else a new one. With several processes every one
    calls the same collectives in the same order (a lone caller would hang), takes
    process 0's chunk size, and deletes only its own chunk files on ``overwrite``."""
    pid, nproc = jax.process_index(), jax.process_count()
    plan_path = out_dir / "sweep.json"
    stored = None
    if plan_path.is_file() and not overwrite:
        stored = read_json(plan_path)
        if stored.get("fingerprint") != spec.fingerprint():
            _err(f"{out_dir} holds a different sweep (its spec differs from this one); use another --out, "
                 "or --overwrite to discard it")
    # Resume with the stored chunking, whatever this machine would choose now.
    size = stored["chunk_size"] if stored else (chunk_size or spec.chunk_size or auto_chunk_size(spec, devices))
    if nproc > 1:
        from jax.experimental import multihost_utils

        size = int(multihost_utils.broadcast_one_to_all(np.int64(size)))
        if stored is not None and stored["chunk_size"] != size:
            _err(f"{out_dir}: this process's stored plan has chunk_size {stored['chunk_size']} but process 0 "
                 f"uses {size}; the processes see different sweep directories")
    if stored is not None:
        if stored.get("code") != code_fingerprint():
            print(f"warning: camobs_jax changed since {out_dir} was started; the finished chunks came from "
                  "the older code (use --overwrite to recompute everything)", file=sys.stderr)
        return stored
    if overwrite and out_dir.exists():
        chunk_dir = out_dir / "chunks"
        for p in sorted(chunk_dir.glob("c*.npz")) if chunk_dir.is_dir() else []:
            if p.stem[1:].isdigit() and int(p.stem[1:]) % nproc == pid:
                p.unlink()
        if pid == 0:
            for name in ("dataset.npz", "dataset.json", "summary.csv"):
                if (out_dir / name).exists():
                    (out_dir / name).unlink()
    plan = make_plan(spec, int(size))
    plan["code"] = code_fingerprint()
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(plan_path, plan)   # identical in every process; atomic
    return plan


def run_sweep(
    spec: SweepSpec,
    out_dir,
    *,
    chunk_size: int | None = None,
    progress: bool = True,
    devices=None,
    overwrite: bool = False,
    on_chunk: Callable[[int], None] | None = None,
    spec_text: str | None = None,
) -> SweepRun:
    """Run (or resume) a sweep into ``out_dir``.

    The items (point, trajectory) are cut into chunks within each static group; this
    process runs the chunks ``c`` with ``c % process_count == process_index`` that are
    not on disk yet, each as one vmapped batch padded to a multiple of the local device
    count and sharded along a ``"batch"`` mesh axis, writing each chunk as it finishes.
    With several processes (``jax.distributed``) all wait at a barrier; process 0 then
    merges ``dataset.npz`` and ``summary.csv`` if every chunk is present (shared
    filesystem), else :func:`merge_sweep` does it later. ``on_chunk(chunk_id)`` is
    called after each chunk is written."""
    out_dir = pathlib.Path(out_dir)
    devices = list(devices or jax.local_devices())
    plan = _open_plan(spec, out_dir, chunk_size, devices, overwrite)
    if spec_text is not None and (overwrite or not (out_dir / "spec.toml").exists()):
        (out_dir / "spec.toml").write_text(spec_text)   # the spec the plan now describes
    pid, nproc = jax.process_index(), jax.process_count()
    mine = [c for c in range(plan["n_chunks"]) if c % nproc == pid]
    have = done_chunks(out_dir)
    todo = [c for c in mine if c not in have]
    skipped = [c for c in mine if c in have]
    label = "sweep" if nproc == 1 else f"sweep[{pid}/{nproc}]"
    bar = _Progress(len(mine), len(skipped), progress, label)

    mesh = Mesh(np.array(devices), ("batch",))
    sharding = NamedSharding(mesh, P("batch"))
    groups = plan["groups"]
    compiled: dict[int, tuple[Callable, int]] = {}
    r = plan["trajectories"]
    ndev = len(devices)
    for cid in todo:
        g = plan["chunks"][cid][0]
        if g not in compiled:
            cfg = group_config(spec, groups[g]["static"])
            size = min(plan["chunk_size"], len(groups[g]["points"]) * r)
            compiled[g] = (_sharded_batch(_trajectory_fn(cfg, spec), mesh), -(-size // ndev) * ndev)
        fn, batch = compiled[g]
        items = chunk_items(plan, cid)
        padded = np.concatenate([items, np.full(batch - items.size, items[-1])])
        point, traj = padded // r, padded % r
        values = {a: np.asarray([spec.points[a][p] for p in point],
                                dtype=np.uint32 if a in _INT_AXES else np.float64)
                  for a in spec.value_axes}
        args = jax.device_put((values, point.astype(np.uint32), traj.astype(np.uint32)), sharding)
        out = jax.device_get(fn(*args))
        arrays = {k: np.asarray(v)[: items.size] for k, v in out.items()}
        arrays["index"] = items
        arrays["process"] = np.asarray(pid)
        arrays["n_devices"] = np.asarray(ndev)
        write_chunk(out_dir, cid, arrays)
        bar.update()
        if on_chunk is not None:
            on_chunk(cid)

    if nproc > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("camobs_jax.sweep.done")
    missing = sorted(set(range(plan["n_chunks"])) - done_chunks(out_dir))
    dataset = None
    if pid == 0 and not missing:
        dataset = assemble(out_dir, plan)
        dataset.save(out_dir)
    return SweepRun(out_dir, plan["n_chunks"], todo, skipped, missing, dataset)


def merge_sweep(out_dir) -> SweepDataset:
    """Merge the chunk files of a finished sweep (e.g. copied together from hosts
    without a shared filesystem) into ``dataset.npz`` and ``summary.csv``."""
    out_dir = pathlib.Path(out_dir)
    if not (out_dir / "sweep.json").is_file():
        _err(f"{out_dir} is not a sweep directory (no sweep.json)")
    plan = read_json(out_dir / "sweep.json")
    missing = sorted(set(range(plan["n_chunks"])) - done_chunks(out_dir))
    if missing:
        shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
        _err(f"{out_dir}: {len(missing)} of {plan['n_chunks']} chunks are missing ({shown}); "
             "run the sweep again to resume")
    ds = assemble(out_dir, plan)
    ds.save(out_dir)
    return ds


def init_distributed(coordinator: str, num_processes: int, process_id: int, timeout_s: int = 300) -> None:
    """``jax.distributed.initialize`` for a multi-process sweep (call before any JAX work).

    A process whose peers never arrive aborts (SIGABRT) after ``timeout_s``."""
    if num_processes < 1 or not 0 <= process_id < num_processes:
        _err(f"--process-id must be in [0, {num_processes}), got {process_id}")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id,
                               initialization_timeout=int(timeout_s))
