"""The Monte Carlo convergence study's specs (experiments/mc_convergence.py): the grid
pairs every noise level with its true σ (the "told the truth" series is its diagonal),
and the gate spec runs the same scenes and noise draws at σ = 1 px, so that its runs
can be drawn beside the grid's. Read with the library's own parser (nothing runs)."""

import pathlib

from camobs_jax.pipeline import read_toml
from camobs_jax.sweeps import parse_sweep

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def _axes(doc):
    return doc["sweep"]["axes"]


def test_every_noise_level_is_paired_with_its_true_sigma():
    doc = read_toml(EXAMPLES / "sweep_mc_convergence.toml")
    parse_sweep(doc)
    sigmas, told = _axes(doc)["noise.std"], _axes(doc)["observer.pixel_std"]
    assert len(told) == len(sigmas), (sigmas, told)
    for s, p in zip(sigmas, told):
        # σ_p = σ, but > 0 (the EKF's bound) with a floor well below the smallest noise
        assert p == s if s > 0 else 0 < p <= 0.1 * min(x for x in sigmas if x > 0), (s, p)
    assert 0.316 in told     # the fixed series (the filter's default σ_p)


def test_the_gate_spec_runs_the_grids_scenes_at_one_pixel():
    main = read_toml(EXAMPLES / "sweep_mc_convergence.toml")
    gate = read_toml(EXAMPLES / "sweep_mc_convergence_gate.toml")
    parse_sweep(gate)
    for table in ("camera", "motion", "scene", "metrics"):
        assert gate[table] == main[table], table
    assert gate["observer"]["initial"] == main["observer"]["initial"]
    for key in ("trajectories", "seed", "common_random_numbers"):
        assert gate["sweep"][key] == main["sweep"][key], key
    assert main["sweep"]["common_random_numbers"]     # the same draws at every point of both
    assert gate["noise"]["std"] == 1.0 and 1.0 in _axes(main)["noise.std"]
    assert set(_axes(gate)["observer.pixel_std"]) <= set(_axes(main)["observer.pixel_std"])
    assert 0.0 in _axes(gate)["observer.gate_probability"]
