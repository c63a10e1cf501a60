"""Gain-tuning sweep: the diagonal (paper-form) example gains against the Gramian full gain,
across gain scale factors (1e-2 … 1e4), noise-free and with σ = 0.03, 0.1, 0.316 px, on
random 4-point scenes.

Reads examples/sweep_gains.toml, runs it as a resumable sweep (sweeps/gain_sweep[_quick]),
and writes into paper_figs/:

- gain_sweep_scale.png    RMS error of fx and u0 after 5 s, the fraction converged to
                          ±1 % and the fraction failed (not successful), against the gain scale
                          (median, 25-75 % and 5-95 %; one row per noise level)
- gain_sweep_heatmap.png  median RMS fx error over (gain scale × noise) per gain design
- gain_sweep_summary.csv  the sweep's summary table

    .venv/bin/python experiments/gain_sweep.py [--quick] [--trajectories R]
"""

import json
import shutil

import numpy as np
from _sweep_experiment import run_experiment
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from camobs_jax import sweeps
from camobs_jax.plotting import heatmap_values, plot_heatmap, plot_metric_vs_axis


def _quick(doc):
    doc["sweep"]["trajectories"] = 16
    doc["sweep"]["axes"]["observer.gain_scale"] = {"start": 0.01, "stop": 1e4, "num": 7, "log": True}


def main(argv=None):
    spec, ds, out, figs = run_experiment(
        __doc__.splitlines()[0], "gain_sweep", "sweep_gains.toml", "16 scenes per point and 7 scale factors (~2 min)",
        "scenes per point (default 64, quick 16)", _quick, argv)
    print(sweeps.summary_text(ds, max_rows=100))

    noise = ds["noise.std"].values.tolist()
    gains = ds["observer.gains"].values.tolist()
    n_traj = ds.sizes["trajectory"]
    metrics = ("rms_error.fx", "rms_error.u0", "converged", "failed")
    fig = Figure(figsize=(20, 4.0 * len(noise)))
    for i, s in enumerate(noise):
        sub = sweeps.select(ds, {"noise.std": s})
        for j, m in enumerate(metrics):
            ax = fig.add_subplot(len(noise), len(metrics), i * len(metrics) + j + 1)
            plot_metric_vs_axis(sub, m, "observer.gain_scale", by="observer.gains", ax=ax)
            if m.startswith("rms_error"):
                c = m.split(".")[1]
                truth = spec.doc["camera"][c]
                ax.axhline(0.01 * truth, color="k", ls="--", lw=0.8, label=f"1 % of true {c} ({0.01 * truth:.1f} px)")
                ax.set_yscale("log")
                ax.legend(fontsize=7)
            ax.set_title(f"pixel noise σ = {s} px, {n_traj} random scenes per point", fontsize=9)
    fig.suptitle("Gain scale sweep: the example diagonal Λ (the paper's form; the paper gives no values) vs the "
                 "Gramian Λ = 1.5·20·Ĝ⁻¹ (both × gain scale), K = 20, 10 s of eq 27 motion, initial guess eq 28")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(figs / "gain_sweep_scale.png", dpi=110)

    fig = Figure(figsize=(19, 5.2))
    cells = [heatmap_values(sweeps.select(ds, {"observer.gains": g}), "rms_error.fx", "observer.gain_scale",
                            "noise.std")[0] for g in gains]
    allv = np.concatenate([c[np.isfinite(c)] for c in cells])
    norm = LogNorm(vmin=allv.min(), vmax=allv.max())     # one colour scale for both designs
    for k, g in enumerate(gains):
        ax = plot_heatmap(sweeps.select(ds, {"observer.gains": g}), "rms_error.fx", "observer.gain_scale", "noise.std",
                          ax=fig.add_subplot(1, 2, k + 1), norm=norm)
        ax.set_title(f"{g} gains: median RMS fx error after 5 s (px), {n_traj} scenes per cell "
                     "(failed runs left out; grey: % failed)", fontsize=9)
    fig.tight_layout()
    fig.savefig(figs / "gain_sweep_heatmap.png", dpi=110)
    shutil.copy(out / "summary.csv", figs / "gain_sweep_summary.csv")

    best = {}
    for g in gains:
        for s in noise:
            sub = sweeps.select(ds, {"observer.gains": g, "noise.std": s})
            scales = sub["observer.gain_scale"].values.tolist()
            fail, conv_all = sub["failed"].values, sub["converged"].values
            # median over all runs, a failed run counting as infinitely bad
            rms = np.where(fail, np.inf, sub["rms_error"].sel(intrinsic="fx").values)
            med = np.median(rms, axis=-1)
            i = int(np.argmin(med))
            best[f"{g}, sigma={s}"] = {
                "best_gain_scale": scales[i], "median_rms_fx_px": float(med[i]),
                "fraction_converged": float(conv_all[i].mean()),
                "fraction_failed": float(fail[i].mean())}
            conv = conv_all.mean(axis=-1)
            j = int(np.argmax(conv))
            tc = sub["converge_time"].values[j][conv_all[j]]
            best[f"{g}, sigma={s}"].update(
                most_converged_gain_scale=scales[j],
                most_converged_fraction=float(conv[j]),
                most_converged_median_time_s=float(np.median(tc)) if tc.size else None)
    print(json.dumps(best, indent=1))
    (figs / "gain_sweep_best.json").write_text(json.dumps(best, indent=1) + "\n")
    print(f"wrote {figs}/gain_sweep_scale.png, gain_sweep_heatmap.png, gain_sweep_summary.csv, gain_sweep_best.json")


if __name__ == "__main__":
    main()
