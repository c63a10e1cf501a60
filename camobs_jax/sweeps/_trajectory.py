"""One sweep trajectory on the device: the run pipeline with the point's values.

The function is ``_run.run_metrics`` (``simulate_run``, then the trajectory's
metrics) of the group's config with the value axes replaced by traced values
(``_options.with_values``): nothing of the physics is written here a second time."""

from __future__ import annotations

from collections.abc import Callable

import jax

from .._config import RunConfig
from .._options import with_values
from .._run import run_metrics
from ._spec import SEED_AXES, SweepSpec


def trajectory_keys(spec: SweepSpec, values: dict, point, traj):
    """(scene key, noise key) of item (point, trajectory): ``fold_in(fold_in(
    PRNGKey(seed), point), trajectory)`` split by stream (point = 0 with common
    random numbers); an explicit ``scene.seed``/``noise.seed`` axis value replaces
    ``fold_in(PRNGKey(seed), point)`` by ``PRNGKey(value)`` for its stream."""
    out = []
    for which, name in enumerate(SEED_AXES):
        if name in values:
            base = jax.random.PRNGKey(values[name])
        else:
            base = jax.random.fold_in(jax.random.PRNGKey(spec.seed), 0 if spec.common_random_numbers else point)
        out.append(jax.random.fold_in(jax.random.fold_in(base, traj), which))
    return tuple(out)


def item_config(cfg: RunConfig, spec: SweepSpec, values: dict) -> RunConfig:
    """The group's config with the point's value-axis values (seeds feed the keys)."""
    return with_values(cfg, {k: v for k, v in values.items() if k not in SEED_AXES})


def trajectory_fn(cfg: RunConfig, spec: SweepSpec) -> Callable:
    """(values, point, trajectory) -> dict of metrics, for one static group; vmappable."""
    names = spec.value_axes

    def one(values, point, traj):
        values = {k: values[k] for k in names}
        scene_key, noise_key = trajectory_keys(spec, values, point, traj)
        return run_metrics(item_config(cfg, spec, values), spec.metrics, scene_key, noise_key,
                           trajectories=spec.save_trajectories)

    return one
