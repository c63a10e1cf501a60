"""camobs-jax: online camera calibration by nonlinear observers (Fang et al. 2011).

Layers, data flowing one way: model -> scenario and measurements -> estimators ->
drivers and batch fits -> runs, metrics and figures. ``camobs_jax.sweeps`` and
``camobs_jax.cli`` are the application layer on top.

The names below load on first use (PEP 562), so that a command pays only for what
it runs: ``camobs-jax estimate --method batch`` never imports diffrax or xarray."""

import importlib

import jax

# The regression is conditioned ~1e9 in raw pixels: float64 is not optional here.
jax.config.update("jax_enable_x64", True)

# The persistent compilation cache for every caller, not only the command line: a script
# run again loads its programs instead of compiling them (folder and opt-out: _cache.py).
from ._cache import enable_default_cache as _enable_default_cache

_enable_default_cache()

from ._version import __version__ as __version__

# The public API: module -> names it exports.
_API = {
    # errors and results
    "_errors": ("CamobsInputError",),
    "_results": ("RESULTS", "EstimationError", "result_name"),
    # model: camera (eqs 5-7, 13; lenses), kinematics (eqs 4, 9, 11), regression (eqs 13-15)
    "_camera": (
        "INTRINSIC_NAMES", "THETA_NAMES", "back_project", "intrinsic_matrix", "intrinsics_from_theta",
        "project", "theta_from_intrinsics", "CameraModel", "Pinhole", "KannalaBrandt", "RadialTangential",
        "camera_model", "DISTORTION_MODELS",
    ),
    "_kinematics": ("image_jacobian", "pan_tilt_pixel_velocity", "point_velocity"),
    "_regressor": (
        "output_from_pixels", "regressor", "split_state", "state_from_pixels", "transition_matrix",
    ),
    # scenario: motion (eq 27, 29), scene (Assumption 1), exact-rotation truth
    "_motion": (
        "AbstractAngularVelocity", "AbstractIntrinsicsSchedule", "ConstantIntrinsics",
        "MultisineAngularVelocity", "PaperAngularVelocity", "RampIntrinsics", "SampledAngularVelocity",
        "ZoomIntrinsics",
    ),
    "_scene": ("check_assumption_1",),
    "_simulate": ("Scenario", "Truth", "check_scenario", "paper_scenario", "random_scene", "simulate_truth"),
    # measurements and recordings (one type for simulated and recorded data)
    "_measurements": (
        "AbstractPixelNoise", "GaussianNoise", "LowPassFilter", "NoNoise", "PaperGlobalNoise", "RawGyro",
        "StepNoise", "measure",
    ),
    "_recording": ("Recording", "check_excitation", "recording_from_arrays", "validate_recording"),
    "_tracks": ("load_tracks", "save_tracks"),
    # online estimators and their options
    "_estimators": (
        "KINDS", "AbstractEstimator", "EstimatorOptions", "EKFOptions", "EKFState", "Fang2011Observer",
        "Fang2011Options", "GatedFang2011Observer", "FilteredLeastSquares", "FilteredLSOptions", "Intrinsics",
        "error_dynamics", "gramian_observer", "least_squares_estimator", "PixelEKF",
    ),
    # drivers
    "_scan_driver": ("scan_states",),
    "_diffrax_driver": ("FramePath", "ObserverSolution", "solve_observer"),
    "_rk4": ("RK4",),
    # batch fits and the bound
    "_batch": ("BatchResult", "Cauchy", "Huber", "Linear", "ReprojectionModel", "calibrate_batch"),
    "_crlb": ("CRLBCurve", "CRLBResult", "crlb", "crlb_curve"),
    "_linear": ("LinearResult", "calibrate_linear"),
    "_zoom": ("ZoomResult", "ZoomSegment", "ZoomWindow", "calibrate_zoom"),
    # runs, estimates and metrics
    "_config": ("RunConfig", "load_config", "parse_config"),
    "_estimate": ("Estimate", "estimate"),
    "_metrics": (
        "MetricSpec", "TrajectoryMetrics", "relative_error", "settle_time", "solution_metrics",
        "trajectory_metrics",
    ),
    "_run": ("RunResult", "run_config", "simulate_run"),
    "_tune": ("TuneResult", "TuneSpec", "load_tune_spec", "parse_tune_spec", "tune"),
    # the application layer: sweeps (xarray datasets)
    "sweeps": ("load_sweep", "run_sweep", "load_sweep_spec", "parse_sweep", "SweepSpec"),
}
_WHERE = {name: module for module, names in _API.items() for name in names}
_SUBMODULES = ("cli", "paper", "pipeline", "plotting", "sweeps", "video")
__all__ = sorted(_WHERE)
# Old names refused with the new one (not aliased: "recommended" is the EKF).
_RENAMED = {"recommended_observer": "gramian_observer"}


def __getattr__(name):
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    elif name in _RENAMED:
        raise AttributeError(f"module 'camobs_jax' has no attribute {name!r}: it is now {_RENAMED[name]!r}")
    else:
        raise AttributeError(f"module 'camobs_jax' has no attribute {name!r}")
    globals()[name] = value   # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE) | set(_SUBMODULES))
