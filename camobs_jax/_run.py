"""One entry point for a configured run: scenario -> truth -> measurements -> observer."""

import equinox as eqx
import jax.numpy as jnp

from ._config import RunConfig, build_estimator, build_measurements, build_scenario
from ._measurements import Measurements
from ._simulate import Truth, simulate_truth
from ._solve import ObserverSolution, solve_observer


class RunResult(eqx.Module):
    truth: Truth
    measurements: Measurements
    solution: ObserverSolution


def run_config(cfg: RunConfig) -> RunResult:
    """Simulate the configured scenario and run the configured observer on it."""
    scenario = build_scenario(cfg)
    truth = simulate_truth(scenario)
    meas = build_measurements(cfg, truth)
    est = build_estimator(cfg, meas)
    sol = solve_observer(est, meas, jnp.asarray(cfg.observer["initial"]),
                         substeps=cfg.observer["substeps"], interpolation=cfg.observer["interpolation"])
    return RunResult(truth, meas, sol)
