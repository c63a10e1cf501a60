"""A sweep's results on disk, and as a labelled ``xarray.Dataset`` in memory.

Layout of a sweep directory::

    DIR/.lock                      the writer's lock (one writer at a time: ``_lock.py``)
    DIR/sweep.json                 the plan: spec, axes, point coordinates, chunks (written first)
    DIR/spec.toml                  the spec as given
    DIR/chunks/c000012.npz         one file per finished chunk (atomic rename: never half-written),
                                   carrying its chunk id and the plan's ``plan_id``
    DIR/chunks/c000012.npz.sha256  its checksum, written after it: a chunk counts as done
                                   only when the two agree (a damaged file is recomputed)
    DIR/dataset.npz/.json          the merged arrays and their labels
    DIR/summary.csv                one row per sweep point

:func:`load_sweep` returns an ``xarray.Dataset``: dimensions are the grid axes in spec
order (``mode = "grid"``) or ``sample`` (``mode = "random"``, the axes then being
coordinates along it), then ``trajectory``, and ``intrinsic`` (fx, fy, u0, v0) for
vector metrics (``time`` too with saved trajectories).

A sweep folder is self-contained: a symlink in it that leads out of it is refused
(never followed, so nothing outside is written or deleted), a chunk of another plan is
refused by name, and a non-empty folder without ``sweep.json`` is not written into."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import pathlib
import sys
import tempfile
import zipfile

import numpy as np

from .._camera import INTRINSIC_NAMES
from .._errors import CamobsInputError
from .._json import write_atomic, write_json
from .._limits import read_npz
from .._sweep_view import point_view
from ._plan import SweepPlan

DATASET_VERSION = 2
_CHUNK_DIR = "chunks"
_PROBE = ".probe."      # the writability test's file (removed at once)


# --- checked files (written whole: ``_json.write_atomic``) ---

def read_json(path) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CamobsInputError(f"{path} is not a readable JSON file ({err}); the sweep folder is damaged: "
                               "start it again with overwrite=True") from None
    if not isinstance(obj, dict):
        raise CamobsInputError(f"{path} holds no sweep record (a JSON {type(obj).__name__}, not an object)")
    return obj


def read_plan(out_dir) -> SweepPlan:
    """The plan a sweep folder's ``sweep.json`` holds."""
    path = pathlib.Path(out_dir) / "sweep.json"
    return SweepPlan.from_json(read_json(path), path)


def chunk_path(out_dir, chunk_id: int) -> pathlib.Path:
    return pathlib.Path(out_dir) / _CHUNK_DIR / f"c{chunk_id:06d}.npz"


def _digest(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_chunk(out_dir, chunk_id: int, arrays: dict, plan_id: str) -> None:
    """Store one finished chunk (``arrays`` holds ``index`` (C,) and the metric fields)
    with its id and the plan's, then its checksum."""
    path = chunk_path(out_dir, chunk_id)
    buf = io.BytesIO()
    np.savez(buf, **arrays, chunk_id=np.int64(chunk_id), plan_id=np.str_(plan_id))
    data = buf.getvalue()
    write_atomic(path, lambda f: f.write(data))
    digest = hashlib.sha256(data).hexdigest()
    write_atomic(path.with_name(path.name + ".sha256"), lambda f: f.write(digest.encode()))


# --- the folder: nothing outside it, nothing foreign in it ---

def _inside(root: pathlib.Path, path: pathlib.Path) -> bool:
    real, top = os.path.realpath(path), os.path.realpath(root)
    return real == top or real.startswith(top.rstrip(os.sep) + os.sep)


def check_folder(out_dir, *, writing: bool) -> None:
    """Refuse a sweep folder with a symlink that leads out of it (``chunks``, a chunk, a
    dataset file), and, when ``writing``, a non-empty folder that is not a sweep (no
    ``sweep.json``: nothing of it is deleted or overwritten) or one that cannot be written."""
    out_dir = pathlib.Path(out_dir)
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise CamobsInputError(f"{out_dir} exists and is not a folder")
    entries = list(out_dir.iterdir())
    chunk_dir = out_dir / _CHUNK_DIR
    if chunk_dir.is_dir() and _inside(out_dir, chunk_dir):
        entries += list(chunk_dir.iterdir())
    for p in entries:
        if p.is_symlink() and not _inside(out_dir, p):
            raise CamobsInputError(f"{p} is a symlink to {os.path.realpath(p)}, outside the sweep folder "
                                   f"{out_dir}; a sweep does not follow links out of its folder (remove the link)")
    if not writing:
        return
    from ._lock import LOCK_NAME

    ours = lambda name: name == LOCK_NAME or name.startswith(_PROBE)   # noqa: E731  (another process's, now)
    if not (out_dir / "sweep.json").is_file() and any(not ours(p.name) for p in out_dir.iterdir()):
        raise CamobsInputError(f"{out_dir} is not empty and holds no sweep (no sweep.json); give a new or "
                               "empty folder (nothing in it was changed)")
    for d in (out_dir, chunk_dir):
        if d.is_dir() and not _writable(d):
            raise CamobsInputError(f"the sweep folder {d} is read-only; make it writable or give another out_dir=")


def _writable(folder: pathlib.Path) -> bool:
    """Whether a file can be created in ``folder`` (tried: ``os.access`` says yes to root on a read-only mount)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=_PROBE)
    except OSError:
        return False
    os.close(fd)
    os.unlink(tmp)
    return True


def check_belongs(out_dir, chunk_id: int, plan_id: str | None) -> None:
    """Refuse, by name, a chunk written for another plan (another spec, seed or chunking)."""
    path = chunk_path(out_dir, chunk_id)
    with np.load(path, allow_pickle=False) as z:
        theirs = str(z["plan_id"]) if "plan_id" in z.files else None
        cid = int(z["chunk_id"]) if "chunk_id" in z.files else None
    if plan_id is not None and theirs is None:
        raise CamobsInputError(f"chunk {chunk_id} ({path}) carries no plan id (written by an older version of "
                               "camobs-jax); run the sweep again with overwrite=True")
    if theirs != plan_id:
        raise CamobsInputError(f"chunk {chunk_id} ({path}) belongs to another sweep (plan {theirs}, this sweep's "
                               f"is {plan_id}); remove it, or run with overwrite=True to recompute everything")
    if cid != chunk_id:
        raise CamobsInputError(f"{path} holds chunk {cid}, not chunk {chunk_id} (renamed or copied over "
                               "another); remove it")


def _chunk_ids(out_dir) -> list[int]:
    d = pathlib.Path(out_dir) / _CHUNK_DIR
    if not d.is_dir():
        return []
    return sorted(int(p.stem[1:]) for p in d.glob("c*.npz") if p.stem[1:].isdigit())


def chunk_problem(out_dir, chunk_id: int) -> str | None:
    """Why a chunk file on disk cannot be used (None if it is sound)."""
    path = chunk_path(out_dir, chunk_id)
    side = path.with_name(path.name + ".sha256")
    if not side.is_file():
        return "no checksum beside it (written by an interrupted run or an older version)"
    if side.read_text().strip() != _digest(path):
        return "its checksum does not match (truncated or altered after it was written)"
    try:
        with np.load(path) as z:
            z.files  # noqa: B018 - reading the index is the check
    except (zipfile.BadZipFile, OSError, ValueError) as err:
        return f"not a readable NPZ file ({err})"
    return None


def done_chunks(out_dir, *, repair: bool = False, plan: SweepPlan | None = None) -> set[int]:
    """The chunks on disk that are sound. With ``repair``, a damaged chunk is named on
    stderr and deleted, so that the caller recomputes it. With ``plan``, a sound chunk
    of another plan (or of another id) is refused (:func:`check_belongs`)."""
    good = set()
    for cid in _chunk_ids(out_dir):
        problem = chunk_problem(out_dir, cid)
        if problem is None:
            if plan is not None:
                check_belongs(out_dir, cid, plan.plan_id)
            good.add(cid)
        elif repair:
            path = chunk_path(out_dir, cid)
            print(f"warning: chunk {cid} ({path}) is damaged: {problem}; recomputing it", file=sys.stderr)
            path.unlink()
            side = path.with_name(path.name + ".sha256")
            if side.exists():
                side.unlink()
    return good


def read_chunk(out_dir, chunk_id: int) -> dict:
    return read_npz(chunk_path(out_dir, chunk_id))   # headers checked first (no pickles, within the budget)


# --- merging ---

def _fill_value(dtype):
    if np.issubdtype(dtype, np.floating):
        return np.nan
    if np.issubdtype(dtype, np.bool_):
        return False
    return -1


def assemble_arrays(out_dir, plan: SweepPlan) -> dict:
    """The chunk files under ``out_dir`` merged into arrays of shape (points..., R, ...)
    (missing items: ``done`` False, NaN/False/-1 elsewhere)."""
    n_pts, n_traj = plan.n_points, plan.trajectories
    fields = plan.fields
    n_items = n_pts * n_traj
    flat = {name: np.full((n_items, *shape), _fill_value(np.dtype(dt)), dtype=dt)
            for name, (shape, dt) in fields.items()}
    done = np.zeros(n_items, bool)
    for cid in sorted(done_chunks(out_dir, plan=plan)):
        if cid >= plan.n_chunks:
            continue
        ch = read_chunk(out_dir, cid)
        idx = ch["index"]
        for name in fields:
            flat[name][idx] = ch[name]
        done[idx] = True
    lead = tuple(plan.point_shape) + (n_traj,)
    data = {k: v.reshape(lead + v.shape[1:]) for k, v in flat.items()}
    data["done"] = done.reshape(lead)
    return data


def _coord(values):
    """A coordinate array: numbers as floats/ints, anything else (lists, tables) as strings."""
    if all(isinstance(v, bool) for v in values) or not all(isinstance(v, (int, float)) for v in values):
        return np.asarray([v if isinstance(v, str) else json.dumps(v) for v in values])
    return np.asarray(values)


def to_xarray(data: dict, plan: SweepPlan):
    """Label merged arrays (``assemble_arrays``) as an ``xarray.Dataset``."""
    import xarray as xr

    lead = list(plan.dims)
    coords = {"trajectory": np.arange(plan.trajectories), "intrinsic": list(INTRINSIC_NAMES)}
    if plan.mode == "grid":
        for a in plan.axes:
            coords[a] = _coord(plan.coords[a])
    else:
        coords["sample"] = np.arange(plan.n_points)
        for a in plan.axes:
            coords[a] = ("sample", _coord(plan.coords[a]))
    if plan.ts is not None:
        coords["time"] = np.asarray(plan.ts)
    variables = {}
    for name, arr in data.items():
        extra = arr.ndim - len(lead)
        dims = lead + (["intrinsic"] if extra == 1 else ["time", "intrinsic"] if extra == 2 else [])
        variables[name] = (dims, arr)
    attrs = {"mode": plan.mode, "axes": list(plan.axes), "value_axes": list(plan.value_axes), "spec": plan.spec,
             "metrics": plan.metrics, "seed": plan.seed, "common_random_numbers": plan.common_random_numbers,
             "status_names": list(plan.status_names), "complete": bool(np.all(data["done"]))}
    return xr.Dataset(variables, coords=coords, attrs=attrs)


def save_arrays(out_dir, data: dict, plan: SweepPlan) -> None:
    out_dir = pathlib.Path(out_dir)
    meta = {"version": DATASET_VERSION, "plan": plan.to_json(labels=True),
            "variables": {k: list(v.shape) for k, v in data.items()}}
    buf = io.BytesIO()
    np.savez(buf, **data)
    write_atomic(out_dir / "dataset.npz", lambda f: f.write(buf.getvalue()))
    write_json(out_dir / "dataset.json", meta)
    ds = to_xarray(data, plan)
    rows = summary(ds)

    def write_csv(f):
        s = io.StringIO()
        if rows:
            wr = csv.DictWriter(s, fieldnames=list(rows[0]))
            wr.writeheader()
            for r in rows:
                wr.writerow({k: _csv(v) for k, v in r.items()})
        f.write(s.getvalue().encode())

    write_atomic(out_dir / "summary.csv", write_csv)


def load_sweep(out_dir):
    """A sweep directory as an ``xarray.Dataset``: the merged dataset if the sweep
    finished, else whatever chunks are done so far (``attrs["complete"]`` is False)."""
    out_dir = pathlib.Path(out_dir)
    check_folder(out_dir, writing=False)
    if (out_dir / "dataset.npz").is_file() and (out_dir / "dataset.json").is_file():
        meta = read_json(out_dir / "dataset.json")
        if meta.get("version") == DATASET_VERSION:
            data = read_npz(out_dir / "dataset.npz")
            return to_xarray(data, SweepPlan.from_json(meta.get("plan", {}), out_dir / "dataset.json", labels=True))
    if (out_dir / "sweep.json").is_file():
        plan = read_plan(out_dir)
        return to_xarray(assemble_arrays(out_dir, plan), plan)
    raise CamobsInputError(f"{out_dir} is not a sweep directory (no dataset.json or sweep.json)")


# --- summary: one row per point ---


def summary(ds) -> list[dict]:
    """One row per point: axis values and Monte Carlo statistics (see README)."""
    coords, flat, n_points = point_view(ds)
    done, fail, conv = flat("done"), flat("failed"), flat("converged")
    tconv = flat("converge_time")
    fin, rms, out = np.abs(flat("final_error")), flat("rms_error"), flat("output_rms")
    ok = flat("scene_ok")
    status = flat("status")
    names = list(ds.attrs.get("status_names") or [])
    rows = []
    for p in range(n_points):
        row = {a: coords[a][p] for a in coords}
        d = done[p]
        good = d & ~fail[p]
        n = int(d.sum())
        row["n"] = n
        row["scene_ok"] = _frac(ok[p][d])
        row["failed"] = _frac(fail[p][d])
        row["converged"] = _frac(conv[p][d])
        c = tconv[p][d & conv[p]]
        row["t_conv_median_s"] = float(np.median(c)) if c.size else float("inf")
        # time by which 90 % of all runs converged (never-converged runs count as inf)
        every = np.where(conv[p][d], tconv[p][d], np.inf)
        row["t_conv_p90_s"] = float(np.percentile(every, 90, method="higher")) if n else float("inf")
        for j, name in enumerate(INTRINSIC_NAMES):
            row[f"abs_final_{name}_median_px"] = _med(fin[p][good, j])
        for j, name in enumerate(INTRINSIC_NAMES):
            row[f"rms_{name}_median_px"] = _med(rms[p][good, j])
        row["output_rms_median_px"] = _med(out[p][good])
        # every result a run ended with (invalid_input, no_scene, diverged, ...), counted
        codes, counts = np.unique(status[p][d], return_counts=True)
        row["status_counts"] = {(names[c] if 0 <= c < len(names) else str(c)): int(n) for c, n in zip(codes, counts)}
        rows.append(row)
    return rows


def summary_text(ds, max_rows: int = 40) -> str:
    rows = summary(ds)
    if not rows:
        return "(empty sweep)"
    cols = list(ds.attrs["axes"]) + ["n", "failed", "converged", "t_conv_median_s",
                                     "abs_final_fx_median_px", "rms_fx_median_px", "rms_u0_median_px"]
    head = {"failed": "fail", "converged": "conv", "t_conv_median_s": "t_conv(s)",
            "abs_final_fx_median_px": "|fx_end|", "rms_fx_median_px": "rms_fx", "rms_u0_median_px": "rms_u0"}
    table = [[head.get(c, c) for c in cols]]
    for r in rows[:max_rows]:
        table.append([_fmt(r[c]) for c in cols])
    w = [max(len(t[i]) for t in table) for i in range(len(cols))]
    lines = ["  ".join(s.rjust(w[i]) for i, s in enumerate(t)) for t in table]
    if len(rows) > max_rows:
        lines.append(f"... {len(rows) - max_rows} more rows in summary.csv")
    return "\n".join(lines)


def _frac(x) -> float:
    return float(np.mean(x)) if np.size(x) else float("nan")


def _med(x) -> float:
    return float(np.median(x)) if np.size(x) else float("nan")


def _fmt(v) -> str:
    if isinstance(v, float):
        return "inf" if np.isinf(v) else f"{v:.4g}"
    return str(v)


def _csv(v):
    if isinstance(v, float) and not np.isfinite(v):
        return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, sort_keys=True)
    return v


def select(ds, selection: dict):
    """Fix axes to values, e.g. ``select(ds, {"noise.std": 0.316})``: a grid axis is
    dropped, a random-mode axis keeps the samples whose value matches. The fixed
    values are kept in ``attrs["fixed"]`` (plots name them)."""
    for axis, value in selection.items():
        if axis not in ds.attrs["axes"]:
            raise CamobsInputError(f"no axis {axis!r} in this sweep (axes: {', '.join(ds.attrs['axes'])})")
        vals = ds[axis].values
        if vals.dtype.kind in "fiu":
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise CamobsInputError(f"{axis} takes numbers, got {value!r}") from None
            hits = np.nonzero(np.isclose(vals.astype(float), value, rtol=1e-9, atol=0))[0]
        else:
            hits = np.nonzero(vals == (value if isinstance(value, str) else json.dumps(value)))[0]
        if not hits.size:
            raise CamobsInputError(f"{axis} = {value!r} is not in the sweep (values: {vals.tolist()})")
        attrs = dict(ds.attrs, fixed=dict(ds.attrs.get("fixed", {}), **{axis: vals[hits[0]].item()}))
        if ds.attrs["mode"] == "grid":
            ds = ds.isel({axis: int(hits[0])}).drop_vars(axis)
            attrs["axes"] = [a for a in ds.attrs["axes"] if a != axis]
        else:
            ds = ds.isel(sample=hits)
        ds.attrs = attrs
    return ds
