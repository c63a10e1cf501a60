"""``camobs-jax figures [--out paper_figs]``: Figs 3-8 of section 4 and the claims files."""

import json
import os
import time

import jax
import numpy as np

from . import plotting
from ._paper import GAIN_SETS, GUESS, claims_markdown, experiment, measure_claims
from ._regressor import output_from_pixels
from ._solve import solve_observer

_EXPERIMENTS = {
    1: ("fig3", "fig4", "Experiment 1: global noise (σ² = 0.1 px²) + 5 Hz filter", ()),
    2: ("fig5", "fig6", "Experiment 2: one-step noise (σ = 3 px) at 6 s", ((6.0, "disturbance"),)),
    3: ("fig7", "fig8", "Experiment 3: intrinsics ramp at 6 px/s from 6 s to 10 s (eq 29)",
        ((6.0, "ramp start"), (10.0, "ramp end"))),
}


def register(sub):
    p = sub.add_parser("figures", help="regenerate the paper's Figs 3-8 and the claims files")
    p.add_argument("--out", default="paper_figs", help="output folder (default paper_figs)")
    p.set_defaults(func=_main)


def _main(args) -> int:
    os.makedirs(args.out, exist_ok=True)
    start = time.perf_counter()
    guess = np.asarray(GUESS)
    runs, finals = {}, {}
    for number, (fig_out, fig_k, title, events) in _EXPERIMENTS.items():
        truth, meas = experiment(number)
        errs, ks, alts = {}, {}, {}
        y_true = np.asarray(jax.vmap(output_from_pixels)(truth.pixels))
        for gs in GAIN_SETS:
            sol = solve_observer(gs.observer(meas, guess), meas, guess)
            runs[(number, gs.name)] = (truth, meas, sol)
            errs[gs.label] = y_true - np.asarray(sol.state[:, :-6])
            ks[gs.label] = np.asarray(sol.intrinsics)
            alts[gs.label] = np.asarray(sol.principal_point_alt)
            finals[f"experiment {number}, {gs.name}"] = np.round(ks[gs.label][-1], 2).tolist()
        ts = np.asarray(truth.ts)
        plotting.plot_output_errors(ts, errs, f"{fig_out.replace('fig', 'Fig. ')} — {title}: "
                                    "output-state errors", os.path.join(args.out, f"{fig_out}.png"),
                                    events=events, band=1.0)
        plotting.plot_intrinsics(ts, np.asarray(truth.intrinsics), ks, f"{fig_k.replace('fig', 'Fig. ')} — "
                                 f"{title}: intrinsics", os.path.join(args.out, f"{fig_k}.png"),
                                 alt=alts, events=events)
        cols = {"t": ts}
        for gs in GAIN_SETS:
            for j in range(errs[gs.label].shape[1]):
                cols[f"e{j + 1}_{gs.name}"] = errs[gs.label][:, j]
        plotting.write_csv(os.path.join(args.out, f"{fig_out}.csv"), cols)
        cols = {"t": ts}
        for j, n in enumerate(("fx", "fy", "u0", "v0")):
            cols[f"{n}_true"] = np.asarray(truth.intrinsics)[:, j]
            for gs in GAIN_SETS:
                cols[f"{n}_{gs.name}"] = ks[gs.label][:, j]
        for gs in GAIN_SETS:
            cols[f"u0_fyrow_{gs.name}"] = alts[gs.label][:, 0]
            cols[f"v0_fyrow_{gs.name}"] = alts[gs.label][:, 1]
        plotting.write_csv(os.path.join(args.out, f"{fig_k}.csv"), cols)
    claims = measure_claims(runs)
    with open(os.path.join(args.out, "claims.json"), "w") as f:
        json.dump({"gain_sets": {g.name: g.label for g in GAIN_SETS}, "claims": claims,
                   "final_estimates": finals}, f, indent=2)
    with open(os.path.join(args.out, "CLAIMS.md"), "w") as f:
        f.write(claims_markdown(claims, finals))
    held = sum(c["holds"] for c in claims)
    print(f"wrote Figs 3-8, claims.json and CLAIMS.md to {args.out}/ ({held}/{len(claims)} claim checks hold; "
          f"{time.perf_counter() - start:.1f} s)")
    return 0
