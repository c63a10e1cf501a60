"""A simulated zoom fitted in batch (issue 18, item 5; the paper's exp 3, Figs 7-8, is a
ramp of all four intrinsics followed online: here a zoom lens's steps in fx, fy).

Two recordings from the config (``[camera] zoom = { times, fx, transition }``), the
paper's motion (eq 27), 8 random points, white pixel noise σ = 0.3 px, 30 fps:

- **one step** (the must-show): fx 700 -> 900 px over 2.0-2.4 s in 4 s (fy with it,
  u0, v0 fixed), fitted by ``calibrate_zoom`` with the transition detected, with
  the breakpoint given (2.2 s ± 0.2 s), and as one constant segment (wrong on
  purpose: must not be successful); then the detected fit again on 20 noise seeds;
- **two steps**: 700 -> 900 px at 2.5 s and -> 800 px at 5.5 s (0.3 s each), 8 s,
  detected;
- beside them, the online way of the paper's exp 3 on the one-step recording: the
  EKF (``[observer] kind = "ekf"``, σ = 0.3 px) with a random walk on fx, fy of
  ``EKF_WALKS`` px/√s (1 px/√s on u0, v0), started at the paper's guess (eq 28).

Reports, outside the transitions, the largest relative error of fx and fy and the
largest |error| / std, and the transitions found. Writes ``experiments/zoom.json``
and ``experiments/zoom.png`` (fx(t) with its ±2σ band beside the truth, and the
relative errors).

    PYTHONPATH=. .venv/bin/python experiments/zoom.py

About a minute on the 2-core CPU (compilations; each zoom fit then takes well under a second).
"""

from __future__ import annotations

import copy
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import camobs_jax as cj  # noqa: E402
from camobs_jax import pipeline  # noqa: E402

ONE_STEP = {
    "camera": {"fx": 700.0, "fy": 700.0, "u0": 390.0, "v0": 290.0,
               "zoom": {"times": [2.0], "fx": [900.0], "transition": 0.4}},
    "motion": {"duration": 4.0},
    "scene": {"n_points": 8, "seed": 1},
    "noise": {"kind": "gaussian", "std": 0.3, "seed": 2},
}
TWO_STEPS = copy.deepcopy(ONE_STEP)
TWO_STEPS["camera"]["zoom"] = {"times": [2.5, 5.5], "fx": [900.0, 800.0], "transition": 0.3}
TWO_STEPS["motion"]["duration"] = 8.0
SEEDS = 20
EKF_WALKS = (30.0, 100.0)   # px/√s on fx, fy
EKF_FROM = 1.0              # s: the EKF's start-up from the paper's guess is not judged


def simulate(doc, noise_seed=None):
    doc = copy.deepcopy(doc)
    if noise_seed is not None:
        doc["noise"]["seed"] = noise_seed
    cfg = cj.parse_config(doc)
    truth, rec, ok = pipeline.build_recording(cfg, *pipeline.config_keys(cfg))
    assert bool(ok), "the random scene left the image"
    return truth, rec


def true_transitions(doc):
    z = doc["camera"]["zoom"]
    return [[t, t + z["transition"]] for t in z["times"]]


def summary(z: cj.ZoomResult, truth) -> dict:
    k = np.asarray(truth.intrinsics)
    out = ~z.in_transition
    rel = np.abs(z.intrinsics[out] - k[out]) / k[out]
    zscore = np.abs(z.intrinsics[out] - k[out]) / z.std[out]
    return {"status": z.status, "reasons": list(z.reasons), "transitions": z.transitions.tolist(),
            "transition_times": z.transition_times.tolist(), "frames_outside_transitions": int(out.sum()),
            "frames": int(z.ts.size),
            "max_rel_error_pct": {n: float(100 * rel[:, i].max()) for i, n in enumerate(("fx", "fy", "u0", "v0"))},
            "max_abs_error_over_std": {n: float(zscore[:, i].max()) for i, n in enumerate(("fx", "fy", "u0", "v0"))},
            "segments": [s.to_dict() for s in z.segments],
            "windows": [w.to_dict() for w in z.windows]}


def online(doc, walk):
    """The EKF on the same recording (same seeds), with an intrinsics random walk."""
    doc = copy.deepcopy(doc)
    doc["observer"] = {"kind": "ekf", "pixel_std": 0.3, "intrinsics_walk": [walk, walk, 1.0, 1.0]}
    res = cj.run_config(cj.parse_config(doc))
    k, kt = np.asarray(res.solution.intrinsics), np.asarray(res.truth.intrinsics)
    ts = np.asarray(res.truth.ts)
    judged = (ts >= EKF_FROM) & outside(ts, true_transitions(doc))
    rel = np.abs(k - kt) / kt
    return k, {"walk_px_per_sqrt_s": walk, "solver_status": cj.result_name(res.solution.result),
               "final": k[-1].tolist(), "judged_from_s": EKF_FROM,
               "max_rel_error_pct_outside_true_transitions": {n: float(100 * rel[judged, i].max())
                                                               for i, n in enumerate(("fx", "fy"))}}


def outside(ts, intervals):
    keep = np.ones(ts.shape, bool)
    for a, b in intervals:
        keep &= ~((ts > a) & (ts < b))
    return keep


def figure(panels, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(panels), figsize=(6.2 * len(panels), 6.4), sharex="col",
                             gridspec_kw={"height_ratios": [2, 1]})
    for col, (title, z, truth, true_tr, ekf) in enumerate(panels):
        top, bottom = axes[0, col], axes[1, col]
        k = np.asarray(truth.intrinsics)
        ts = z.ts
        for ax in (top, bottom):
            for a, b in z.transitions:
                ax.axvspan(a, b, color="0.88", lw=0, label="detected transition" if ax is top and a == z.transitions[0][0] else None)
            for a, b in true_tr:
                ax.axvspan(a, b, color="tab:red", alpha=0.18, lw=0, label="true transition" if ax is top and a == true_tr[0][0] else None)
        fit = ~z.in_transition
        top.plot(ts, k[:, 0], color="k", lw=1.2, label="true fx")
        top.plot(ts, np.where(fit, z.fx, np.nan), color="tab:blue", lw=1.6, label="batch fx(t)")
        near = ~fit | np.r_[~fit[1:], False] | np.r_[False, ~fit[:-1]]   # with the fitted frames either side
        top.plot(ts, np.where(near, z.fx, np.nan), color="tab:blue", lw=0.8, ls=":",
                 label="interpolated (not fitted)")
        top.fill_between(ts, z.fx - 2 * z.fx_std, z.fx + 2 * z.fx_std, where=fit, color="tab:blue", alpha=0.3,
                         lw=0, label="fx ±2σ")
        if ekf is not None:
            top.plot(ts, ekf[1][:, 0], color="tab:green", lw=1.0, ls="-.",
                     label=f"online EKF fx (walk {ekf[0]:g} px/√s)")
        top.plot(ts, k[:, 1], color="0.4", lw=0.8, ls="--", label="true fy")
        top.plot(ts, np.where(fit, z.fy, np.nan), color="tab:orange", lw=1.0, ls="--", label="batch fy(t)")
        top.set_ylabel("focal length (px)")
        top.set_ylim(680, 920)
        top.set_title(title, fontsize=10)
        top.legend(fontsize=7, loc="center left", ncol=2)
        out = ~z.in_transition
        for i, (name, c) in enumerate((("fx", "tab:blue"), ("fy", "tab:orange"))):
            err = np.where(out, 100 * (z.intrinsics[:, i] - k[:, i]) / k[:, i], np.nan)
            band = np.where(out, 200 * z.std[:, i] / k[:, i], np.nan)
            bottom.plot(ts, err, color=c, lw=1.0, label=f"{name} error")
            bottom.fill_between(ts, err - band, err + band, color=c, alpha=0.2, lw=0, label=f"{name} ±2σ")
        for s in (-0.5, 0.5):
            bottom.axhline(s, color="tab:red", lw=0.8, ls="--", label="±0.5 %" if s > 0 else None)
        bottom.set_ylim(-0.8, 0.8)
        bottom.set_xlabel("time (s)")
        bottom.set_ylabel("error outside transitions (%)")
        bottom.legend(fontsize=7, loc="lower right", ncol=5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    t0 = time.perf_counter()
    out = {"config_one_step": ONE_STEP, "config_two_steps": TWO_STEPS, "pixel_std": 0.3, "points": 8,
           "motion": "the paper's eq 27"}
    truth, rec = simulate(ONE_STEP)
    detected = cj.calibrate_zoom(rec)
    given = cj.calibrate_zoom(rec, breakpoints=[2.2], guard=0.2)
    one = cj.calibrate_zoom(rec, breakpoints=[])
    out["one_step"] = {"detected": summary(detected, truth), "given_breakpoint": summary(given, truth),
                       "one_constant_segment": {"status": one.status, "reasons": list(one.reasons),
                                                "intrinsics": one.segments[0].intrinsics.tolist()}}
    mc = []
    for seed in range(SEEDS):
        tr, r = simulate(ONE_STEP, noise_seed=100 + seed)
        mc.append(summary(cj.calibrate_zoom(r), tr))
    out["one_step_noise_seeds"] = {
        "seeds": SEEDS, "successful": sum(m["status"] == "successful" for m in mc),
        "one_transition_holding_the_ramp": sum(len(m["transitions"]) == 1 and m["transitions"][0][0] <= 2.0 + 1e-9
                                               and m["transitions"][0][1] >= 2.4 - 1e-9 for m in mc),
        "max_rel_error_pct_fx": [m["max_rel_error_pct"]["fx"] for m in mc],
        "max_rel_error_pct_fy": [m["max_rel_error_pct"]["fy"] for m in mc],
        "max_abs_error_over_std_fx": [m["max_abs_error_over_std"]["fx"] for m in mc],
    }
    truth2, rec2 = simulate(TWO_STEPS)
    two = cj.calibrate_zoom(rec2)
    out["two_steps"] = {"detected": summary(two, truth2)}
    ekf = {w: online(ONE_STEP, w) for w in EKF_WALKS}
    out["one_step_online_ekf"] = [e[1] for e in ekf.values()]
    out["seconds"] = time.perf_counter() - t0
    with open(os.path.join(HERE, "zoom.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    figure([("fx 700 → 900 px over 2.0-2.4 s (transition detected)", detected, truth, true_transitions(ONE_STEP),
             (EKF_WALKS[-1], ekf[EKF_WALKS[-1]][0])),
            ("700 → 900 → 800 px at 2.5 s and 5.5 s (detected)", two, truth2, true_transitions(TWO_STEPS), None)],
           os.path.join(HERE, "zoom.png"))
    ms = out["one_step_noise_seeds"]
    print(f"one step, detected: {detected.status}, transitions {detected.transitions.tolist()}, max fx error "
          f"{out['one_step']['detected']['max_rel_error_pct']['fx']:.3f} %; given: {given.status}, "
          f"{out['one_step']['given_breakpoint']['max_rel_error_pct']['fx']:.3f} %; one segment: {one.status}")
    print(f"{SEEDS} seeds: {ms['successful']} successful, {ms['one_transition_holding_the_ramp']} found the ramp, "
          f"worst fx error {max(ms['max_rel_error_pct_fx']):.3f} %, fy {max(ms['max_rel_error_pct_fy']):.3f} %")
    print(f"two steps: {two.status}, transitions {two.transitions.tolist()}, max fx error "
          f"{out['two_steps']['detected']['max_rel_error_pct']['fx']:.3f} %")
    for e in out["one_step_online_ekf"]:
        print(f"online EKF, walk {e['walk_px_per_sqrt_s']:g} px/√s: {e['solver_status']}, final fx {e['final'][0]:.1f}, "
              f"max fx error from {EKF_FROM:g} s outside the ramp "
              f"{e['max_rel_error_pct_outside_true_transitions']['fx']:.2f} %")
    print(f"{out['seconds']:.0f} s")


if __name__ == "__main__":
    main()
