"""Monte Carlo convergence study: 1000 random 4-point scenes, each observed at six
pixel-noise levels (σ = 0, 0.01, 0.03, 0.1, 0.316, 1 px on every coordinate), the spec's estimator
(the recommended online estimator, the pixel EKF) told each of six noise levels σ_p.

Reads examples/sweep_mc_convergence.toml (a noise.std × observer.pixel_std grid), runs it as a
resumable sweep (sweeps/mc_convergence[_quick]), and reads two series off the grid:

- "told the truth": σ_p = σ, the grid's diagonal (σ_p = 0.001 px at σ = 0: σ_p must be > 0);
- "told 0.316 px": σ_p = 0.316 px whatever σ is (robustness to a mis-told noise).

Then examples/sweep_mc_convergence_gate.toml (sweeps/mc_convergence_gate[_quick]): the same
scenes at σ = 1 px, σ_p = 0.316 or 1 px, the innovation gate on or off (what makes the
mis-told 1 px runs fail); drawn as open markers at σ = 1 px.

Writes into paper_figs/:

- mc_convergence_hist.png    histograms of the time to converge to ±1 % per noise level, per series
- mc_convergence_errors.png  RMS error of fx, fy, u0, v0 after 5 s, fraction converged
                             and fraction failed against σ, both series (median, 25-75 %, 5-95 %)
- mc_convergence_map.png     converged, failed, median RMS fx error on the whole (σ, σ_p) grid
- mc_convergence_summary.csv the sweep's summary table (every grid point), mc_convergence.json
                             key numbers per series and σ, with the runs that report success while
                             more than 5 % off the truth

    .venv/bin/python experiments/mc_convergence.py [--quick] [--trajectories R]
"""

import json
import pathlib
import shutil

import numpy as np
import xarray as xr
from _sweep_experiment import run_experiment
from matplotlib.figure import Figure

from camobs_jax import sweeps
from camobs_jax.pipeline import read_toml
from camobs_jax.plotting import plot_convergence_histogram, plot_heatmap, plot_metric_vs_axis

ESTIMATOR = "pixel EKF"        # examples/sweep_mc_convergence.toml
FIXED_PIXEL_STD = 0.316        # the filter's default σ_p (experiment 1's noise)
SERIES = "filter's σ_p"        # the combined dataset's series axis
TOLD_TRUTH = "σ (the true noise)"
TOLD_FIXED = f"{FIXED_PIXEL_STD} px (fixed)"
# A run that reports success while some intrinsic ends further than this from the truth
# (5x the ±1 % convergence band): a calibration the user would trust and should not.
OFF = 0.05
INTRINSICS = ("fx", "fy", "u0", "v0")
GATE_SPEC = pathlib.Path(__file__).resolve().parents[1] / "examples" / "sweep_mc_convergence_gate.toml"


def _quick(doc):
    doc["sweep"]["trajectories"] = 100


def _series(ds, pairs):
    """The (noise.std, observer.pixel_std) grid points ``pairs`` as one dataset along noise.std."""
    parts = [sweeps.select(ds, {"noise.std": s, "observer.pixel_std": p}).expand_dims({"noise.std": [s]})
             for s, p in pairs]
    out = xr.concat(parts, "noise.std")
    out.attrs = dict(parts[0].attrs, axes=["noise.std"], fixed={})
    return out


def _key_numbers(sub, truth):
    ok = ~sub["failed"].values
    tc = sub["converge_time"].values[sub["converged"].values]
    off = np.max(np.abs(sub["final_error"].values) / truth, axis=-1) > OFF
    return {
        "scenes": int(sub["done"].values.sum()),
        "valid_scenes": float(sub["scene_ok"].values.mean()),
        "fraction_converged": float(sub["converged"].values.mean()),
        "fraction_failed": float(sub["failed"].values.mean()),
        "fraction_successful_but_off_5pct": float(np.mean(ok & off)),
        "converge_time_median_s": float(np.median(tc)) if tc.size else None,
        "converge_time_p90_s": float(np.percentile(tc, 90)) if tc.size else None,
        **{f"rms_{c}_median_px": float(np.median(sub["rms_error"].sel(intrinsic=c).values[ok])) if ok.any() else None
           for c in INTRINSICS},
    }


def _gate_sweep(spec, out):
    """The gate spec at the main spec's size, in the sweep directory beside ``out``."""
    doc = read_toml(GATE_SPEC)
    doc["sweep"]["trajectories"] = spec.trajectories
    gspec = sweeps.parse_sweep(doc)
    if gspec.doc["noise"]["std"] != 1.0:
        raise SystemExit(f"{GATE_SPEC.name}: the figures draw its runs at σ = 1 px")
    return sweeps.run_sweep(gspec, out.parent / f"{out.name}_gate").dataset


def _gate_points(ax, gate, metric, column=None):
    """Open markers at σ = 1 px: the gate sweep's told-0.316-px and told-1-px runs with the gate off."""
    for name, p, col in ((TOLD_FIXED, FIXED_PIXEL_STD, "C1"), (TOLD_TRUTH, 1.0, "C0")):
        sub = sweeps.select(gate, {"observer.pixel_std": p, "observer.gate_probability": 0.0})
        v = sub[metric].values
        if metric in ("converged", "failed"):
            y = float(v.mean())
        else:
            ok = ~sub["failed"].values
            y = float(np.median(v[ok, INTRINSICS.index(column)])) if ok.any() else np.nan
        ax.plot([1.0], [y], "s", mfc="none", mec=col, ms=9, mew=1.5, label=f"σ_p = {name}, gate off (σ = 1 px)")


def main(argv=None):
    spec, ds, out, figs = run_experiment(
        __doc__.splitlines()[0], "mc_convergence", "sweep_mc_convergence.toml", "100 scenes instead of 1000 (~1 min)",
        "scenes (default 1000, quick 100)", _quick, argv)
    print(sweeps.summary_text(ds))
    gate = _gate_sweep(spec, out)
    print(sweeps.summary_text(gate))

    sigmas = ds["noise.std"].values.tolist()
    told = ds["observer.pixel_std"].values.tolist()
    if len(told) != len(sigmas) or FIXED_PIXEL_STD not in told:
        raise SystemExit(f"the spec's observer.pixel_std axis must list σ_p for each noise.std level in order, "
                         f"{FIXED_PIXEL_STD} among them; got {told} for {sigmas}")
    pairs = {TOLD_TRUTH: list(zip(sigmas, told)), TOLD_FIXED: [(s, FIXED_PIXEL_STD) for s in sigmas]}
    series = {name: _series(ds, p) for name, p in pairs.items()}
    both = xr.concat([d.expand_dims({SERIES: [name]}) for name, d in series.items()], SERIES)
    # NumPy strings, not Python objects: the figures read the points' values with .item()
    both = both.assign_coords({SERIES: np.array(list(series), dtype=str)})
    both.attrs = dict(ds.attrs, axes=[SERIES, "noise.std"], fixed={})
    n = ds.sizes["trajectory"]
    truth = np.array([spec.doc["camera"][c] for c in INTRINSICS])
    floor = told[sigmas.index(0.0)] if 0.0 in sigmas else None

    fig = Figure(figsize=(14, 4.8))
    for i, name in enumerate((TOLD_TRUTH, TOLD_FIXED)):
        ax = plot_convergence_histogram(series[name], by="noise.std",
                                        ax=fig.add_subplot(1, 2, i + 1))
        note = f" ({floor:g} px at σ = 0)" if i == 0 and floor is not None else ""
        ax.set_title(f"{ESTIMATOR} told σ_p = {name}{note}", fontsize=10)
    fig.suptitle(f"Time to converge: {n} random 4-point scenes per noise level σ, eq 27 motion, guess eq 28",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(figs / "mc_convergence_hist.png", dpi=110)

    fig = Figure(figsize=(17, 9.5))
    for i, c in enumerate(INTRINSICS):
        ax = plot_metric_vs_axis(both, f"rms_error.{c}", "noise.std", by=SERIES, ax=fig.add_subplot(2, 3, i + 1))
        band = 0.01 * spec.doc["camera"][c]
        ax.axhline(band, color="k", ls="--", lw=0.8)
        ax.annotate(f"1 % of true {c} ({band:.1f} px)", (0.02, band), xycoords=("axes fraction", "data"),
                    xytext=(0, 3), textcoords="offset points", fontsize=8)
        _gate_points(ax, gate, "rms_error", c)
        ax.set_yscale("log")
        ax.set_title(f"{c}: median, 25-75 % and 5-95 % of the runs", fontsize=10)
        if i == 0:
            handles, labels = ax.get_legend_handles_labels()
        ax.get_legend().remove()
    for i, m in enumerate(("converged", "failed")):
        ax = plot_metric_vs_axis(both, m, "noise.std", by=SERIES, ax=fig.add_subplot(2, 3, 5 + i))
        _gate_points(ax, gate, m)
        ax.set_title(f"{'converged to ±1 % (held ≥ 1 s)' if m == 'converged' else 'failed (status not successful)'}"
                     ": fraction with its 95 % interval", fontsize=10)
        ax.get_legend().remove()
    fig.legend(handles, labels, loc="upper center", ncol=4, fontsize=9, bbox_to_anchor=(0.5, 0.955))
    fig.suptitle(f"Monte Carlo: {n} random scenes per noise level (the same scenes at every level), {ESTIMATOR} "
                 f"told the true σ or a fixed {FIXED_PIXEL_STD} px; errors over 5-10 s of the runs that did not fail "
                 "(truth: zero error)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    fig.savefig(figs / "mc_convergence_errors.png", dpi=100)

    fig = Figure(figsize=(17, 5))
    for i, (m, title) in enumerate((("converged", "fraction converged to ±1 % (held ≥ 1 s)"),
                                    ("failed", "fraction failed (status not successful)"),
                                    ("rms_error.fx", "median RMS fx error after 5 s (px), runs not failed"))):
        ax = plot_heatmap(ds, m, "noise.std", "observer.pixel_std", ax=fig.add_subplot(1, 3, i + 1))
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("true pixel noise σ (px)")
        ax.set_ylabel("the filter's σ_p (px)")
    fig.suptitle(f"{ESTIMATOR}, {n} random scenes per cell: told σ_p (rows) against the true σ (columns); "
                 "the diagonal is told the truth", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "mc_convergence_map.png", dpi=100)
    shutil.copy(out / "summary.csv", figs / "mc_convergence_summary.csv")

    key = {"off_threshold": f"successful but some intrinsic's final error > {OFF:g} x its true value"}
    for label, name in (("told_true_sigma", TOLD_TRUTH), (f"told_{FIXED_PIXEL_STD}", TOLD_FIXED)):
        key[label] = {f"sigma={s}": dict(pixel_std=p, **_key_numbers(sweeps.select(series[name], {"noise.std": s}),
                                                                     truth))
                      for s, p in pairs[name]}
    key["gate_at_1px"] = {
        f"pixel_std={p}, gate_probability={g}": _key_numbers(
            sweeps.select(gate, {"observer.pixel_std": p, "observer.gate_probability": g}), truth)
        for p in gate["observer.pixel_std"].values.tolist() for g in gate["observer.gate_probability"].values.tolist()}
    print(json.dumps(key, indent=1))
    (figs / "mc_convergence.json").write_text(json.dumps(key, indent=1) + "\n")
    print(f"wrote {figs}/mc_convergence_hist.png, mc_convergence_errors.png, mc_convergence_map.png, "
          "mc_convergence_summary.csv, mc_convergence.json")


if __name__ == "__main__":
    main()
