"""camobs-jax: online camera calibration by nonlinear observers (Fang et al. 2011).

Layers, data flowing one way: model -> scenario and measurements -> estimators ->
drivers and batch fits -> runs, metrics and figures. ``camobs_jax.sweeps`` and
``camobs_jax.cli`` are the application layer on top (``load_sweep``/``run_sweep``
are re-exported here lazily, so that importing the library stays light)."""

import jax

# The regression is conditioned ~1e9 in raw pixels: float64 is not optional here.
jax.config.update("jax_enable_x64", True)

from ._version import __version__ as __version__

# errors and results
from ._errors import CamobsInputError as CamobsInputError
from ._results import RESULTS as RESULTS
from ._results import EstimationError as EstimationError
from ._results import result_name as result_name

# model: camera (eqs 5-7, 13), kinematics (eqs 4, 9, 11), regression (eqs 13-15)
from ._camera import INTRINSIC_NAMES as INTRINSIC_NAMES
from ._camera import THETA_NAMES as THETA_NAMES
from ._camera import back_project as back_project
from ._camera import intrinsic_matrix as intrinsic_matrix
from ._camera import intrinsics_from_theta as intrinsics_from_theta
from ._camera import project as project
from ._camera import theta_from_intrinsics as theta_from_intrinsics
from ._kinematics import image_jacobian as image_jacobian
from ._kinematics import pan_tilt_pixel_velocity as pan_tilt_pixel_velocity
from ._kinematics import point_velocity as point_velocity
from ._regressor import output_from_pixels as output_from_pixels
from ._regressor import regressor as regressor
from ._regressor import split_state as split_state
from ._regressor import state_from_pixels as state_from_pixels
from ._regressor import transition_matrix as transition_matrix

# scenario: motion (eq 27, 29), scene (Assumption 1), exact-rotation truth
from ._motion import AbstractAngularVelocity as AbstractAngularVelocity
from ._motion import AbstractIntrinsicsSchedule as AbstractIntrinsicsSchedule
from ._motion import ConstantIntrinsics as ConstantIntrinsics
from ._motion import MultisineAngularVelocity as MultisineAngularVelocity
from ._motion import PaperAngularVelocity as PaperAngularVelocity
from ._motion import RampIntrinsics as RampIntrinsics
from ._motion import SampledAngularVelocity as SampledAngularVelocity
from ._scene import check_assumption_1 as check_assumption_1
from ._simulate import Scenario as Scenario
from ._simulate import Truth as Truth
from ._simulate import check_scenario as check_scenario
from ._simulate import paper_scenario as paper_scenario
from ._simulate import random_scene as random_scene
from ._simulate import simulate_truth as simulate_truth

# measurements and recordings (one type for simulated and recorded data)
from ._measurements import AbstractPixelNoise as AbstractPixelNoise
from ._measurements import GaussianNoise as GaussianNoise
from ._measurements import LowPassFilter as LowPassFilter
from ._measurements import NoNoise as NoNoise
from ._measurements import PaperGlobalNoise as PaperGlobalNoise
from ._measurements import StepNoise as StepNoise
from ._measurements import measure as measure
from ._recording import Recording as Recording
from ._recording import check_excitation as check_excitation
from ._recording import recording_from_arrays as recording_from_arrays
from ._recording import validate_recording as validate_recording
from ._tracks import load_tracks as load_tracks
from ._tracks import save_tracks as save_tracks

# online estimators and their options
from ._estimators import KINDS as KINDS
from ._estimators import AbstractEstimator as AbstractEstimator
from ._estimators import EstimatorOptions as EstimatorOptions
from ._estimators import EKFOptions as EKFOptions
from ._estimators import EKFState as EKFState
from ._estimators import Fang2011Observer as Fang2011Observer
from ._estimators import GatedFang2011Observer as GatedFang2011Observer
from ._estimators import Fang2011Options as Fang2011Options
from ._estimators import FilteredLeastSquares as FilteredLeastSquares
from ._estimators import FilteredLSOptions as FilteredLSOptions
from ._estimators import Intrinsics as Intrinsics
from ._estimators import error_dynamics as error_dynamics
from ._estimators import least_squares_estimator as least_squares_estimator
from ._estimators import PixelEKF as PixelEKF
from ._estimators import recommended_observer as recommended_observer

# drivers
from ._scan import scan_states as scan_states
from ._solve import FramePath as FramePath
from ._solve import ObserverSolution as ObserverSolution
from ._solve import solve_observer as solve_observer
from ._solvers import RK4 as RK4

# batch fits and the bound
from ._batch import BatchResult as BatchResult
from ._batch import ReprojectionModel as ReprojectionModel
from ._batch import calibrate_batch as calibrate_batch
from ._crlb import CRLBCurve as CRLBCurve
from ._crlb import CRLBResult as CRLBResult
from ._crlb import crlb as crlb
from ._crlb import crlb_curve as crlb_curve
from ._linear import LinearResult as LinearResult
from ._linear import calibrate_linear as calibrate_linear

# runs, estimates and metrics
from ._config import RunConfig as RunConfig
from ._config import load_config as load_config
from ._config import parse_config as parse_config
from ._estimate import Estimate as Estimate
from ._estimate import estimate as estimate
from ._metrics import MetricSpec as MetricSpec
from ._metrics import TrajectoryMetrics as TrajectoryMetrics
from ._metrics import relative_error as relative_error
from ._metrics import settle_time as settle_time
from ._metrics import solution_metrics as solution_metrics
from ._metrics import trajectory_metrics as trajectory_metrics
from ._run import RunResult as RunResult
from ._run import run_config as run_config
from ._run import simulate_run as simulate_run
from ._tune import TuneResult as TuneResult
from ._tune import TuneSpec as TuneSpec
from ._tune import load_tune_spec as load_tune_spec
from ._tune import parse_tune_spec as parse_tune_spec
from ._tune import tune as tune

_LAZY = {"load_sweep", "run_sweep", "load_sweep_spec", "parse_sweep", "SweepSpec"}


def __getattr__(name):
    # The sweeps layer imports xarray; load it on first use only.
    if name in _LAZY:
        from . import sweeps

        return getattr(sweeps, name)
    raise AttributeError(f"module 'camobs_jax' has no attribute {name!r}")
