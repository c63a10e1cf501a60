"""The paper's figures job: Figs 3-8 of section 4, their CSVs and the claims files."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time

import numpy as np
from tqdm.auto import tqdm

from . import plotting
from ._claims import (
    DEFAULT_ESTIMATORS,
    ESTIMATOR_PRESETS,
    OUTPUT_SIGMAS,
    START_OFFSET,
    TUNED_FILE,
    TUNED_FORMS,
    check_tuned,
    claims_markdown,
    differenced_bound,
    experiment_doc,
    label,
    measure_claims,
    observer_claims,
    output_band,
    output_errors,
    tuned_markdown,
    with_estimator,
)
from ._errors import CamobsInputError
from ._run import run_config

# The tuned gains' file, beside the package in a checkout (absent in an installed wheel: no section then).
TUNED_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), TUNED_FILE)
_SPARE = {"tuned_diagonal": "tab:purple", "tuned_full": "tab:brown"}
_TWIN = {"tuned_diagonal": "diagonal", "tuned_full": "gramian"}   # the present preset of the same form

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


def load_tuned(path) -> dict | None:
    """The tuned-gains JSON of ``experiments/tuned_paper_gains.py``, checked; None if absent."""
    if path is None or not os.path.exists(path):
        return None
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CamobsInputError(f"{path}: not a readable tuned-gains JSON ({err})") from None
    return check_tuned(data, path)


def _tuned_runs(tuned: dict, estimators, bar) -> tuple[dict, dict, dict]:
    """The tuned gains rerun on the figures' runs: (runs[(n, form)], rerun claim values
    [(id, form)], line styles per form: dashed, in the colour of the present preset of the
    same form where it is drawn)."""
    runs, rerun, styles = {}, {}, {}
    for form in TUNED_FORMS:
        tables = {n: tuned["experiments"][str(n)][form.removeprefix("tuned_")]["observer"] for n in _EXPERIMENTS}
        claims, r = observer_claims(tables, form)
        runs.update({(n, form): r[(n, form)] for n in _EXPERIMENTS})
        rerun.update({(c["id"], form): c["value"] for c in claims})
        twin = _TWIN[form]
        color = plotting.COLORS[estimators.index(twin) % len(plotting.COLORS)] if twin in estimators else _SPARE[form]
        styles[form] = {"color": color, "ls": "--", "lw": 1.5}
        bar.update()
    return runs, rerun, styles


def _tuned_label(form: str) -> str:
    return f"paper's observer, {TUNED_FORMS[form]} tuned for this experiment's claims ({TUNED_FILE})"


def paper_figures(out_dir: str = "paper_figs", estimators=DEFAULT_ESTIMATORS, *,
                  tuned_path: str | None = TUNED_PATH, progress: bool = True) -> FiguresResult:
    """Run experiments 1-3 with every named estimator (``_claims.ESTIMATOR_PRESETS``)
    and write Figs 3-8 (PNG + CSV), ``claims.json`` and ``CLAIMS.md`` into ``out_dir``.

    With the tuned-gains JSON at ``tuned_path`` (``experiments/tuned_paper_gains.py``
    writes it; it is read, not retuned), CLAIMS.md gains the section "The paper observer
    with tuned gains", and where a preset of the paper's observer is drawn, Figs 4, 6
    and 8 draw the tuned gains' runs dashed beside it. ``progress``: a tqdm bar on stderr
    (one step per tuned form, per experiment and estimator, and the claims)."""
    estimators = tuple(estimators)
    cfgs = {(n, e): with_estimator(experiment_doc(n), e) for n in _EXPERIMENTS for e in estimators}  # validate first
    out_cfgs = {(n, e): with_estimator(experiment_doc(n), e, start_offset=START_OFFSET)
                for n in (1, 2) for e in estimators}
    tuned = load_tuned(tuned_path)
    os.makedirs(out_dir, exist_ok=True)
    start = time.perf_counter()
    with_tuned = tuned is not None and any(ESTIMATOR_PRESETS[e][0]["kind"] == "fang2011" for e in estimators)
    total = len(TUNED_FORMS) * with_tuned + len(_EXPERIMENTS) * len(estimators) + 1
    with tqdm(total=total, desc="figures", unit="step", disable=not progress, file=sys.stderr, dynamic_ncols=True,
              leave=False) as bar:
        return _figures(out_dir, estimators, cfgs, out_cfgs, tuned, tuned_path, with_tuned, start, bar)


def _figures(out_dir, estimators, cfgs, out_cfgs, tuned, tuned_path, with_tuned, start, bar) -> FiguresResult:
    tuned_runs, rerun, styles = {}, None, {}
    if with_tuned:
        bar.set_postfix_str("tuned gains")
        tuned_runs, rerun, styles = _tuned_runs(tuned, estimators, bar)
    runs, output_runs, finals, files = {}, {}, {}, []
    for number, (fig_out, fig_k, title, events) in _EXPERIMENTS.items():
        errs, ks, alts = {}, {}, {}
        noise = 0.0
        for name in estimators:
            bar.set_postfix_str(f"experiment {number}, {name}")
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
            bar.update()
        ts = np.asarray(truth.ts)
        k_true = np.asarray(truth.intrinsics)
        paths = [os.path.join(out_dir, f"{f}.{ext}") for f in (fig_out, fig_k) for ext in ("png", "csv")]
        band = output_band(noise if number == 1 else 0.0)
        start_note = f"start ŷ(0) = y(0) ± {START_OFFSET:g} px" if number in (1, 2) else "start ŷ(0) = y(0)"
        plotting.plot_output_errors(ts, errs, f"{fig_out.replace('fig', 'Fig. ')} — {title}: output-state errors "
                                              f"({start_note})", paths[0], events=events, band=band,
                                    band_label=(f"±{band:.2f} px = {OUTPUT_SIGMAS:g}σ of the measured noise of y (the claim: 0.5 s RMS inside)"
                                                if number == 1 else f"±{band:.2f} px"))
        tuned_ks = {form: np.asarray(tuned_runs[(number, form)].solution.intrinsics)
                    for form in TUNED_FORMS if (number, form) in tuned_runs}
        plotting.plot_intrinsics(ts, k_true, {**ks, **{_tuned_label(f): k for f, k in tuned_ks.items()}},
                                 f"{fig_k.replace('fig', 'Fig. ')} — {title}: intrinsics", paths[2], alt=alts,
                                 events=events, relative=number in (1, 2),
                                 styles={_tuned_label(f): styles[f] for f in tuned_ks})
        cols = {"t": ts}
        for name in estimators:
            e = errs[label(name)]
            cols.update({f"e{j + 1}_{name}": e[:, j] for j in range(e.shape[1])})
        plotting.write_csv(paths[1], cols)
        cols = {"t": ts}
        for j, n in enumerate(("fx", "fy", "u0", "v0")):
            cols[f"{n}_true"] = k_true[:, j]
            cols.update({f"{n}_{name}": ks[label(name)][:, j] for name in estimators})
            cols.update({f"{n}_{form}": k[:, j] for form, k in tuned_ks.items()})
        for name in estimators:
            cols[f"u0_fyrow_{name}"] = alts[label(name)][:, 0]
            cols[f"v0_fyrow_{name}"] = alts[label(name)][:, 1]
        plotting.write_csv(paths[3], cols)
        files += paths
    bar.set_postfix_str("claims and the bound")
    claims = measure_claims(runs, estimators, output_runs)
    bound = differenced_bound()
    bar.update()
    with open(os.path.join(out_dir, "claims.json"), "w") as f:
        json.dump({"estimators": {n: label(n) for n in estimators}, "claims": claims,
                   "final_estimates": finals, "crlb_paper_scene": bound}, f, indent=2)
    md = claims_markdown(claims, estimators, finals, bound)
    if tuned is not None:
        md += "\n" + tuned_markdown(tuned, rerun, tuned_path)
    with open(os.path.join(out_dir, "CLAIMS.md"), "w") as f:
        f.write(md)
    files += [os.path.join(out_dir, "claims.json"), os.path.join(out_dir, "CLAIMS.md")]
    return FiguresResult(out_dir, files, claims, time.perf_counter() - start)
