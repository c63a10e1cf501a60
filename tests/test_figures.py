import json
import re

import numpy as np
import pytest

from camobs_jax.cli import main


def _check_files(out):
    for n in range(3, 9):
        png = out / f"fig{n}.png"
        assert png.stat().st_size > 20_000
        data = np.loadtxt(out / f"fig{n}.csv", delimiter=",", skiprows=1)
        assert np.all(np.isfinite(data)) and data.shape[0] in (301, 421)
    return json.loads((out / "claims.json").read_text())["claims"], (out / "CLAIMS.md").read_text()


def test_figures_smoke_with_the_recommended_estimator(tmp_path, capsys):
    """The whole figures job (every experiment, figure, CSV and claim file) for the EKF
    alone; the default set of three estimators is the slow test below. Its progress
    goes to stderr (one step per experiment, and the claims)."""
    assert main(["figures", "--out", str(tmp_path), "--estimators", "ekf"]) == 0
    assert re.search(r"figures: +\d+%\|.*\| [0-4]/4 \[", capsys.readouterr().err)
    claims, md = _check_files(tmp_path)
    assert {c["estimator"] for c in claims} == {"ekf"} and len({c["id"] for c in claims}) == 9
    assert all(isinstance(c["holds"], bool) and c["metric"] for c in claims)
    assert len(re.findall(r"\| fig\d \|", md)) == len(claims)
    e0 = np.loadtxt(tmp_path / "fig3.csv", delimiter=",", skiprows=1)[0, 1:]
    assert np.max(np.abs(e0)) > 5.0                     # the output claims start from a real output error
    assert next(c for c in claims if c["id"] == "E1-accurate")["holds"]   # measured: the EKF holds experiment 1


@pytest.mark.slow
def test_figures_and_claims(tmp_path):
    assert main(["figures", "--out", str(tmp_path)]) == 0
    claims, md = _check_files(tmp_path)
    assert {c["estimator"] for c in claims} == {"diagonal", "gramian", "ekf"}
    assert len({c["id"] for c in claims}) == 9
    for c in claims:
        assert isinstance(c["holds"], bool) and c["metric"]
    assert len(re.findall(r"\| fig\d \|", md)) == len(claims)
    # experiment 2 before the disturbance is noise-free: the diagonal gains reach the 1 % band then
    start = next(c for c in claims if c["id"] == "E2-start" and c["estimator"] == "diagonal")
    assert start["value"] is not None and start["value"] < 6.0
    # the output claims start from a real output error (±5 px on y: 0 or 10 px per row)
    e0 = np.loadtxt(tmp_path / "fig3.csv", delimiter=",", skiprows=1)[0, 1:]
    assert np.max(np.abs(e0)) > 5.0
    # a time that never comes is written as never, and no gain set is "the paper's"
    never = [c for c in claims if c["value"] is None]
    assert never and all(c["unit"] == "s" or c["metric"] for c in never)
    assert "| never |" in md and "The paper gives no gains" in md
    # the EKF is accurate on experiment 1 where the paper's observer is not (measured)
    acc = {c["estimator"]: c for c in claims if c["id"] == "E1-accurate"}
    assert acc["ekf"]["holds"] and not acc["gramian"]["holds"]
