"""Figures of runs: the output errors and the intrinsics against time (the paper's Figs
3-8, one ``camobs-jax simulate`` RUN.npz), and their CSVs. Inputs are NumPy arrays."""

import numpy as np
from matplotlib.figure import Figure

COLORS = ("tab:orange", "tab:blue", "tab:green", "tab:red")
NAMES = ("f_x", "f_y", "u_0", "v_0")


def _mark(ax, events):
    for t, text in events:
        ax.axvline(t, color="0.6", lw=0.8, ls=":")
        ax.text(t, 1.0, f" {text}", transform=ax.get_xaxis_transform(), va="top", fontsize=7, color="0.4")


def plot_output_errors(ts, errors: dict, title: str, path, *, events=(), band=None, band_label=None):
    """One panel per output-state error e_j = x_j - x̂_j (px) against time, one line per estimator."""
    m = next(iter(errors.values())).shape[1]
    cols = 2
    rows = int(np.ceil(m / cols))
    fig = Figure(figsize=(10, 2.1 * rows + 0.6))
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    for j, ax in enumerate(axes.flat):
        if j >= m:
            ax.axis("off")
            continue
        for (label, e), c in zip(errors.items(), COLORS):
            ax.plot(ts, e[:, j], color=c, lw=1.0, label=label)
        ax.axhline(0.0, color="k", lw=0.8, ls="--", label="truth (zero error)")
        if band is not None:
            ax.axhspan(-band, band, color="0.88", zorder=0, label=band_label or f"±{band:.2f} px")
        lim = max(3.0, np.percentile(np.abs(np.concatenate([e[:, j] for e in errors.values()])), 99) * 1.2)
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"$e_{{{j + 1}}}$ (px)")
        _mark(ax, events)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    n = _legend_below(fig, axes, ncol=1)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.035 * n + 0.01, 1, 0.97))
    fig.savefig(path, dpi=120)


def _legend_below(fig, axes, ncol=None):
    """One legend for the figure, under the panels (outside the data)."""
    handles, labels = {}, []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    fig.legend([handles[lab] for lab in labels], labels, loc="lower center", ncol=ncol or min(len(labels), 2),
               fontsize=8, frameon=False)
    return len(labels)


def _line_styles(labels, styles=None) -> dict:
    """Line keywords per label: ``styles[label]`` where given (e.g. a dashed overlay in
    another line's colour), else the next colour of ``COLORS``."""
    styles, free = styles or {}, iter(COLORS * len(labels))
    return {lab: dict(styles[lab]) if lab in styles else {"color": next(free)} for lab in labels}


def plot_intrinsics(ts, truth, estimates: dict, title: str, path, *, alt=None, events=(), relative=False,
                    band=0.01, styles=None):
    """fx, fy, u0, v0 against time, one panel each, one legend below the panels.

    ``relative=False``: the estimates (px) beside the truth; the redundant principal
    point from the fy row of θ is drawn thin and dotted; the y range covers the truth
    and the estimates' 1-99 % range, clipped to truth ± 35 % (the title says when).
    ``relative=True``: |estimate - truth| / truth (%) on a log scale, with the
    ``band`` (1 %) drawn: readable over orders of magnitude. ``styles``: line keywords
    for some labels (:func:`_line_styles`); ``alt`` may leave labels out."""
    fig = Figure(figsize=(10, 6.8))
    axes = fig.subplots(2, 2, sharex=True)
    clipped = False
    kw = _line_styles(estimates, styles)
    for j, ax in enumerate(axes.flat):
        if relative:
            for label, k in estimates.items():
                rel = 100 * np.abs(k[:, j] - truth[:, j]) / np.abs(truth[:, j])
                ax.semilogy(ts, np.maximum(rel, 1e-6), **{"lw": 1.1, **kw[label]}, label=label)
            ax.axhline(100 * band, color="k", lw=1.0, ls="--", label=f"{100 * band:g} % of truth")
            ax.set_ylim(1e-4, 200)
            ax.set_ylabel(rf"$|\hat{{{NAMES[j]}}} - {NAMES[j]}| / {NAMES[j]}$ (%)")
        else:
            ax.plot(ts, truth[:, j], color="k", lw=1.6, ls="--", label="truth")
            for label, k in estimates.items():
                ax.plot(ts, k[:, j], **{"lw": 1.2, **kw[label]}, label=label)
                if alt is not None and label in alt and j >= 2:
                    ax.plot(ts, alt[label][:, j - 2], color=kw[label]["color"], lw=0.7, ls=":")
            if alt is not None and j >= 2:
                ax.plot([], [], color="0.4", lw=0.7, ls=":",
                        label="dotted, same colour: $u_0$, $v_0$ from the $f_y$ row of θ")
            lo, hi = truth[:, j].min(), truth[:, j].max()
            vals = np.concatenate([k[:, j] for k in estimates.values()])
            vals = vals[np.isfinite(vals)]
            if vals.size:
                lo, hi = min(lo, np.percentile(vals, 1)), max(hi, np.percentile(vals, 99))
            cap_lo, cap_hi = 0.65 * truth[:, j].min(), 1.35 * truth[:, j].max()
            clipped |= lo < cap_lo or hi > cap_hi
            lo, hi = max(lo, cap_lo), min(hi, cap_hi)
            pad = 0.08 * max(hi - lo, 1.0)
            ax.set_ylim(lo - pad, hi + pad)
            ax.set_ylabel(f"${NAMES[j]}$ (px)")
        _mark(ax, events)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    n = _legend_below(fig, axes, ncol=1)
    fig.suptitle(title + ("  (y axes clipped to truth ± 35 %)" if clipped else ""), fontsize=11)
    fig.tight_layout(rect=(0, 0.035 * n + 0.01, 1, 0.96))
    fig.savefig(path, dpi=120)


# A figure's CSV is left as it is when the new data differ from it by round-off only: the
# runs behind the figures move by ~1e-10 between machines and runs, and a tracked file
# rewritten for that is noise in every diff (``make figures`` when nothing changed).
CSV_RTOL = 1e-8


def write_csv(path, columns: dict):
    """The columns as CSV (``%.10g``), unless ``path`` already holds the same columns to
    ``CSV_RTOL`` (relative to each column's largest value)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    if _same_csv(path, names, data):
        return
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


def _same_csv(path, names, data) -> bool:
    try:
        with open(path) as fh:
            if fh.readline().strip() != ",".join(names):
                return False
            old = np.loadtxt(fh, delimiter=",", ndmin=2)
    except (OSError, ValueError):
        return False
    if old.shape != data.shape or not np.array_equal(np.isnan(old), np.isnan(data)):
        return False
    scale = np.nanmax(np.abs(data), axis=0, initial=0.0)
    ok = np.abs(old - data) <= CSV_RTOL * scale
    return bool(np.all(ok | np.isnan(data)))


def plot_run_file(path, out_dir=None, *, fmt: str = "png") -> list:
    """The figures of one ``camobs-jax simulate`` output: intrinsics beside the truth
    and the output errors; returns the files written."""
    import json
    import os

    from .._errors import CamobsInputError
    from .._limits import npz_headers, read_npz

    headers = npz_headers(path)   # shapes and dtypes only: nothing is decompressed yet
    need = {"t", "intrinsics_hat", "intrinsics_true", "output_error"}
    if not need <= set(headers):
        raise CamobsInputError(f"{path}: not a RUN.npz of camobs-jax simulate (missing {sorted(need - set(headers))})")
    run = read_npz(path, ["t", "intrinsics_hat", "intrinsics_true", "output_error", "principal_point_alt_hat",
                          "config", "result", "status"], headers=headers)   # pickles, oversized arrays refused first
    ts, k_hat, k_true, err = (run[k] for k in ("t", "intrinsics_hat", "intrinsics_true", "output_error"))
    alt = run.get("principal_point_alt_hat")
    kind = json.loads(str(run["config"])).get("observer", {}).get("kind", "estimator") \
        if "config" in run else "estimator"
    status = str(run["status"]) if "status" in run else str(run["result"]) if "result" in run else ""   # vs truth
    out_dir = out_dir or os.path.dirname(os.path.abspath(path))
    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.splitext(os.path.basename(path))[0]
    label = f"{kind} ({status})" if status else kind
    p1 = os.path.join(out_dir, f"{stem}_intrinsics.{fmt}")
    plot_intrinsics(ts, k_true, {label: k_hat}, f"{stem}: intrinsics", p1,
                    alt=None if alt is None else {label: alt})
    p2 = os.path.join(out_dir, f"{stem}_output_errors.{fmt}")
    plot_output_errors(ts, {label: np.nan_to_num(err)}, f"{stem}: output errors y - ŷ (measured)", p2)
    return [p1, p2]
