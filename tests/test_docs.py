"""What a user meets first: the README's two commands and first example (it runs and
converges), and every shipped config and spec parses. (The config reference is
generated when the site is built: tests/test_docs_site.py.)"""

import contextlib
import io
import pathlib
import re

import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._claims import ESTIMATOR_PRESETS, experiment_doc, with_estimator
from camobs_jax._config import load_config, read_toml
from camobs_jax._tune import parse_tune_spec
from camobs_jax.sweeps import parse_sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_starts_with_the_two_commands():
    block = README.split("```sh", 1)[1].split("```", 1)[0].strip().splitlines()
    assert [ln.split()[:2] for ln in block] == [["make", "figures"], ["make", "test"]]


def test_readme_first_example_runs_prints_and_converges():
    code = README.split("## A first run", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README first example", "exec"), {})
    text = out.getvalue()
    errors = [float(x) for x in re.findall(r"error ([+-][0-9.]+) px", text)]
    assert len(errors) == 4 and "result: successful" in text, text
    truth = np.asarray(cj._paper.INTRINSICS)
    assert np.all(np.abs(errors) <= 0.01 * truth), text      # within 1 % of every intrinsic at 10 s


@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_example_parses(path):
    doc = read_toml(path)
    if "sweep" in doc:
        parse_sweep(doc)
    elif "tune" in doc:
        parse_tune_spec(doc)
    else:
        load_config(path)


@pytest.mark.parametrize("number", [1, 2, 3])
def test_shipped_experiment_configs_are_the_figures_experiments(number):
    shipped = load_config(ROOT / "examples" / f"experiment{number}.toml")
    assert shipped.to_doc() == with_estimator(experiment_doc(number), "gramian").to_doc()


def test_every_estimator_preset_parses():
    for name in ESTIMATOR_PRESETS:
        with_estimator(experiment_doc(1), name)
