"""The paper observer with tuned gains (issue 19, item 10): the tuner's ``fixed`` and
``windows`` (a diagonal Λ stays diagonal; a claim's time windows), the full-Λ factor's
gradient against central differences, and CLAIMS.md's section written from the
tuned-gains JSON (``experiments/tuned_paper_gains.py``)."""

import copy
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax import _claims, _figures, _tune
from camobs_jax._estimators._fang2011 import lambda_from_factor

from .helpers import PAPER_POINTS

TINY = {
    "camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0},
    "motion": {"profile": "paper", "duration": 1.0, "fps": 30.0},
    "scene": {"points": PAPER_POINTS},
    "noise": {"kind": "gaussian", "std": 0.1},
    "observer": {"kind": "fang2011", "substeps": 2, "gains": "tuned-diagonal", "c": 1e3},
    "tune": {"scenes": "config", "held_out": 0, "steps": 2, "learning_rate": 0.05, "time_weight": "window",
             "windows": [[0.3, 0.6], [0.8, 2.0]]},
}


def _doc(**tune):
    doc = copy.deepcopy(TINY)
    doc["tune"].update(tune)
    return doc


def test_fixed_lambda_lower_keeps_a_diagonal_lambda_diagonal():
    res = cj.tune(_tune.parse_tune_spec(_doc(fixed=["lambda_lower"])), progress=False)
    free = cj.tune(_tune.parse_tune_spec(_doc()), progress=False)
    assert res.best_step > 0 and free.best_step > 0                      # the steps lowered the loss
    assert np.array_equal(res.params["lambda_lower"], res.initial_params["lambda_lower"])
    assert not np.allclose(res.params["lambda_log_diag"], res.initial_params["lambda_log_diag"])
    lam = np.asarray(res.config.observer.gains.lambda_matrix)
    assert np.array_equal(lam, np.diag(np.diag(lam))) and np.all(np.diag(lam) > 0)
    # without it the factor's lower part moves: Λ leaves the paper's diagonal form
    off = np.asarray(free.config.observer.gains.lambda_matrix) - np.diag(np.diag(free.config.observer.gains.lambda_matrix))
    assert np.max(np.abs(off)) > 0
    assert _tune.report(res, _tune.parse_tune_spec(_doc(fixed=["lambda_lower"])))["fixed"] == ["lambda_lower"]


@pytest.mark.parametrize("fixed,match", [
    (["lambda_lowr"], r"\[tune\] fixed: 'lambda_lowr' is not a tunable parameter of 'fang2011' .*"
                      r"did you mean 'lambda_lower'"),
    (["log_k_output", "lambda_log_diag", "lambda_lower"], r"\[tune\] fixed: fixes every tunable parameter"),
])
def test_fixed_names_are_checked_before_any_step(fixed, match):
    with pytest.raises(cj.CamobsInputError, match=match):
        cj.tune(_tune.parse_tune_spec(_doc(fixed=fixed)), progress=False)


@pytest.mark.parametrize("change,match", [
    (dict(fixed=[1]), r"\[tune\] fixed: must be a list of parameter names"),
    (dict(time_weight="ramp"), r"\[tune\] windows: needs time_weight = \"window\""),
    (dict(settle=0.2), r"\[tune\] windows: give settle or windows, not both"),
    (dict(windows=[[0.5, 0.5]]), r"\[tune\] windows: must be one or more \[start, stop\] pairs"),
    (dict(windows=[[1.5, 2.0]]), r"\[tune\] windows: every window starts after the end of the run"),
    (dict(windows=[0.5, 1.0]), r"\[tune\] windows: must have shape"),
    (dict(windows=[[-1.0, 1.0]]), r"\[tune\] windows: values must be >= 0"),
])
def test_bad_fixed_and_windows_name_the_key(change, match):
    with pytest.raises(cj.CamobsInputError, match=match):
        _tune.parse_tune_spec(_doc(**change))


def test_window_weights_cover_only_the_windows():
    ts = jnp.linspace(0.0, 2.0, 21)    # frames every 0.1 s
    w = np.asarray(_tune.time_weights(ts, 0.0, "window", [[0.3, 0.6], [1.5, 9.0]]))
    inside = np.isin(np.arange(21), [3, 4, 5, 15, 16, 17, 18, 19, 20])
    assert np.isclose(w.sum(), 1.0) and np.all(w[~inside] == 0) and np.allclose(w[inside], 1 / inside.sum())


def test_full_lambda_factor_is_spd_and_its_jacobian_matches_central_differences():
    rng = np.random.default_rng(7)
    for _ in range(4):
        d, low = rng.normal(size=6) * 2 - 4, rng.normal(size=15) * 1.5
        lam = np.asarray(lambda_from_factor(d, low))
        assert np.array_equal(lam, lam.T) and np.linalg.eigvalsh(lam).min() > 0
    x0 = np.concatenate([d, low])
    f = jax.jit(lambda x: lambda_from_factor(x[:6], x[6:]).ravel())
    jac = np.asarray(jax.jacrev(f)(jnp.asarray(x0)))
    h = 1e-6
    fd = np.stack([(np.asarray(f(jnp.asarray(x0 + h * e))) - np.asarray(f(jnp.asarray(x0 - h * e)))) / (2 * h)
                   for e in np.eye(21)], axis=1)
    assert np.max(np.abs(jac - fd)) < 1e-6 * np.max(np.abs(jac))


def _claim(cid, value, holds, present=(5.67, False), unit="s"):
    c = {"id": cid, "figure": "fig6", "claim": f"claim {cid}", "metric": "m", "unit": unit,
         "limit": _claims.LIMITS[cid], "present": {"diagonal": {"value": present[0], "holds": present[1]},
                                                    "gramian": {"value": None, "holds": False}}}
    c["tuned_diagonal"] = {"value": value[0], "holds": holds[0]}
    c["tuned_full"] = {"value": value[1], "holds": holds[1]}
    return c


LAMBDA = np.array([5.7e-4, 54.9, 251.0, 2.7e-3, 1690.0, 405.0])   # a stable diagonal Λ on the paper scene


def _tuned_json():
    gains = {"observer": {"kind": "fang2011", "gains": "explicit", "k_output": [20.0] * 6,
                          "lambda_matrix": np.diag(LAMBDA).tolist()},
             "objective": 1e-5, "objective_start": 1e-2}
    full = dict(gains, observer=dict(gains["observer"], lambda_matrix=np.diag(LAMBDA * 1.1).tolist()))
    return {"produced_by": {"file": "experiments/tuned_paper_gains.py",
                            "command": ".venv/bin/python experiments/tuned_paper_gains.py", "seconds": 300.0},
            "objective": "Objective: the squared relative error on the claims' windows.",
            "experiments": {str(n): {"diagonal": gains, "full": full, "windows": [[3.0 + n, 6.0]]} for n in (1, 2, 3)},
            "claims": [_claim("E2-start", (2.5, 1.3), (True, True)),
                       _claim("E2-recover", (None, 3.2), (False, False)),
                       _claim("E3-track", (4.0, 0.8), (False, True), present=(114.0, False), unit="%")],
            "noise_cost": "Noise costs this much."}


def test_the_claims_section_is_written_from_the_json(tmp_path):
    data = _tuned_json()
    md = _claims.tuned_markdown(data)
    assert md.startswith("## The paper observer with tuned gains")
    assert "experiments/tuned_paper_gains.json" in md and ".venv/bin/python experiments/tuned_paper_gains.py" in md
    rows = {ln.split(" | ")[0].lstrip("| "): ln for ln in md.splitlines() if ln.startswith("| claim E")}
    assert set(rows) == {"claim E2-start", "claim E2-recover", "claim E3-track"}
    assert rows["claim E2-start"].endswith("| met |") and "**5.67 s**" in rows["claim E2-start"]
    assert "misses by 1.2 s (best: full Λ)" in rows["claim E2-recover"] and "| **never** |" in rows["claim E2-recover"]
    assert rows["claim E3-track"].endswith("| met (full Λ only) |")
    assert "Tuned diagonal Λ meets 1 and tuned full Λ 2 of 3 claims" in md and "Noise costs this much." in md
    assert "Λ = diag(0.00057, 54.9, 251, 0.0027, 1.69e+03, 405)" in md
    assert "(experiment 1 before 4 s, experiment 2 before 5 s, experiment 3 before 6 s:" in md
    # the figures job's rerun: agreeing values, or a stale file named as such
    same = {(c["id"], f): c[f]["value"] for c in data["claims"] for f in _claims.TUNED_FORMS}
    assert "every value agrees with the file" in _claims.tuned_markdown(data, same)
    assert "**the file is stale** (E2-start full Λ: file 1.3, now 1.9)" in _claims.tuned_markdown(
        data, {**same, ("E2-start", "tuned_full"): 1.9})
    # the figures job reads the file (and checks it)
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps(data))
    assert _figures.load_tuned(str(path)) == data and _figures.load_tuned(str(tmp_path / "none.json")) is None
    path.write_text("{not json")
    with pytest.raises(cj.CamobsInputError, match="tuned.json: not a readable tuned-gains JSON"):
        _figures.load_tuned(str(path))


@pytest.mark.parametrize("drop,match", [
    (lambda d: d.pop("objective"), r"missing field objective "),
    (lambda d: d["claims"][1].pop("tuned_full"), r"missing field claims\[E2-recover\]\.tuned_full "),
    (lambda d: d["claims"][0]["tuned_diagonal"].pop("holds"), r"missing field claims\[E2-start\]\.tuned_diagonal\.holds "),
    (lambda d: d["experiments"]["2"].pop("full"), r"missing field experiments\.2\.full "),
    (lambda d: d["produced_by"].pop("command"), r"missing field produced_by\.command "),
])
def test_a_json_without_a_field_is_refused_by_name(drop, match):
    data = _tuned_json()
    drop(data)
    with pytest.raises(cj.CamobsInputError, match=r"tuned_paper_gains\.json: " + match):
        _claims.tuned_markdown(data)


def test_shortfall():
    assert _claims.shortfall({"id": "E2-start", "value": 5.67, "holds": False, "limit": 3.0, "unit": "s"}) == \
        "misses by 2.67 s"
    assert _claims.shortfall({"id": "E2-recover", "value": None, "holds": False, "limit": 2.0, "unit": "s"}) == "never"
    assert _claims.shortfall({"id": "E3-settle", "value": 0.5, "holds": False, "limit": 1.0, "unit": "%"}) == \
        "not below its value at 10 s"
    assert _claims.shortfall({"id": "E2-start", "value": 1.0, "holds": True, "limit": 3.0, "unit": "s"}) == "met"


@pytest.mark.slow
def test_figures_draw_and_report_the_tuned_gains(tmp_path):
    """The figures job with a tuned-gains file: the dashed runs' columns in Figs 4, 6 and
    8's CSVs, and the section with the rerun check (the fake file's values are stale)."""
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps(_tuned_json()))
    _figures.paper_figures(str(tmp_path / "figs"), ("diagonal",), tuned_path=str(path))
    for fig in ("fig4", "fig6", "fig8"):
        head = (tmp_path / "figs" / f"{fig}.csv").read_text().splitlines()[0].split(",")
        assert {"fx_tuned_diagonal", "v0_tuned_full", "fx_diagonal"} <= set(head)
    md = (tmp_path / "figs" / "CLAIMS.md").read_text()
    assert "## The paper observer with tuned gains" in md and "**the file is stale**" in md
