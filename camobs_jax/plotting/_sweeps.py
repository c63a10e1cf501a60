"""Figures of a sweep's dataset (``cj.load_sweep``).

- :func:`plot_metric_vs_axis`: a metric against one axis; median and Monte Carlo
  spread (25–75 % and 5–95 % bands) over trajectories and the other axes, one line
  per value of an optional ``by`` axis; fractions (converged, failed) with 95 %
  Wilson intervals.
- :func:`plot_heatmap`: a statistic of a metric over two axes of a grid.
- :func:`plot_convergence_histogram`: histograms of the time to converge.
- :func:`plot_sweep`: the standard set of the above, written into a folder."""

import pathlib

import numpy as np
from matplotlib.figure import Figure

from .._camera import INTRINSIC_NAMES
from .._errors import CamobsInputError
from .._sweep_view import point_view


class _View:
    """An ``xarray.Dataset`` of a sweep seen as points × trajectories (what the
    figures pool over), with metric names such as ``rms_error.fx``."""

    def __init__(self, ds):
        self.ds = ds
        self.coords_at, self._flat, self.n_points = point_view(ds)
        self.attrs = ds.attrs
        self.mode = ds.attrs["mode"]
        self.axes = tuple(ds.attrs["axes"])
        self.n_trajectories = ds.sizes["trajectory"]

    def metric_names(self) -> list[str]:
        out = []
        for k, v in self.ds.data_vars.items():
            if k == "done" or "time" in v.dims:
                continue
            out += [f"{k}.{c}" for c in INTRINSIC_NAMES] if "intrinsic" in v.dims else [k]
        return out

    def __contains__(self, name) -> bool:
        return name in self.metric_names() or name in ("done",)

    def flat(self, name: str) -> np.ndarray:
        base, _, comp = name.rpartition(".")
        if name not in self.ds and base in self.ds and comp in INTRINSIC_NAMES:
            return self._flat(base)[..., INTRINSIC_NAMES.index(comp)]
        return self._flat(name)

    def point_coords(self, axis: str) -> list:
        if axis not in self.coords_at:
            raise CamobsInputError(f"no axis {axis!r} (axes: {', '.join(self.axes)})")
        return self.coords_at[axis]


def _view(ds) -> _View:
    return ds if isinstance(ds, _View) else _View(ds)

_AXIS_LABELS = {
    "noise.std": "pixel noise σ (px)",
    "noise.variance": "pixel noise variance (px²)",
    "noise.gyro_std": "gyro noise σ (rad/s)",
    "observer.gain_scale": "gain scale (× Λ)",
    "observer.k": "output gain k (1/s)",
    "observer.rate": "design rate of Λ = rate·k·Ĝ⁻¹ (1/s)",
    "observer.gains": "gain design",
    "motion.amplitude": "ω amplitude (× eq 27)",
    "scene.n_points": "feature points N",
    "scene.seed": "scene seed",
    "noise.seed": "noise seed",
}
_METRIC_LABELS = {
    "converge_time": "time to converge (s)",
    "converged": "fraction converged",
    "failed": "fraction failed (not successful)",
    "scene_ok": "fraction of valid scenes",
    "output_rms": "output-error RMS after settle (px)",
    "max_rel_error": "max relative error over the run",
}
_FRACTIONS = ("converged", "failed", "scene_ok")


def axis_label(axis: str) -> str:
    if axis in _AXIS_LABELS:
        return _AXIS_LABELS[axis]
    for c in ("fx", "fy", "u0", "v0"):
        if axis == f"observer.initial.{c}":
            return f"initial guess {c} (px)"
        if axis == f"camera.{c}":
            return f"true {c} (px)"
    if axis.startswith("observer.k_param"):
        return f"parameter gain {axis.split('.', 1)[1]}"
    return axis


def metric_label(metric: str, ds=None) -> str:
    eps = ""
    if ds is not None and "metrics" in ds.attrs:
        eps = f" ±{100 * ds.attrs['metrics']['epsilon']:g} %"
    if metric == "converge_time":
        return f"time to converge to{eps} (s)"
    if metric in _METRIC_LABELS:
        return _METRIC_LABELS[metric]
    base, _, comp = metric.rpartition(".")
    if base == "rms_error":
        return f"RMS error of {comp} after settle (px)"
    if base == "final_error":
        return f"final error of {comp} (px)"
    return metric


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _axis_groups(ds, axis: str, max_levels: int = 20):
    """[(x value or label, boolean mask over points)] in axis order; a random-mode
    axis with more than ``max_levels`` distinct values is cut into 10 quantile bins
    (grid axes keep every level)."""
    vals = ds.point_coords(axis)
    if all(_is_num(v) for v in vals):
        arr = np.asarray(vals, float)
        uniq = np.unique(arr)
        if ds.mode == "grid" or uniq.size <= max_levels:
            return [(float(u), np.isclose(arr, u, rtol=1e-12, atol=0)) for u in uniq], True
        edges = np.unique(np.quantile(arr, np.linspace(0, 1, 11)))
        idx = np.clip(np.searchsorted(edges, arr, side="right") - 1, 0, edges.size - 2)
        out = []
        for b in range(edges.size - 1):
            m = idx == b
            if m.any():
                out.append((float(np.median(arr[m])), m))
        return out, True
    keys = []
    for v in vals:
        if str(v) not in keys:
            keys.append(str(v))
    return [(k, np.array([str(v) == k for v in vals])) for k in keys], False


def _values(ds, metric: str, mask) -> np.ndarray:
    x = ds.flat(metric)[mask]
    done = ds.flat("done")[mask]
    return x[done]


def _wilson(k: int, n: int, z: float = 1.96):
    if n == 0:
        return np.nan, np.nan, np.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return p, max(0.0, c - h), min(1.0, c + h)


def _logscale(values) -> bool:
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    return bool(v.size > 1 and np.all(v > 0) and v.max() / v.min() >= 20)


def plot_metric_vs_axis(ds, metric: str, axis: str, *, by: str | None = None, ax=None,
                        exclude_failed: bool = True, min_runs: int = 3, min_fraction: float = 0.1):
    """Median and spread of ``metric`` against ``axis`` (one line per ``by`` value).

    Quantiles are over finite values of the trajectories that did not fail (see the
    ``failed`` metric for those); a point is left out when fewer than ``min_runs``
    or ``min_fraction`` of its runs remain. How many runs that did not fail had no finite
    value (for ``converge_time``: never converged) is written next to each point."""
    ds = _view(ds)
    if ax is None:
        ax = Figure(figsize=(6, 4)).add_subplot()
    series = [(None, np.ones(ds.n_points, bool))]
    if by is not None:
        series = _axis_groups(ds, by)[0]
    groups, numeric = _axis_groups(ds, axis)
    xs_all = [g[0] for g in groups]
    xpos = np.asarray(xs_all, float) if numeric else np.arange(len(groups), dtype=float)
    is_frac = metric in _FRACTIONS
    colors = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7"]
    ys_seen = []
    for si, (sval, smask) in enumerate(series):
        col = colors[si % len(colors)]
        med, q25, q75, q05, q95, left = [], [], [], [], [], []
        for _, gmask in groups:
            m = gmask & smask
            v = _values(ds, metric, m)
            if is_frac:
                p, lo, hi = _wilson(int(np.sum(v)), v.size)
                med.append(p)
                q25.append(lo)
                q75.append(hi)
                continue
            n_all = v.size
            if exclude_failed:
                v = v[~_values(ds, "failed", m)]
            fin = v[np.isfinite(v)]
            left.append(v.size - fin.size if v.size else 0)
            if fin.size < max(min_runs, min_fraction * n_all) or fin.size == 0:
                # too few runs left (the rest failed) for a median to mean anything
                med.append(np.nan)
                q25.append(np.nan)
                q75.append(np.nan)
                q05.append(np.nan)
                q95.append(np.nan)
                continue
            med.append(np.median(fin))
            a, b, c, d = np.percentile(fin, [25, 75, 5, 95])
            q25.append(a)
            q75.append(b)
            q05.append(c)
            q95.append(d)
        label = None if sval is None else f"{by} = {sval}"
        ax.plot(xpos, med, "o-", color=col, label=(label or "median") if not is_frac else (label or "fraction"))
        if is_frac:
            ax.fill_between(xpos, q25, q75, color=col, alpha=0.25, lw=0,
                            label="95 % interval" if si == 0 else None)
        else:
            ax.fill_between(xpos, q25, q75, color=col, alpha=0.3, lw=0, label="25–75 %" if si == 0 else None)
            ax.fill_between(xpos, q05, q95, color=col, alpha=0.12, lw=0, label="5–95 %" if si == 0 else None)
            word = "never converged" if metric == "converge_time" else "non-finite"
            for x, y, n_left in zip(xpos, med, left):
                if n_left:
                    ax.annotate(f"{n_left} {word}", (x, y if np.isfinite(y) else 0), textcoords="offset points",
                                xytext=(3, 5), fontsize=7, color=col)
            ys_seen += list(q05) + list(q95)
    pos = [x for x in xs_all if numeric and x > 0]
    if numeric and _logscale(xs_all):
        ax.set_xscale("log")
        ax.set_xlim(min(xs_all) / 1.5, max(xs_all) * 1.5)   # the whole axis, even where all runs failed
    elif numeric and min(xs_all) == 0 and _logscale(pos):
        # 0 plus values over decades (noise σ = 0, 0.01, ..., 1): logarithmic above the smallest one
        ax.set_xscale("symlog", linthresh=min(pos), linscale=0.5)
        ax.set_xlim(-0.2 * min(pos), max(pos) * 1.5)
    elif numeric and len(xs_all) > 1:
        pad = 0.05 * (max(xs_all) - min(xs_all))
        ax.set_xlim(min(xs_all) - pad, max(xs_all) + pad)
    if not numeric:
        ax.set_xticks(xpos, [str(x) for x in xs_all])
    base = metric.rpartition(".")[0]
    if base == "final_error":
        ax.axhline(0.0, color="k", lw=0.8, ls="--", label="truth (zero error)")
    elif is_frac:
        ax.set_ylim(-0.02, 1.02)
    elif metric == "converge_time" and "spec" in ds.attrs:
        dur = ds.attrs["spec"].get("motion", {}).get("duration")
        if dur is not None:
            ax.axhline(float(dur), color="k", lw=0.8, ls=":", label="end of run")
            ax.set_ylim(0.0, 1.05 * float(dur))
    elif (base == "rms_error" or metric in ("output_rms", "max_rel_error")) and _logscale(ys_seen):
        ax.set_yscale("log")
    ax.set_xlabel(axis_label(axis))
    ax.set_ylabel(metric_label(metric, ds))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def heatmap_values(ds, metric: str, x_axis: str, y_axis: str, stat: str | None = None,
                   min_runs: int = 3, min_fraction: float = 0.1):
    """The cells of :func:`plot_heatmap`: ``(z (ny, nx), failed fraction (ny, nx),
    x groups, y groups, stat)``; an error-metric cell is NaN when fewer than
    ``min_runs`` or ``min_fraction`` of its runs did not fail."""
    ds = _view(ds)
    is_frac = metric in _FRACTIONS
    stat = stat or ("mean" if is_frac else "median")
    gx, _ = _axis_groups(ds, x_axis)
    gy, _ = _axis_groups(ds, y_axis)
    z = np.full((len(gy), len(gx)), np.nan)
    fail_frac = np.zeros(z.shape)
    for i, (_, my) in enumerate(gy):
        for j, (_, mx) in enumerate(gx):
            m = mx & my
            v = _values(ds, metric, m).astype(float)
            fail = _values(ds, "failed", m)
            fail_frac[i, j] = fail.mean() if fail.size else np.nan
            if not is_frac and metric != "converge_time":   # as plot_metric_vs_axis
                n_all = v.size
                v = v[~fail]
                v = v[np.isfinite(v)]
                if v.size < max(min_runs, min_fraction * n_all):
                    continue
            if v.size:
                z[i, j] = np.mean(v) if stat == "mean" else np.median(v)
    return z, fail_frac, gx, gy, stat


def _tick(v) -> str:
    if not _is_num(v):
        return str(v)
    if v == 0 or 0.01 <= abs(v) < 1000:
        return f"{v:.3g}"
    return f"{v:.2g}".replace("e+0", "e").replace("e-0", "e-").replace("e+", "e")


def plot_heatmap(ds, metric: str, x_axis: str, y_axis: str, *, stat: str | None = None, ax=None,
                 norm=None):
    """``stat`` (median; mean for fractions) of ``metric`` on the (x_axis, y_axis) grid,
    pooled over other axes and trajectories; cells print their value. Error metrics
    leave failed runs out, and a cell where fewer than 10 % (or 3) runs are left
    prints the failed percentage instead. For ``converge_time`` the median counts
    every run, those that never converged as ∞ (grey cells). Pass a shared ``norm``
    to compare panels."""
    ds = _view(ds)
    if ax is None:
        ax = Figure(figsize=(6, 4.5)).add_subplot()
    z, fail_frac, gx, gy, stat = heatmap_values(ds, metric, x_axis, y_axis, stat)
    finite = np.where(np.isfinite(z), z, np.nan)
    if norm is None:
        from matplotlib.colors import LogNorm, Normalize

        vals = finite[np.isfinite(finite)].ravel()
        log = metric not in _FRACTIONS and _logscale(vals)
        norm = LogNorm() if log else Normalize()
    im = ax.imshow(np.ma.masked_invalid(finite), origin="lower", aspect="auto", cmap="viridis", norm=norm)
    ax.set_facecolor("0.8")   # ∞ / empty / failed cells
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            if np.isfinite(z[i, j]):
                t, col = f"{z[i, j]:.3g}", "k" if float(im.norm(z[i, j])) > 0.6 else "w"
            elif np.isinf(z[i, j]):
                t, col = "∞", "k"
            else:
                t, col = (f"{100 * fail_frac[i, j]:.0f}%\nfailed" if fail_frac[i, j] > 0 else "–"), "k"
            ax.text(j, i, t, ha="center", va="center", fontsize=7, color=col)
    rot = 45 if len(gx) > 8 else 0
    ax.set_xticks(range(len(gx)), [_tick(g[0]) for g in gx], rotation=rot)
    ax.set_yticks(range(len(gy)), [_tick(g[0]) for g in gy])
    ax.set_xlabel(axis_label(x_axis))
    ax.set_ylabel(axis_label(y_axis))
    cb = ax.figure.colorbar(im, ax=ax)
    cb.set_label(f"{stat} {metric_label(metric, ds)}")
    ax.set_title(f"{stat} of {metric}" + (" (grey ∞: median run never converged)" if metric == "converge_time" else ""),
                 fontsize=9)
    return ax


def plot_convergence_histogram(ds, *, by: str | None = None, ax=None, bins: int = 30):
    """Histogram of the time to converge over converged runs, one step curve per
    ``by`` value; the legend gives the fraction converged."""
    ds = _view(ds)
    if ax is None:
        ax = Figure(figsize=(6, 4)).add_subplot()
    series = [(None, np.ones(ds.n_points, bool))] if by is None else _axis_groups(ds, by)[0]
    t_all = _values(ds, "converge_time", np.ones(ds.n_points, bool))
    t_fin = t_all[np.isfinite(t_all)]
    dur = ds.attrs.get("spec", {}).get("motion", {}).get("duration", float(t_fin.max()) if t_fin.size else 1.0)
    edges = np.linspace(0.0, float(dur), bins + 1)
    for si, (sval, m) in enumerate(series):
        t = _values(ds, "converge_time", m)
        conv = t[np.isfinite(t)]
        # the axis by its label, unit included ("pixel noise σ (px) = 0.316")
        name = "all runs" if sval is None else f"{axis_label(by)} = {sval:.3g}" if _is_num(sval) \
            else f"{axis_label(by)} = {sval}"
        lab = f"{name}: {100 * conv.size / max(t.size, 1):.0f} % of {t.size} converged"
        if conv.size:
            lab += f", median {np.median(conv):.2f} s"
        ax.hist(conv, bins=edges, histtype="step", lw=1.5, color=f"C{si % 10}", label=lab)
    ax.axvline(float(dur), color="k", ls=":", lw=0.8, label="end of run")
    hold = ds.attrs.get("metrics", {}).get("hold", 0.0)
    if hold:
        ax.axvline(float(dur) - hold, color="0.4", ls="--", lw=0.8,
                   label=f"latest counted (in band ≥ {hold:g} s before the end)")
    ax.set_xlabel(metric_label("converge_time", ds))
    ax.set_ylabel("number of runs")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return ax


DEFAULT_METRICS = ("converge_time", "converged", "rms_error.fx", "rms_error.u0", "output_rms", "failed")


def plot_sweep(ds, out_dir, *, name: str = "sweep", metrics=None, fmt: str = "png") -> list[pathlib.Path]:
    """The standard figures of a sweep's dataset (``cj.load_sweep(DIR)``, after
    ``sweeps.select`` where axes are fixed) into ``out_dir``; returns the files written.
    Each figure's title starts with ``name`` and says which axes it fixed and pooled."""
    ds = _view(ds)
    fixed = ", ".join(f"{a} = {v}" for a, v in ds.attrs.get("fixed", {}).items())
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = list(metrics or DEFAULT_METRICS)
    for m in metrics:
        if m not in ds:
            raise CamobsInputError(f"no metric {m!r} in {name} (have: {', '.join(ds.metric_names())})")
    levels = {a: len(_axis_groups(ds, a)[0]) for a in ds.axes}
    varied = [a for a in ds.axes if levels[a] > 1]
    written = []

    def save(fig, name):
        p = out / f"{name}.{fmt}"
        fig.savefig(p, dpi=120, bbox_inches="tight")
        written.append(p)

    for axis in varied or [None]:
        if axis is None:
            break
        by = next((a for a in varied if a != axis and levels[a] <= 6), None)
        ncol = min(3, len(metrics))
        nrow = -(-len(metrics) // ncol)
        fig = Figure(figsize=(5.2 * ncol, 3.8 * nrow))
        for i, m in enumerate(metrics):
            plot_metric_vs_axis(ds, m, axis, by=by, ax=fig.add_subplot(nrow, ncol, i + 1))
        pooled = [a for a in varied if a not in (axis, by)]
        fig.suptitle(f"{name}: metrics vs {axis}"
                     + (f" by {by}" if by else "") + f" ({ds.n_trajectories} trajectories per point"
                     + (f"; pooled over {', '.join(pooled)}" if pooled else "")
                     + (f"; fixed {fixed}" if fixed else "") + ")")
        fig.tight_layout()
        save(fig, f"vs_{_safe(axis)}")
    if ds.mode == "grid" and len(varied) >= 2:
        x, y = varied[0], varied[1]
        fig = Figure(figsize=(16, 4.5))
        for i, m in enumerate(("converge_time", "converged", "rms_error.fx")):
            plot_heatmap(ds, m, x, y, ax=fig.add_subplot(1, 3, i + 1))
        fig.tight_layout()
        save(fig, f"heatmap_{_safe(x)}__{_safe(y)}")
    by = next((a for a in varied if levels[a] <= 8), None)
    fig = Figure(figsize=(6.5, 4.2))
    plot_convergence_histogram(ds, by=by, ax=fig.add_subplot())
    fig.tight_layout()
    save(fig, "convergence_time_hist")
    return written


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)
