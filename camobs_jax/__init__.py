"""camobs-jax: online camera calibration by nonlinear observers (Fang et al. 2011)."""

import jax

# The regression is conditioned ~1e9 in raw pixels: float64 is not optional here.
jax.config.update("jax_enable_x64", True)

from ._batch import BatchResult as BatchResult
from ._batch import ReprojectionModel as ReprojectionModel
from ._batch import calibrate_batch as calibrate_batch
from ._crlb import CRLBResult as CRLBResult
from ._crlb import crlb as crlb
from ._dataset import SweepDataset as SweepDataset
from ._dataset import load_sweep as load_sweep
from ._io import Tracks as Tracks
from ._io import load_tracks as load_tracks
from ._io import save_tracks as save_tracks
from ._io import tracks_from_arrays as tracks_from_arrays
from ._io import tracks_from_measurements as tracks_from_measurements
from ._io import tracks_to_measurements as tracks_to_measurements
from ._linear import LinearResult as LinearResult
from ._linear import calibrate_linear as calibrate_linear
from ._metrics import MetricSpec as MetricSpec
from ._metrics import TrajectoryMetrics as TrajectoryMetrics
from ._metrics import relative_error as relative_error
from ._metrics import settle_time as settle_time
from ._metrics import solution_metrics as solution_metrics
from ._metrics import trajectory_metrics as trajectory_metrics
from ._sweep import SweepSpec as SweepSpec
from ._sweep import load_sweep_spec as load_sweep_spec
from ._sweep import run_sweep as run_sweep
from ._camera import INTRINSIC_NAMES as INTRINSIC_NAMES
from ._camera import THETA_NAMES as THETA_NAMES
from ._camera import back_project as back_project
from ._camera import intrinsic_matrix as intrinsic_matrix
from ._camera import intrinsics_from_theta as intrinsics_from_theta
from ._camera import project as project
from ._camera import theta_from_intrinsics as theta_from_intrinsics
from ._errors import CamobsInputError as CamobsInputError
from ._estimators import AbstractEstimator as AbstractEstimator
from ._estimators import Fang2011Observer as Fang2011Observer
from ._estimators import error_dynamics as error_dynamics
from ._kinematics import image_jacobian as image_jacobian
from ._kinematics import pan_tilt_pixel_velocity as pan_tilt_pixel_velocity
from ._kinematics import point_velocity as point_velocity
from ._measurements import AbstractPixelNoise as AbstractPixelNoise
from ._measurements import GaussianNoise as GaussianNoise
from ._measurements import LowPassFilter as LowPassFilter
from ._measurements import Measurements as Measurements
from ._measurements import NoNoise as NoNoise
from ._measurements import PaperGlobalNoise as PaperGlobalNoise
from ._measurements import StepNoise as StepNoise
from ._measurements import measure as measure
from ._measurements import validate_measurements as validate_measurements
from ._motion import AbstractAngularVelocity as AbstractAngularVelocity
from ._motion import AbstractIntrinsicsSchedule as AbstractIntrinsicsSchedule
from ._motion import ConstantIntrinsics as ConstantIntrinsics
from ._motion import MultisineAngularVelocity as MultisineAngularVelocity
from ._motion import PaperAngularVelocity as PaperAngularVelocity
from ._motion import RampIntrinsics as RampIntrinsics
from ._motion import SampledAngularVelocity as SampledAngularVelocity
from ._regressor import output_from_pixels as output_from_pixels
from ._regressor import regressor as regressor
from ._regressor import split_state as split_state
from ._regressor import state_from_pixels as state_from_pixels
from ._regressor import transition_matrix as transition_matrix
from ._scene import check_assumption_1 as check_assumption_1
from ._simulate import Scenario as Scenario
from ._simulate import Truth as Truth
from ._simulate import check_scenario as check_scenario
from ._simulate import paper_scenario as paper_scenario
from ._simulate import random_scene as random_scene
from ._simulate import simulate_truth as simulate_truth
from ._solve import FramePath as FramePath
from ._solve import ObserverSolution as ObserverSolution
from ._solve import solve_observer as solve_observer
from ._solvers import RK4 as RK4
from ._scan import scan_states as scan_states
