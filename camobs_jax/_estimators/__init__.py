"""Online estimators: one module per estimator, each with its options class.

A new estimator kind is one module (the estimator, its fields declared once with
``_options.param``: bounds, unit, doc; an ``EstimatorOptions`` subclass with its ``TAG``,
the estimator's keys by ``keys_of`` and ``design``) plus one entry in ``KINDS`` below;
config, sweeps, ``simulate``, ``estimate`` and ``figures`` reach it from there, and
``tests/test_estimator_contract.py`` runs the contract every kind keeps."""

from ._base import AbstractEstimator as AbstractEstimator
from ._base import EstimatorOptions as EstimatorOptions
from ._base import Intrinsics as Intrinsics
from ._ekf import EKFOptions as EKFOptions
from ._ekf import EKFState as EKFState
from ._ekf import PixelEKF as PixelEKF
from ._fang2011 import ExampleGains as ExampleGains
from ._fang2011 import ExplicitGains as ExplicitGains
from ._fang2011 import Fang2011Observer as Fang2011Observer
from ._fang2011 import Fang2011Options as Fang2011Options
from ._fang2011 import GatedFang2011Observer as GatedFang2011Observer
from ._fang2011 import GatedState as GatedState
from ._fang2011 import GramianGains as GramianGains
from ._fang2011 import TunedDiagonalGains as TunedDiagonalGains
from ._fang2011 import error_dynamics as error_dynamics
from ._fang2011 import gramian_observer as gramian_observer
from ._rls import FilteredLeastSquares as FilteredLeastSquares
from ._rls import FilteredLSOptions as FilteredLSOptions
from ._rls import least_squares_estimator as least_squares_estimator

# The registry: ``[observer] kind`` -> options class (the first is the default kind).
KINDS = {cls.TAG: cls for cls in (Fang2011Options, FilteredLSOptions, EKFOptions)}
DEFAULT_KIND = "fang2011"
# What ``estimate --method observer`` means: the recommended online estimator.
RECOMMENDED_KIND = "ekf"
