import json
import re

import numpy as np

from camobs_jax.cli import main


def test_figures_and_claims(tmp_path):
    assert main(["figures", "--out", str(tmp_path)]) == 0
    for n in range(3, 9):
        png = tmp_path / f"fig{n}.png"
        assert png.stat().st_size > 20_000
        data = np.loadtxt(tmp_path / f"fig{n}.csv", delimiter=",", skiprows=1)
        assert np.all(np.isfinite(data)) and data.shape[0] in (301, 421)
    doc = json.loads((tmp_path / "claims.json").read_text())
    claims = doc["claims"]
    assert {c["estimator"] for c in claims} == {"diagonal", "recommended"}
    assert len({c["id"] for c in claims}) == 9
    for c in claims:
        assert isinstance(c["holds"], bool) and c["metric"]
    md = (tmp_path / "CLAIMS.md").read_text()
    assert len(re.findall(r"\| fig\d \|", md)) == len(claims)
    # experiment 2 before the disturbance is noise-free: the diagonal gains reach the 1 % band then
    start = next(c for c in claims if c["id"] == "E2-start" and c["estimator"] == "diagonal")
    assert start["value"] is not None and start["value"] < 6.0
