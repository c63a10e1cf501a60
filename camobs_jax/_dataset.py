"""A sweep's results on disk and in memory: a small labelled dataset.

Layout of a sweep directory (plain NumPy ``.npz`` + JSON, no extra dependency)::

    DIR/sweep.json          the plan: spec, axes, point coordinates, chunks (written first)
    DIR/spec.toml           the spec as given
    DIR/chunks/c000012.npz  one file per finished chunk (atomic rename: never half-written)
    DIR/dataset.npz/.json   the merged, labelled dataset (``load_sweep`` reads it)
    DIR/summary.csv         one row per sweep point

Arrays have leading dimensions ``dims``: the grid axes in spec order (``mode = "grid"``)
or ``"sample"`` (``mode = "random"``), then ``"trajectory"``; vector metrics add a
trailing ``"intrinsic"`` dimension (fx, fy, u0, v0)."""

import csv
import json
import os
import pathlib
import tempfile

import numpy as np

from ._camera import INTRINSIC_NAMES
from ._errors import CamobsInputError

DATASET_VERSION = 1
_CHUNK_DIR = "chunks"


# --- atomic files ---

def _atomic_write(path: pathlib.Path, write) -> None:
    """Write through a temporary file in the same folder, then rename: a SIGKILL
    leaves either the old state or the complete new file, never a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj) -> None:
    _atomic_write(pathlib.Path(path), lambda f: f.write(json.dumps(obj, indent=1, sort_keys=True).encode()))


def read_json(path) -> dict:
    with open(path) as f:
        return json.load(f)


def chunk_path(out_dir, chunk_id: int) -> pathlib.Path:
    return pathlib.Path(out_dir) / _CHUNK_DIR / f"c{chunk_id:06d}.npz"


def write_chunk(out_dir, chunk_id: int, arrays: dict) -> None:
    """Store one finished chunk (``arrays`` holds ``index`` (C,) and the metric fields)."""
    _atomic_write(chunk_path(out_dir, chunk_id), lambda f: np.savez(f, **arrays))


def done_chunks(out_dir) -> set[int]:
    d = pathlib.Path(out_dir) / _CHUNK_DIR
    if not d.is_dir():
        return set()
    return {int(p.stem[1:]) for p in d.glob("c*.npz") if p.stem[1:].isdigit()}


def read_chunk(out_dir, chunk_id: int) -> dict:
    with np.load(chunk_path(out_dir, chunk_id)) as z:
        return {k: z[k] for k in z.files}


# --- the labelled dataset ---

def _fill_value(dtype):
    if np.issubdtype(dtype, np.floating):
        return np.nan
    if np.issubdtype(dtype, np.bool_):
        return False
    return -1


class SweepDataset:
    """Labelled sweep results.

    ``ds["converge_time"]`` is an array of shape ``ds.shape`` (leading ``ds.dims``);
    ``ds["rms_error.fx"]`` picks one intrinsic of a vector metric. ``ds.coords[axis]``
    are an axis's values (per grid index, or per sample in random mode);
    ``ds.done`` marks trajectories that were computed (all of them once complete)."""

    def __init__(self, data: dict, dims: tuple, coords: dict, attrs: dict):
        self.data = dict(data)
        self.dims = tuple(dims)
        self.coords = {k: list(v) for k, v in coords.items()}
        self.attrs = dict(attrs)

    # shape and labels
    @property
    def mode(self) -> str:
        return self.attrs.get("mode", "grid")

    @property
    def axes(self) -> tuple[str, ...]:
        return tuple(self.attrs.get("axes", [d for d in self.dims if d not in ("sample", "trajectory")]))

    @property
    def shape(self) -> tuple[int, ...]:
        return self.data["done"].shape

    @property
    def point_shape(self) -> tuple[int, ...]:
        return self.shape[:-1]

    @property
    def n_points(self) -> int:
        return int(np.prod(self.point_shape))

    @property
    def n_trajectories(self) -> int:
        return self.shape[-1]

    @property
    def done(self) -> np.ndarray:
        return self.data["done"]

    @property
    def complete(self) -> bool:
        return bool(np.all(self.data["done"]))

    def keys(self):
        return self.data.keys()

    def __contains__(self, name):
        try:
            self[name]
        except KeyError:
            return False
        return True

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self.data:
            return self.data[name]
        base, _, comp = name.rpartition(".")
        if base in self.data and comp in INTRINSIC_NAMES and self.data[base].ndim == len(self.shape) + 1:
            return self.data[base][..., INTRINSIC_NAMES.index(comp)]
        raise KeyError(f"no metric {name!r} in this sweep (have: {', '.join(self.metric_names())})")

    def metric_names(self) -> list[str]:
        out = []
        for k, v in self.data.items():
            if k in ("done",) or v.shape[: len(self.shape)] != self.shape:
                continue
            if v.ndim == len(self.shape) + 1 and v.shape[-1] == 4:
                out += [f"{k}.{c}" for c in INTRINSIC_NAMES]
            elif v.ndim == len(self.shape):
                out.append(k)
        return out

    # per-point views (points flattened in C order over the grid)
    def flat(self, name: str) -> np.ndarray:
        a = self[name]
        return a.reshape((self.n_points,) + a.shape[len(self.point_shape):])

    def point_coords(self, axis: str) -> list:
        """The value of ``axis`` at every point (length ``n_points``)."""
        if axis not in self.coords:
            raise KeyError(f"no axis {axis!r} (axes: {', '.join(self.axes)})")
        if self.mode == "random":
            return list(self.coords[axis])
        i = self.dims.index(axis)
        idx = np.unravel_index(np.arange(self.n_points), self.point_shape)[i]
        return [self.coords[axis][j] for j in idx]

    def sel(self, selection: dict) -> "SweepDataset":
        """Fix grid axes to values, e.g. ``ds.sel({"noise.std": 0.316})`` (grid mode drops
        the axis; random mode keeps the samples whose value matches)."""
        ds = self
        for axis, value in selection.items():
            vals = ds.coords.get(axis)
            if vals is None:
                raise KeyError(f"no axis {axis!r} (axes: {', '.join(ds.axes)})")
            hits = [i for i, v in enumerate(vals) if _same(v, value)]
            if not hits:
                raise KeyError(f"{axis} = {value!r} is not in the sweep (values: {vals})")
            if ds.mode == "random":
                keep = np.asarray(hits)
                data = {k: v[keep] for k, v in ds.data.items()}
                coords = {k: ([c[i] for i in keep] if k != "trajectory" else c) for k, c in ds.coords.items()}
                ds = SweepDataset(data, ds.dims, coords, ds.attrs)
            else:
                d = ds.dims.index(axis)
                data = {k: np.take(v, hits[0], axis=d) for k, v in ds.data.items()}
                coords = {k: c for k, c in ds.coords.items() if k != axis}
                attrs = dict(ds.attrs, axes=[a for a in ds.axes if a != axis],
                             fixed=dict(ds.attrs.get("fixed", {}), **{axis: value}))
                ds = SweepDataset(data, ds.dims[:d] + ds.dims[d + 1:], coords, attrs)
        return ds

    # summary
    def summary(self) -> list[dict]:
        """One row per point: axis values and Monte Carlo statistics (see README)."""
        rows = []
        done = self.flat("done")
        div = self.flat("diverged")
        conv = self.flat("converged")
        tconv = self.flat("converge_time")
        fin = np.abs(self.flat("final_error"))
        rms = self.flat("rms_error")
        out = self.flat("output_rms")
        ok = self.flat("scene_ok") if "scene_ok" in self.data else np.ones_like(done)
        for p in range(self.n_points):
            row = {a: self.point_coords(a)[p] for a in self.axes}
            d = done[p]
            good = d & ~div[p]
            n = int(d.sum())
            row["n"] = n
            row["scene_ok"] = _frac(ok[p][d])
            row["diverged"] = _frac(div[p][d])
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
            rows.append(row)
        return rows

    def summary_text(self, max_rows: int = 40) -> str:
        rows = self.summary()
        if not rows:
            return "(empty sweep)"
        cols = list(self.axes) + ["n", "diverged", "converged", "t_conv_median_s",
                                  "abs_final_fx_median_px", "rms_fx_median_px", "rms_u0_median_px"]
        head = {"diverged": "div", "converged": "conv", "t_conv_median_s": "t_conv(s)",
                "abs_final_fx_median_px": "|fx_end|", "rms_fx_median_px": "rms_fx", "rms_u0_median_px": "rms_u0"}
        table = [[head.get(c, c) for c in cols]]
        for r in rows[:max_rows]:
            table.append([_fmt(r[c]) for c in cols])
        w = [max(len(t[i]) for t in table) for i in range(len(cols))]
        lines = ["  ".join(s.rjust(w[i]) for i, s in enumerate(t)) for t in table]
        if len(rows) > max_rows:
            lines.append(f"... {len(rows) - max_rows} more rows in summary.csv")
        return "\n".join(lines)

    # files
    def save(self, out_dir) -> None:
        out_dir = pathlib.Path(out_dir)
        meta = {"version": DATASET_VERSION, "dims": list(self.dims), "coords": self.coords,
                "attrs": self.attrs, "variables": {k: list(v.shape) for k, v in self.data.items()}}
        _atomic_write(out_dir / "dataset.npz", lambda f: np.savez(f, **self.data))
        write_json(out_dir / "dataset.json", meta)
        rows = self.summary()

        def write_csv(f):
            import io

            s = io.StringIO()
            if rows:
                wr = csv.DictWriter(s, fieldnames=list(rows[0]))
                wr.writeheader()
                for r in rows:
                    wr.writerow({k: _csv(v) for k, v in r.items()})
            f.write(s.getvalue().encode())

        _atomic_write(out_dir / "summary.csv", write_csv)

    def __repr__(self):
        dims = ", ".join(f"{d}: {n}" for d, n in zip(self.dims, self.shape))
        state = "complete" if self.complete else f"{int(self.done.sum())}/{self.done.size} done"
        return f"SweepDataset({dims}; {state}; metrics: {', '.join(sorted(self.data))})"


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return bool(np.isclose(a, b, rtol=1e-12, atol=0))
    return a == b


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
    if isinstance(v, (list, tuple)):
        return json.dumps(v)
    return v


def assemble(out_dir, plan: dict) -> SweepDataset:
    """Merge the chunk files under ``out_dir`` into a dataset (missing items: ``done`` False)."""
    n_pts, n_traj = plan["n_points"], plan["trajectories"]
    fields = plan["fields"]
    n_items = n_pts * n_traj
    flat = {name: np.full((n_items, *shape), _fill_value(np.dtype(dt)), dtype=dt)
            for name, (shape, dt) in fields.items()}
    done = np.zeros(n_items, bool)
    for cid in sorted(done_chunks(out_dir)):
        if cid >= plan["n_chunks"]:
            continue
        ch = read_chunk(out_dir, cid)
        idx = ch["index"]
        for name in fields:
            flat[name][idx] = ch[name]
        done[idx] = True
    lead = tuple(plan["point_shape"]) + (n_traj,)
    data = {k: v.reshape(lead + v.shape[1:]) for k, v in flat.items()}
    data["done"] = done.reshape(lead)
    coords = dict(plan["coords"])
    coords["trajectory"] = list(range(n_traj))
    attrs = {"mode": plan["mode"], "axes": plan["axes"], "spec": plan["spec"], "metrics": plan["metrics"],
             "seed": plan["seed"], "common_random_numbers": plan["common_random_numbers"],
             "components": list(INTRINSIC_NAMES), "ts": plan.get("ts")}
    return SweepDataset(data, plan["dims"], coords, attrs)


def load_sweep(out_dir) -> SweepDataset:
    """Load a sweep directory in one call: the merged dataset if the sweep finished,
    else whatever chunks are done so far (``ds.complete`` is False)."""
    out_dir = pathlib.Path(out_dir)
    if (out_dir / "dataset.npz").is_file() and (out_dir / "dataset.json").is_file():
        meta = read_json(out_dir / "dataset.json")
        with np.load(out_dir / "dataset.npz") as z:
            data = {k: z[k] for k in z.files}
        return SweepDataset(data, meta["dims"], meta["coords"], meta["attrs"])
    if (out_dir / "sweep.json").is_file():
        return assemble(out_dir, read_json(out_dir / "sweep.json"))
    raise CamobsInputError(f"{out_dir} is not a sweep directory (no dataset.json or sweep.json)")
