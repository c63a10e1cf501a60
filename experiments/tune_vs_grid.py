"""Gains tuned by gradients (`cj.tune`) against the best grid gains of experiments/gain_sweep.py,
at white pixel noise σ = 0.1 px on random 4-point scenes, paper motion (eq 27), 10 s, scored by the
grid's metric: RMS fx error over t ≥ 5 s, median over scenes (a diverged run counting as
infinitely bad), as gain_sweep.py ranks its cells.

1. The grid (examples/sweep_gains.toml restricted to σ = 0.1 px: the example diagonal and the
   Gramian gains × 13 gain scales 1e-2…1e4, 64 scenes, common random numbers), re-run with the
   current library as a resumable sweep (sweeps/tune_vs_grid/grid); its best cell is "the best grid
   gains".
2. `cj.tune` of the paper observer (`[observer] kind = "fang2011"`) from the best grid cell, on
   training scenes drawn from `[tune] seed` (disjoint from the grid's: checked), with several
   losses; the loss is picked on `[tune]`'s own held-out scenes (validation), never on the test
   scenes. The EKF (`kind = "ekf"`, default pixel_std 0.316 px, mis-specified here) before and
   after `cj.tune` with the same loss.
3. Test: (A) the grid's own 64 scenes and noise (the grid picked its best cell on these, so A
   favours the grid), (B) 64 fresh scenes (sweep seed 2). Median RMS fx after 5 s with 25-75 %,
   fraction converged (±1 %, held ≥ 1 s) and diverged, for every estimator; the full CRLB on A.

Writes experiments/tune_vs_grid.json and paper_figs/tune_vs_grid.png; caches in sweeps/tune_vs_grid/.

    PYTHONPATH=. .venv/bin/python experiments/tune_vs_grid.py [--quick] [--steps 60] [--train-scenes 32]
"""

import argparse
import copy
import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import pipeline, sweeps
from camobs_jax.pipeline import RESULT_NAMES, build_scenario, read_toml, traced_numbers

ROOT = pathlib.Path(__file__).resolve().parents[1]
SIGMA = 0.1
# The tuner's losses tried (the [tune] keys that define the loss): "fx_window5" is the metric's
# own window and intrinsic (the mean over runs of (RMS fx after 5 s / fx)²); "all_window5" weighs
# every intrinsic; "all_ramp" is the tuner's default weighting.
LOSSES = {
    "fx_window5": dict(settle=5.0, time_weight="window", weights=dict(fx=1.0, fy=0.0, u0=0.0, v0=0.0)),
    "all_window5": dict(settle=5.0, time_weight="window", weights=dict(fx=1.0, fy=1.0, u0=1.0, v0=1.0)),
    "all_ramp": dict(settle=0.0, time_weight="ramp", weights=dict(fx=1.0, fy=1.0, u0=1.0, v0=1.0)),
}


def grid_doc(n_traj, seed=1):
    doc = read_toml(ROOT / "examples" / "sweep_gains.toml")
    doc["sweep"]["axes"]["noise.std"] = [SIGMA]
    doc["sweep"]["trajectories"] = n_traj
    doc["sweep"]["seed"] = seed
    return doc


def run_doc(doc, **observer):
    """The run config of a sweep doc (no [sweep]/[metrics]) at σ = 0.1 px with the observer keys."""
    base = copy.deepcopy({k: v for k, v in doc.items() if k not in ("sweep", "metrics")})
    base["noise"]["std"] = SIGMA
    base["observer"] = {"initial": base["observer"]["initial"], **observer}
    return base


def test_keys(spec, n):
    """The sweep's (scene, noise) keys of trajectories 0..n-1 (common random numbers: point 0)."""
    ks = [sweeps.trajectory_keys(spec, {}, 0, t) for t in range(n)]
    return jnp.stack([k[0] for k in ks]), jnp.stack([k[1] for k in ks])


def make_evaluator(metric_spec):
    """Runs given by their (scene, noise) keys, each a sweep trajectory's own numbers
    (``pipeline.run_metrics``, with the intrinsics per frame), with the gains ``params``
    (``with_tunable``; None: the config's)."""
    @jax.jit
    def ev(cfg, params, sk, nk):
        c = cfg if params is None else dataclasses.replace(cfg, observer=cfg.observer.with_tunable(params))
        return jax.vmap(lambda s, n: pipeline.run_metrics(c, metric_spec, s, n, trajectories=True))(sk, nk)

    return ev


def frame_times(cfg):
    """The frame times (T,) of every run of ``cfg``."""
    return np.asarray(build_scenario(traced_numbers(cfg), jax.random.PRNGKey(0))[0].frame_times())


def old_band_median(out, ts, settle=5.0, band=10.0):
    """Median RMS fx after 5 s under the divergence band of paper_figs/gain_sweep_best.json
    (2026-12-13: fx, fy within a factor 1 + 10, u0, v0 within 10·|truth|; today's band is 0.5),
    to connect these numbers with that file's; a run that failed otherwise stays diverged."""
    k, kt = (np.asarray(out[n]) for n in ("intrinsics_hat", "intrinsics_true"))
    band_only = np.asarray(out["status"]) == RESULT_NAMES.index("diverged")
    steady = (ts >= ts[0] + settle) | (np.arange(ts.shape[0]) == ts.shape[0] - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = k[..., :2] / kt[..., :2]
        bad = (np.any((ratio > 1 + band) | (ratio < 1 / (1 + band)), -1)
               | np.any(np.abs(k[..., 2:] - kt[..., 2:]) / np.abs(kt[..., 2:]) > band, -1) | ~np.all(np.isfinite(k), -1))
    div = (np.asarray(out["failed"]) & ~band_only) | np.any(steady & bad, -1)
    rms = np.where(div, np.inf, np.asarray(out["rms_error"])[:, 0])
    return {"band": band, "median_rms_fx_px": float(np.median(rms)), "fraction_diverged": float(div.mean())}


def summarise(out):
    rms = np.asarray(out["rms_error"])[:, 0]
    div = np.asarray(out["failed"])
    conv = np.asarray(out["converged"])
    # gain_sweep.py's ranking: a diverged run is infinitely bad (np.median's interpolation, with a
    # quantile that touches a diverged run = inf)
    r = np.where(div | ~np.isfinite(rms), 1e300, rms)
    q25, med, q75 = (float(q) if q < 1e299 else np.inf for q in np.percentile(r, [25, 50, 75]))
    ok = rms[~div]
    return {"median_rms_fx_px": float(med), "q25_rms_fx_px": float(q25), "q75_rms_fx_px": float(q75),
            "fraction_converged": float(conv.mean()), "fraction_diverged": float(div.mean()),
            "median_rms_fx_px_non_diverged": float(np.median(ok)) if ok.size else None,
            "n_runs": int(rms.size), "rms_fx_px_per_run": [float(x) if np.isfinite(x) else None for x in rms],
            "diverged_per_run": div.astype(int).tolist()}


def grid_best(ds):
    """Best cell per gain design, as gain_sweep.py computes it (median over all runs, diverged = inf)."""
    best = {}
    for g in ds["observer.gains"].values.tolist():
        sub = sweeps.select(ds, {"observer.gains": g, "noise.std": SIGMA})
        scales = sub["observer.gain_scale"].values.tolist()
        div = sub["failed"].values
        rms = np.where(div, np.inf, sub["rms_error"].sel(intrinsic="fx").values)
        med = np.median(rms, axis=-1)
        i = int(np.argmin(med))
        best[g] = {"best_gain_scale": scales[i], "median_rms_fx_px": float(med[i]),
                   "fraction_converged": float(sub["converged"].values[i].mean()),
                   "fraction_diverged": float(div[i].mean()),
                   "median_rms_fx_px_per_scale": dict(zip([f"{s:.4g}" for s in scales], med.tolist())),
                   "rms_fx_px_per_run": sub["rms_error"].sel(intrinsic="fx").values[i].tolist(),
                   "diverged_per_run": div[i].astype(int).tolist()}
    return best


def scene_points(cfg, keys):
    return np.asarray(jax.vmap(lambda k: build_scenario(cfg, k)[0].points)(keys))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 test scenes, 4 training scenes, 2 steps")
    ap.add_argument("--test-scenes", type=int, default=64)
    ap.add_argument("--train-scenes", type=int, default=32)
    ap.add_argument("--validation-scenes", type=int, default=16)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--learning-rate", type=float, default=0.05)
    ap.add_argument("--losses", default=",".join(LOSSES), help="comma-separated subset of " + ", ".join(LOSSES))
    ap.add_argument("--work", default=None, help="cache directory (default sweeps/tune_vs_grid[_quick])")
    args = ap.parse_args(argv)
    if args.quick:
        args.test_scenes, args.train_scenes, args.validation_scenes, args.steps = 8, 4, 4, 2
    work = pathlib.Path(args.work or ROOT / "sweeps" / ("tune_vs_grid_quick" if args.quick else "tune_vs_grid"))
    work.mkdir(parents=True, exist_ok=True)
    json_out = ROOT / "experiments" / ("quick_tune_vs_grid.json" if args.quick else "tune_vs_grid.json")
    fig_out = ROOT / "paper_figs" / ("quick" if args.quick else "") / "tune_vs_grid.png"
    fig_out.parent.mkdir(parents=True, exist_ok=True)
    timings = {}

    # --- 1. the grid, re-run with the current library ---
    t0 = time.perf_counter()
    gdoc = grid_doc(args.test_scenes)
    gspec = sweeps.parse_sweep(gdoc)
    ds = sweeps.run_sweep(gspec, work / "grid").dataset
    timings["grid_sweep_s"] = time.perf_counter() - t0
    best = grid_best(ds)
    gname = min(best, key=lambda g: best[g]["median_rms_fx_px"])
    gscale = best[gname]["best_gain_scale"]
    print(f"grid best at sigma={SIGMA}: {gname} x {gscale:.4g}: median RMS fx {best[gname]['median_rms_fx_px']:.2f} px")
    stale = json.loads((ROOT / "paper_figs" / "gain_sweep_best.json").read_text())
    metric_spec = gspec.metrics
    ev = make_evaluator(metric_spec)

    grid_obs = dict(kind="fang2011", gains=gname, gain_scale=float(gscale))
    grid_cfg = cj.parse_config(run_doc(gdoc, **grid_obs))
    ts = frame_times(grid_cfg)
    stale_obs = dict(kind="fang2011", gains="gramian", gain_scale=float(10 ** -0.5))
    ekf_obs = dict(kind="ekf")
    sets = {"A_grid_scenes": test_keys(gspec, args.test_scenes),
            "B_fresh_scenes": test_keys(sweeps.parse_sweep(grid_doc(args.test_scenes, seed=2)), args.test_scenes)}

    # --- 2. tuning through cj.tune ---
    def tune_spec(observer, loss):
        doc = run_doc(gdoc, **observer)
        doc["tune"] = dict(scenes=args.train_scenes, noise_draws=1, held_out=args.validation_scenes,
                           steps=args.steps, learning_rate=args.learning_rate, seed=0, **loss)
        return doc

    runs = {}       # name -> (base config, params or None, description)
    tuned = {}
    ekf_doc = None
    for est, observer, losses in (("fang2011", grid_obs, args.losses.split(",")), ("ekf", ekf_obs, None)):
        if est == "ekf":
            # the EKF gets the loss that won for the observer on validation
            losses = [min((v for v in tuned if v.startswith("fang2011")),
                          key=lambda v: tuned[v]["validation"]["median_rms_fx_px"]).split(":")[1]]
        for lname in losses:
            name = f"{est}:{lname}"
            doc = tune_spec(observer, LOSSES[lname])
            spec = cj.parse_tune_spec(doc)
            train, held = pipeline.tune_run_keys(spec)
            # disjoint scenes: no training scene's points equal any test scene's
            pts_tr = scene_points(traced_numbers(spec.config), train[0])
            for sname, (sk, _) in sets.items():
                pts_te = scene_points(traced_numbers(spec.config), sk)
                dmin = np.min(np.abs(pts_tr[:, None] - pts_te[None]).max(axis=(-1, -2)))
                assert dmin > 1e-6, f"training scene repeats a test scene of {sname}"
            cache = work / f"tune_{name.replace(':', '_')}.json"
            cfg = traced_numbers(spec.config)
            if cache.exists() and json.loads(cache.read_text())["tune_spec"] == json.loads(json.dumps(doc)):
                entry = json.loads(cache.read_text())      # this very tune, done before
                print(f"{name}: cached ({cache})")
            else:
                t0 = time.perf_counter()
                res = cj.tune(spec, progress=True)
                dt = time.perf_counter() - t0
                print(f"{name}: loss {res.train_before:.4g} -> {res.train_after:.4g} (step {res.best_step}), "
                      f"{dt:.0f} s")
                params = {k: jnp.asarray(v) for k, v in res.params.items()}
                val_after = summarise(ev(cfg, params, *held))
                entry = {"tune_spec": doc, "train_runs": res.n_train, "validation_runs": res.n_held_out,
                         "tune_seconds": dt, "seconds_per_step": dt / (args.steps + 1),
                         "loss_per_step": res.losses.tolist(), "best_step": res.best_step,
                         "train_loss_before": res.train_before, "train_loss_after": res.train_after,
                         "validation_loss_before": res.held_out_before, "validation_loss_after": res.held_out_after,
                         "initial_params": {k: np.asarray(v).tolist() for k, v in res.initial_params.items()},
                         "tuned_params": {k: np.asarray(v).tolist() for k, v in res.params.items()},
                         "tuned_observer": json.loads(json.dumps(pipeline.observer_doc(res.config.observer),
                                                                 default=lambda x: np.asarray(x).tolist())),
                         "validation": {k: v for k, v in val_after.items() if not k.endswith("per_run")}}
                cache.write_text(json.dumps(entry, indent=1))
            start = {k: jnp.asarray(v) for k, v in entry["initial_params"].items()}
            params = {k: jnp.asarray(v) for k, v in entry["tuned_params"].items()}
            tuned[name] = entry
            runs[f"{name} tuned"] = (cfg, params)
            if est == "fang2011" and lname == losses[0]:
                runs["fang2011 tune start (fixed Λ of training scene 0)"] = (cfg, start)
            if est == "ekf":
                ekf_doc = doc
    best_loss = min((v for v in tuned if v.startswith("fang2011")),
                    key=lambda v: tuned[v]["validation"]["median_rms_fx_px"])
    print("loss picked on validation:", best_loss)

    # --- 3. test ---
    runs = {f"grid best: {gname} x {gscale:.3g}": (traced_numbers(grid_cfg), None),
            "grid best (stale gain_sweep_best.json): gramian x 0.316":
                (traced_numbers(cj.parse_config(run_doc(gdoc, **stale_obs))), None),
            **runs,
            "EKF default (pixel_std 0.316 px)": (traced_numbers(cj.parse_config(run_doc(gdoc, **ekf_obs))), None)}
    results, curves, ensemble = {}, {}, {}
    for sname, keys in sets.items():
        results[sname] = {}
        for rname, (cfg, params) in runs.items():
            t0 = time.perf_counter()
            out = ev(cfg, params, *keys)
            s = summarise(out)
            s["seconds"] = time.perf_counter() - t0
            s["old_divergence_band"] = old_band_median(out, ts)
            results[sname][rname] = s
            print(f"{sname:15s} {rname:55s} median {s['median_rms_fx_px']:9.3f} px "
                  f"[{s['q25_rms_fx_px']:.3f}, {s['q75_rms_fx_px']:.3f}]  conv {s['fraction_converged']:.3f} "
                  f"div {s['fraction_diverged']:.3f}")
            if sname == "A_grid_scenes":
                err = np.abs(np.asarray(out["intrinsics_hat"])[..., 0] - np.asarray(out["intrinsics_true"])[..., 0])
                err = np.where(np.asarray(out["failed"])[:, None] | ~np.isfinite(err), 1e300, err)
                q = np.quantile(err, [0.25, 0.5, 0.75], axis=0)
                curves[rname] = np.where(q < 1e299, q, np.inf)       # a quantile touching a diverged run
                e = np.asarray(out["intrinsics_hat"])[..., 0] - np.asarray(out["intrinsics_true"])[..., 0]
                ensemble[rname] = e            # signed fx error (runs, T), for the RMS over runs
    # the sweep's own numbers for its best cell on set A must be what the evaluator gives
    a = results["A_grid_scenes"][next(iter(runs))]
    sweep_rms = np.asarray(best[gname]["rms_fx_px_per_run"])
    mine = np.asarray([np.nan if x is None else x for x in a["rms_fx_px_per_run"]])
    check = float(np.nanmax(np.abs(mine - sweep_rms)))
    print(f"evaluator vs sweep on the best cell: max |Δ RMS fx| = {check:.3g} px")

    # --- CRLB (full model, σ = 0.1 px) on set A: bound for data up to t, RMS over t >= 5 s ---
    t0 = time.perf_counter()
    cfg0 = traced_numbers(grid_cfg)
    times = ts[ts >= 0.5]
    std_fx = []
    for sk in sets["A_grid_scenes"][0]:
        scen = build_scenario(cfg0, sk)[0]
        std_fx.append(np.asarray(cj.crlb(scen, SIGMA, times=times).curve.std)[:, 0])
    std_fx = np.asarray(std_fx)
    after = times >= metric_spec.settle
    crlb_rms = np.sqrt(np.mean(std_fx[:, after] ** 2, axis=1))
    crlb = {"model": "full", "pixel_std": SIGMA, "rms_over_t_ge_5s_of_bound_fx_px": {
        "median": float(np.median(crlb_rms)), "q25": float(np.percentile(crlb_rms, 25)),
        "q75": float(np.percentile(crlb_rms, 75))}, "seconds": time.perf_counter() - t0}
    print("CRLB (RMS over t>=5 s of the bound for data up to t), median over set A:",
          f"{crlb['rms_over_t_ge_5s_of_bound_fx_px']['median']:.4f} px")
    # the ensemble comparison: RMS over runs and frames t >= 5 s of the error against the same of the bound
    sel = np.isin(ts, times[after])
    bound_rms = float(np.sqrt(np.mean(std_fx[:, after] ** 2)))
    crlb["ensemble_rms_fx_over_runs_and_t_ge_5s_px"] = {"crlb": bound_rms}
    for k, e in ensemble.items():
        if k.startswith("EKF") or k.startswith("ekf"):
            v = float(np.sqrt(np.mean(e[:, sel] ** 2)))
            crlb["ensemble_rms_fx_over_runs_and_t_ge_5s_px"][k] = {"rms": v, "ratio_to_crlb": v / bound_rms}
            print(f"{k}: ensemble RMS fx over t >= 5 s {v:.4f} px = {v / bound_rms:.3f} x CRLB")

    ekf_name = next(k for k in runs if k.startswith("ekf:"))
    fang_name = f"{best_loss} tuned"
    summary = {s: {k: {kk: v[kk] for kk in ("median_rms_fx_px", "q25_rms_fx_px", "q75_rms_fx_px",
                                            "fraction_converged", "fraction_diverged")}
                   for k, v in r.items()} for s, r in results.items()}
    out = {
        "description": __doc__,
        "command": "PYTHONPATH=. .venv/bin/python experiments/tune_vs_grid.py" + (" --quick" if args.quick else ""),
        "args": vars(args), "pixel_std": SIGMA, "metric": {
            "name": "RMS fx error over frames t >= settle (px); median over scenes, diverged runs = +inf",
            "epsilon": metric_spec.epsilon, "settle": metric_spec.settle, "hold": metric_spec.hold,
            "diverge": metric_spec.diverge},
        "grid": {"spec": gdoc, "best_per_design": best, "best": {"gains": gname, "gain_scale": gscale},
                 "stale_gain_sweep_best_json": stale.get(f"gramian, sigma={SIGMA}"), "seconds":
                 timings["grid_sweep_s"]},
        "grid_evaluator_check_max_abs_diff_px": check,
        "tuning": tuned, "loss_picked_on_validation": best_loss, "ekf_tune_spec": ekf_doc,
        "test": results, "summary": summary, "crlb": crlb,
        "curves_set_A": {"t_s": ts.tolist(), "quantiles": [0.25, 0.5, 0.75],
                         "abs_fx_error_px": {k: np.where(np.isfinite(q), q, None).tolist() for k, q in curves.items()},
                         "crlb_t_s": times.tolist(), "crlb_std_fx_px_median": np.median(std_fx, axis=0).tolist()},
        "verdict": {s: {"grid_best_median_px": r[next(iter(runs))]["median_rms_fx_px"],
                        "tuned_median_px": r[fang_name]["median_rms_fx_px"],
                        "tuned_over_grid": r[fang_name]["median_rms_fx_px"] / r[next(iter(runs))]["median_rms_fx_px"],
                        "ekf_before_median_px": r["EKF default (pixel_std 0.316 px)"]["median_rms_fx_px"],
                        "ekf_after_median_px": r[ekf_name]["median_rms_fx_px"]} for s, r in results.items()},
    }
    json_out.write_text(json.dumps(out, indent=1, default=lambda x: np.asarray(x).tolist()) + "\n")
    print(json.dumps(out["verdict"], indent=1))
    figure(fig_out, ts, curves, times, std_fx, results, runs, gname, gscale, fang_name, ekf_name,
           tuned["ekf:" + best_loss.split(":")[1]]["tuned_observer"]["pixel_std"])
    print(f"wrote {json_out} and {fig_out}")


def figure(path, ts, curves, times, std_fx, results, runs, gname, gscale, fang_name, ekf_name, tuned_std):
    from matplotlib.figure import Figure

    names = list(runs)
    show = [names[0], "fang2011 tune start (fixed Λ of training scene 0)", fang_name,
            "EKF default (pixel_std 0.316 px)", ekf_name]
    labels = {names[0]: f"paper observer, best grid gains ({gname} × {gscale:.3g})",
              "fang2011 tune start (fixed Λ of training scene 0)": "paper observer, tuner's start (grid Λ of one "
                                                                    "training scene, fixed)",
              fang_name: f"paper observer, tuned (loss {fang_name.split(':')[1].split()[0]})",
              "EKF default (pixel_std 0.316 px)": "EKF, default σ_p = 0.316 px",
              ekf_name: f"EKF, tuned σ_p = {tuned_std:.3g} px (true σ = {SIGMA} px)"}
    colors = dict(zip(show, ("C0", "C7", "C3", "C1", "C2")))
    fig = Figure(figsize=(16, 9.0))
    a, b = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    n = len(results["A_grid_scenes"][names[0]]["rms_fx_px_per_run"])
    width = {k: 4.0 if k.startswith("EKF default") else 1.8 for k in show}
    alpha = {k: 0.45 if k.startswith("EKF default") else 1.0 for k in show}
    for k in show:
        q = curves[k]
        a.semilogy(ts, q[1], color=colors[k], lw=width[k], alpha=alpha[k], label=labels[k])
        a.fill_between(ts, q[0], q[2], color=colors[k], alpha=0.12, lw=0)
    a.semilogy(times, 0.674 * np.median(std_fx, axis=0), "k--", lw=1.2,
               label="0.674 × full CRLB for data up to t (the median |error| of an efficient estimator; "
                     "median over scenes)")
    a.axvline(5.0, color="0.5", ls=":", lw=1)
    a.text(5.05, 0.98, "metric window t ≥ 5 s", transform=a.get_xaxis_transform(), va="top", fontsize=8,
           color="0.3")
    a.set_xlabel("time t (s)")
    a.set_ylabel("|fx estimate − fx| (px): median over scenes, band 25–75 %\n(a diverged run counts as ∞)")
    a.set_title(f"Error against time, σ = {SIGMA} px, {n} held-out scenes (set A: the grid's scenes)", fontsize=10)
    a.set_ylim(1e-2, 1e3)
    a.grid(True, which="major", alpha=0.3)
    for k in show:
        for sname, ls in (("A_grid_scenes", "-"), ("B_fresh_scenes", "--")):
            r = results[sname][k]
            x = np.sort(np.where(np.asarray(r["diverged_per_run"], bool), np.inf,
                                 [np.inf if v is None else v for v in r["rms_fx_px_per_run"]]))
            y = np.arange(1, x.size + 1) / x.size
            b.step(x[np.isfinite(x)], y[np.isfinite(x)], where="post", color=colors[k], ls=ls,
                   lw=width[k] - 0.2, alpha=alpha[k],
                   label=labels[k] + f" — set {sname[0]}: median {r['median_rms_fx_px']:.3g} px, "
                   f"{100 * r['fraction_diverged']:.0f} % diverged")
    b.axhline(0.5, color="0.5", ls=":", lw=1)
    b.set_xscale("log")
    b.set_xlabel("RMS fx error over t ≥ 5 s (px), per run")
    b.set_ylabel("fraction of runs (diverged runs never reached)")
    b.set_title("Distribution over held-out runs: set A solid, set B (fresh scenes) dashed", fontsize=10)
    b.grid(True, which="major", alpha=0.3)
    a.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1, frameon=False)
    b.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
