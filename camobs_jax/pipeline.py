"""The pipeline's steps, public: what ``run_config``, the sweeps and the tuner are made
of, for scripts that need one step alone or a run on their own scenes.

A configured run is config -> scenario (eq 27 motion, eq 29 ramp, Assumption 1
scene) -> truth -> measurements (section 4's noise, the gyro) -> estimator (eqs
16-18, or the other kinds) -> solution -> metrics, one builder a step:

- :func:`build_omega`, :func:`build_intrinsics_schedule`, :func:`build_scenario`
  (``points``: explicit scene points as an array argument, so that scenes can be a
  traced, vmapped input), :func:`build_noise`, :func:`build_measurements`,
  :func:`build_recording`, :func:`build_estimator`, :func:`observe` (the estimator
  run over a recording as ``[observer]`` says);
- :func:`simulate_run` (the whole run, traceable; ``points`` as above),
  :func:`run_metrics` (one run's numbers as a sweep stores them: the body of every
  sweep trajectory), :func:`run_config` (checked on the host first);
- :func:`traced_numbers` (a config's numbers as arrays, so that jit compiles once per
  structure, not once per value) and :func:`with_values` (a config with keys
  replaced by possibly traced values: how sweeps and tuning make traced runs);
- :func:`config_keys`, :func:`check_config_scene`, :func:`read_toml`;
- :class:`RawGyro` (a raw gyro log at its own rate and clock for ``measure``);
- the gain designs the ``[observer] gains`` keys name (:func:`gramian_gain` on
  :func:`regressor_gramian`, the example gains), the batch fit's pieces, the coarse
  video-gyro sync, a tracks file's metadata, and the result names in order.

Every name is the library's own object (no copy): ``pipeline.simulate_run is
camobs_jax.simulate_run``."""

from ._batch import DEFAULT_SUBSTEPS, fit_frame_model, frame_model, initial_bearings, rotation_guess
from ._config import RunConfig, load_config, parse_config, read_toml
from ._gains import EXAMPLE_K_OUTPUT, EXAMPLE_K_PARAM, gramian_gain, regressor_gramian
from ._measurements import RawGyro
from ._metrics import METRIC_FIELDS
from ._options import with_values
from ._result_names import NAMES as RESULT_NAMES
from ._run import (
    RunResult,
    build_estimator,
    build_intrinsics_schedule,
    build_measurements,
    build_noise,
    build_omega,
    build_recording,
    build_scenario,
    check_config_scene,
    config_keys,
    observe,
    run_config,
    run_metrics,
    simulate_run,
    traced_numbers,
)
from ._simulate import frame_rotations
from ._sync import axis_evidence, coarse_offset, flow_rotations, image_speed, mean_rate_norm, mean_rate_vector
from ._tracks import tracks_metadata
from ._tune import observer_doc
from ._tune import run_keys as tune_run_keys

__all__ = [
    "DEFAULT_SUBSTEPS", "EXAMPLE_K_OUTPUT", "EXAMPLE_K_PARAM", "METRIC_FIELDS", "RESULT_NAMES", "RawGyro",
    "RunConfig", "RunResult", "axis_evidence", "build_estimator", "build_intrinsics_schedule",
    "build_measurements", "build_noise", "build_omega", "build_recording", "build_scenario", "check_config_scene",
    "coarse_offset", "config_keys", "fit_frame_model", "flow_rotations", "frame_model", "frame_rotations",
    "gramian_gain", "image_speed", "initial_bearings", "load_config", "mean_rate_norm", "mean_rate_vector",
    "observe", "observer_doc", "parse_config", "read_toml", "regressor_gramian", "rotation_guess", "run_config",
    "run_metrics", "simulate_run", "traced_numbers", "tracks_metadata", "tune_run_keys", "with_values",
]
