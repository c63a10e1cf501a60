"""Names that explain themselves (issue 19, item 5): an old name that now means something
else is refused with the new one, never silently aliased."""

import tomllib
from pathlib import Path

import pytest

import camobs_jax as cj
from camobs_jax._config import parse_config

PAPER = tomllib.loads(Path("examples/paper_noise_off.toml").read_text())


def test_the_gramian_gain_design_is_selected_by_its_name():
    doc = dict(PAPER, observer={"kind": "fang2011", "gains": "gramian"})
    assert type(parse_config(doc).observer.gains).__name__ == "GramianGains"


def test_the_old_gain_name_is_refused_with_the_new_one():
    doc = dict(PAPER, observer={"kind": "fang2011", "gains": "recommended"})
    with pytest.raises(cj.CamobsInputError, match=r"\[observer\] gains: .*got 'recommended' \(did you mean 'gramian'\?"):
        parse_config(doc)


def test_the_old_preset_name_is_refused_with_the_new_one():
    from camobs_jax.paper import with_estimator

    with pytest.raises(cj.CamobsInputError, match=r"unknown estimator 'recommended' \(did you mean 'gramian'\?"):
        with_estimator(dict(PAPER), "recommended")


def test_the_old_function_name_names_the_new_one():
    with pytest.raises(AttributeError, match="gramian_observer"):
        cj.recommended_observer   # noqa: B018
    assert callable(cj.gramian_observer)
