"""The paper's setting, public: section 4's constants (eqs 26-29), its three
experiments as run configs, the named estimator presets the figures compare, and
the claims stated as measured numbers.

- Constants (:mod:`camobs_jax._paper`): the 780x582 image (section 4), the true
  intrinsics of eq 26 (:data:`INTRINSICS`), the initial guess of eq 28
  (:data:`GUESS`), the eq 27 motion (:data:`OMEGA_AMPLITUDE`,
  :data:`OMEGA_FREQUENCY`), 30 fps for 10 s, the fixed four-point scene
  (:data:`POINTS`; the paper's are random), experiment 1's noise (:data:`EXP1_VARIANCE`,
  our :data:`EXP1_FILTER_HZ`), experiment 2's disturbed frame (:data:`EXP2_TIME`,
  :data:`EXP2_STD`) and experiment 3's eq 29 ramp (:data:`RAMP_START`,
  :data:`RAMP_STOP`, :data:`RAMP_RATE`, run to :data:`EXP3_DURATION`).
- Experiments and presets (:mod:`camobs_jax._claims`): :func:`experiment_doc` (the
  config of experiment 1, 2 or 3), :data:`ESTIMATOR_PRESETS` and
  :func:`with_estimator`, and :func:`ekf_model_keys` (what the EKF is told of an
  experiment: experiment 1's noise pattern with :data:`NOISE_FREE_FLOOR`, experiment
  3's ramp as a walk of :data:`RAMP_WALK`).
- Claims: :data:`LIMITS`, :func:`measure_claims`, :func:`observer_run`,
  :func:`observer_claims`, :func:`shortfall`, :func:`claims_markdown`, and the tuned
  paper observer's record (:func:`check_tuned`, :func:`tuned_markdown`).

Every name is the library's own object (no copy)."""

from ._claims import (
    BAND,
    DEFAULT_ESTIMATORS,
    ESTIMATOR_PRESETS,
    LIMITS,
    NOISE_FREE_FLOOR,
    RAMP_WALK,
    START_OFFSET,
    TUNED_COMMAND,
    TUNED_FILE,
    TUNED_FORMS,
    check_tuned,
    claims_markdown,
    ekf_model_keys,
    experiment_doc,
    label,
    measure_claims,
    observer_claims,
    observer_run,
    shortfall,
    tuned_markdown,
    with_estimator,
)
from ._paper import (
    DURATION,
    EXP1_FILTER_HZ,
    EXP1_VARIANCE,
    EXP2_STD,
    EXP2_TIME,
    EXP3_DURATION,
    FPS,
    GUESS,
    IMAGE_SIZE,
    INTRINSICS,
    OMEGA_AMPLITUDE,
    OMEGA_FREQUENCY,
    POINTS,
    RAMP_RATE,
    RAMP_START,
    RAMP_STOP,
)

__all__ = [
    "BAND", "DEFAULT_ESTIMATORS", "DURATION", "ESTIMATOR_PRESETS", "EXP1_FILTER_HZ", "EXP1_VARIANCE", "EXP2_STD",
    "EXP2_TIME", "EXP3_DURATION", "FPS", "GUESS", "IMAGE_SIZE", "INTRINSICS", "LIMITS", "NOISE_FREE_FLOOR",
    "OMEGA_AMPLITUDE", "OMEGA_FREQUENCY", "POINTS", "RAMP_RATE", "RAMP_START", "RAMP_STOP", "RAMP_WALK",
    "START_OFFSET", "TUNED_COMMAND", "TUNED_FILE", "TUNED_FORMS", "check_tuned", "claims_markdown",
    "ekf_model_keys", "experiment_doc", "label", "measure_claims", "observer_claims", "observer_run", "shortfall",
    "tuned_markdown", "with_estimator",
]
