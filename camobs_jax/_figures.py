"""The paper's figures job: Figs 3-8 of section 4, their CSVs and the claims files."""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from . import plotting
from ._claims import (
    DEFAULT_ESTIMATORS,
    OUTPUT_SIGMAS,
    START_OFFSET,
    claims_markdown,
    differenced_bound,
    experiment_doc,
    label,
    measure_claims,
    output_band,
    output_errors,
    with_estimator,
)
from ._run import run_config

_EXPERIMENTS = {
    1: ("fig3", "fig4", "Experiment 1: global noise (σ² = 0.1 px²) + 5 Hz filter", ()),
    2: ("fig5", "fig6", "Experiment 2: one-step noise (σ = 3 px) at 6 s", ((6.0, "disturbance"),)),
    3: ("fig7", "fig8", "Experiment 3: intrinsics ramp at 6 px/s from 6 s to 10 s (eq 29)",
        ((6.0, "ramp start"), (10.0, "ramp end"))),
}


@dataclasses.dataclass
class FiguresResult:
    out_dir: str
    files: list[str]
    claims: list[dict]
    seconds: float

    @property
    def held(self) -> int:
        return sum(c["holds"] for c in self.claims)


def paper_figures(out_dir: str = "paper_figs", estimators=DEFAULT_ESTIMATORS) -> FiguresResult:
    """Run experiments 1-3 with every named estimator (``_claims.ESTIMATOR_PRESETS``)
    and write Figs 3-8 (PNG + CSV), ``claims.json`` and ``CLAIMS.md`` into ``out_dir``."""
    estimators = tuple(estimators)
    cfgs = {(n, e): with_estimator(experiment_doc(n), e) for n in _EXPERIMENTS for e in estimators}  # validate first
    out_cfgs = {(n, e): with_estimator(experiment_doc(n), e, start_offset=START_OFFSET)
                for n in (1, 2) for e in estimators}
    os.makedirs(out_dir, exist_ok=True)
    start = time.perf_counter()
    runs, output_runs, finals, files = {}, {}, {}, []
    for number, (fig_out, fig_k, title, events) in _EXPERIMENTS.items():
        errs, ks, alts = {}, {}, {}
        noise = 0.0
        for name in estimators:
            res = run_config(cfgs[(number, name)])
            runs[(number, name)] = res
            truth, sol = res.truth, res.solution
            # the output figure: the run started with an output error (the paper's
            # own start, ŷ(0) = y(0), has none: its claim could not fail)
            out = run_config(out_cfgs[(number, name)]) if (number, name) in out_cfgs else res
            output_runs[(number, name)] = out
            errs[label(name)], noise = output_errors(out)
            ks[label(name)] = np.asarray(sol.intrinsics)
            alts[label(name)] = np.asarray(sol.principal_point_alt)
            finals[f"experiment {number}, {name}"] = np.round(ks[label(name)][-1], 2).tolist()
        ts = np.asarray(truth.ts)
        k_true = np.asarray(truth.intrinsics)
        paths = [os.path.join(out_dir, f"{f}.{ext}") for f in (fig_out, fig_k) for ext in ("png", "csv")]
        band = output_band(noise if number == 1 else 0.0)
        start_note = f"start ŷ(0) = y(0) ± {START_OFFSET:g} px" if number in (1, 2) else "start ŷ(0) = y(0)"
        plotting.plot_output_errors(ts, errs, f"{fig_out.replace('fig', 'Fig. ')} — {title}: output-state errors "
                                              f"({start_note})", paths[0], events=events, band=band,
                                    band_label=(f"±{band:.2f} px = {OUTPUT_SIGMAS:g}σ of the measured noise of y (the claim: 0.5 s RMS inside)"
                                                if number == 1 else f"±{band:.2f} px"))
        plotting.plot_intrinsics(ts, k_true, ks, f"{fig_k.replace('fig', 'Fig. ')} — {title}: intrinsics",
                                 paths[2], alt=alts, events=events, relative=number in (1, 2))
        cols = {"t": ts}
        for name in estimators:
            e = errs[label(name)]
            cols.update({f"e{j + 1}_{name}": e[:, j] for j in range(e.shape[1])})
        plotting.write_csv(paths[1], cols)
        cols = {"t": ts}
        for j, n in enumerate(("fx", "fy", "u0", "v0")):
            cols[f"{n}_true"] = k_true[:, j]
            cols.update({f"{n}_{name}": ks[label(name)][:, j] for name in estimators})
        for name in estimators:
            cols[f"u0_fyrow_{name}"] = alts[label(name)][:, 0]
            cols[f"v0_fyrow_{name}"] = alts[label(name)][:, 1]
        plotting.write_csv(paths[3], cols)
        files += paths
    claims = measure_claims(runs, estimators, output_runs)
    bound = differenced_bound()
    with open(os.path.join(out_dir, "claims.json"), "w") as f:
        json.dump({"estimators": {n: label(n) for n in estimators}, "claims": claims,
                   "final_estimates": finals, "crlb_paper_scene": bound}, f, indent=2)
    with open(os.path.join(out_dir, "CLAIMS.md"), "w") as f:
        f.write(claims_markdown(claims, estimators, finals, bound))
    files += [os.path.join(out_dir, "claims.json"), os.path.join(out_dir, "CLAIMS.md")]
    return FiguresResult(out_dir, files, claims, time.perf_counter() - start)
