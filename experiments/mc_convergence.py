"""Monte Carlo convergence study: 1000 random 4-point scenes, each observed at six
pixel-noise levels (σ = 0, 0.01, 0.03, 0.1, 0.316, 1 px on every coordinate), the spec's estimator
(the recommended online estimator, the pixel EKF, with σ_p = 0.316 px).

Reads examples/sweep_mc_convergence.toml, runs it as a resumable sweep
(sweeps/mc_convergence[_quick]), and writes into paper_figs/:

- mc_convergence_hist.png    histograms of the time to converge to ±1 % per noise level
- mc_convergence_errors.png  RMS error of fx, fy, u0, v0 after 5 s, fraction converged
                             and fraction failed against σ (median, 25-75 %, 5-95 %)
- mc_convergence_summary.csv the sweep's summary table, mc_convergence.json key numbers

    .venv/bin/python experiments/mc_convergence.py [--quick] [--trajectories R]
"""

import json
import shutil

import numpy as np
from _sweep_experiment import run_experiment
from matplotlib.figure import Figure

from camobs_jax import sweeps
from camobs_jax.plotting import plot_convergence_histogram, plot_metric_vs_axis

ESTIMATOR = "pixel EKF (σ_p = 0.316 px)"   # examples/sweep_mc_convergence.toml


def _quick(doc):
    doc["sweep"]["trajectories"] = 100


def main(argv=None):
    spec, ds, out, figs = run_experiment(
        __doc__.splitlines()[0], "mc_convergence", "sweep_mc_convergence.toml", "100 scenes instead of 1000 (~1 min)",
        "scenes (default 1000, quick 100)", _quick, argv)
    print(sweeps.summary_text(ds))

    n = ds.sizes["trajectory"]
    fig = Figure(figsize=(7.5, 4.5))
    ax = plot_convergence_histogram(ds, by="noise.std", ax=fig.add_subplot())
    ax.set_title(f"{n} random 4-point scenes, estimator: {ESTIMATOR}, eq 27 motion, guess eq 28", fontsize=9)
    fig.tight_layout()
    fig.savefig(figs / "mc_convergence_hist.png", dpi=120)

    fig = Figure(figsize=(17, 8))
    for i, c in enumerate(("fx", "fy", "u0", "v0")):
        ax = plot_metric_vs_axis(ds, f"rms_error.{c}", "noise.std", ax=fig.add_subplot(2, 3, i + 1))
        band = 0.01 * spec.doc["camera"][c]
        ax.axhline(band, color="k", ls="--", lw=0.8, label=f"1 % of true {c} ({band:.1f} px)")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    plot_metric_vs_axis(ds, "converged", "noise.std", ax=fig.add_subplot(2, 3, 5))
    plot_metric_vs_axis(ds, "failed", "noise.std", ax=fig.add_subplot(2, 3, 6))
    fig.suptitle(f"Monte Carlo: {n} random scenes per noise level (the same scenes at every level), "
                 "errors over 5-10 s of the runs that did not fail")
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(figs / "mc_convergence_errors.png", dpi=110)
    shutil.copy(out / "summary.csv", figs / "mc_convergence_summary.csv")

    key = {}
    for s in ds["noise.std"].values.tolist():
        sub = sweeps.select(ds, {"noise.std": s})
        ok = ~sub["failed"].values
        tc = sub["converge_time"].values[sub["converged"].values]
        key[f"sigma={s}"] = {
            "scenes": int(sub["done"].values.sum()),
            "valid_scenes": float(sub["scene_ok"].values.mean()),
            "fraction_converged": float(sub["converged"].values.mean()),
            "fraction_failed": float(sub["failed"].values.mean()),
            "converge_time_median_s": float(np.median(tc)) if tc.size else None,
            "converge_time_p90_s": float(np.percentile(tc, 90)) if tc.size else None,
            **{f"rms_{c}_median_px": float(np.median(sub["rms_error"].sel(intrinsic=c).values[ok])) if ok.any() else None
               for c in ("fx", "fy", "u0", "v0")},
        }
    print(json.dumps(key, indent=1))
    (figs / "mc_convergence.json").write_text(json.dumps(key, indent=1) + "\n")
    print(f"wrote {figs}/mc_convergence_hist.png, mc_convergence_errors.png, mc_convergence_summary.csv, "
          "mc_convergence.json")


if __name__ == "__main__":
    main()
