from ._base import AbstractEstimator as AbstractEstimator
from ._ekf import EKFState as EKFState
from ._ekf import PixelEKF as PixelEKF
from ._fang2011 import Fang2011Observer as Fang2011Observer
from ._fang2011 import error_dynamics as error_dynamics
from ._rls import FilteredLeastSquares as FilteredLeastSquares
