r"""Batch calibration: maximum likelihood on reprojection error over all frames.

The measurement model (eqs 2, 6 with v = 0): each track n is a static direction;
with its bearing m_n = [a_n, b_n, 1] in the camera frame at its first observed
frame r_n, the camera-frame direction at frame t is Q_t Q_{r_n}ᵀ m_n, where
Q' = -[ω - b]× Q is integrated from the sampled gyro (b: an optional constant gyro
bias), and the pixel is p = A m / m_z (eq 6). Unknowns: k = [fx, fy, u0, v0], the
bearings (2 per track), optionally b. Under white Gaussian pixel noise the maximum
likelihood estimate minimises the sum of squared reprojection errors over the
observed (mask) entries; it is solved by a Levenberg-Marquardt whose normal
equations are assembled track by track from an analytic Jacobian (each bearing meets
only its own track: P = 4 + 2N unknowns, a Jacobi-scaled Cholesky solve), started
from a closed-form guess (``rotation_guess``). Its per-observation work is laid out
with the frames as the minor axis, so that ``vmap`` over Monte Carlo trials
vectorises (``benchmarks/bench_batch_vs_scipy.py``).

With ``loss="huber"`` or ``"cauchy"`` the fit is an M-estimate by iteratively
reweighted least squares (a robust scale from the median residual norm, weights per
observation, a per-track outlier test whose rejected tracks are masked out, and
Huber's sandwich covariance): see :func:`calibrate_batch`.

The gyro samples are taken as instantaneous rates at the frame times and are
interpolated by the quintic through the 6 nearest samples (error O(h⁶): the
rotations of the paper's motion at 30 fps are then exact to ~1e-11 rad, where a
cubic leaves 2e-8 rad and linear interpolation 1e-5 rad).

With ``gyro_std``, ``estimate_time_offset`` or a raw gyro stream (``gyro_t``,
``gyro``), :func:`calibrate_batch` uses the model of :mod:`camobs_jax._batch._gyro_model` instead:
frames exposed at t_k + δ on the gyro clock, any gyro rate, and white gyro noise,

.. math:: -\log L = \frac{1}{2\sigma^2}\sum_{k,n} \|p^{obs}_{kn} - p_{kn}(\theta, u)\|^2
          + \frac{1}{2\sigma_g^2}\sum_j \|\tilde\omega_j - u_j\|^2,

with θ = (fx, fy, u0, v0, bearings, [b], [δ]) and u_j the noise-free gyro readings
(nuisance; the rotations are built from u - b). It is minimised by a
Levenberg-Marquardt of its own whose steps eliminate u exactly (Schur complement onto
θ, in Woodbury form: one 3(T-1) Cholesky factorisation per step, whatever the gyro
rate), started from the fit with the gyro taken as exact.

The subpackage, one concept a module: :mod:`._frame` the frame-rate model and its
structure-of-arrays kernels, :mod:`._gyro_model` the gyro-stream model and
:mod:`._eliminate` its nuisance elimination, :mod:`._normal` the arrowhead normal
equations, :mod:`._lm` the Levenberg-Marquardt, :mod:`._losses` the robust losses,
:mod:`._robust` the IRLS rounds and consensus start, :mod:`._covariance` the
covariance algebra, :mod:`._fit_frame` and :mod:`._fit_gyro` the two fits,
:mod:`._optx` the optimistix reference fit, :mod:`._api` :func:`calibrate_batch`."""

from .._interp import STENCIL, rates_at
from ._api import SOLVERS, calibrate_batch
from ._covariance import gauss_newton_covariance, marginal_bound
from ._eliminate import Eliminated, apply_c, apply_ct, cct, eliminate, frame_coupling, huu_inverse_trace
from ._fit_frame import _build_model as frame_model  # calibrate_batch's frame-rate fit in two halves
from ._fit_frame import _fit as fit_frame_model  # (benchmarks time the solve alone)
from ._frame import (
    DEFAULT_SUBSTEPS,
    ReprojectionModel,
    frame_parts,
    initial_bearings,
    interpolate_rates,
    reference_frames,
    rotation_guess,
    rotations_from_rates,
    sampled_rotations,
)
from ._gyro_model import (
    GyroReprojectionModel,
    GyroStream,
    Linearization,
    gyro_stream,
    remove_translation,
    stream_from_tracks,
)
from ._lm import LM_CONVERGED, LM_DIVERGED, LM_MAX_STEPS, LM_UNSETTLED
from ._losses import LOSS_C, LOSSES, Cauchy, Huber, Linear, Loss, as_loss
from ._normal import arrow_solve, place_blocks
from ._result import BatchResult
from ._robust import DEFAULT_ROBUST_ROUNDS, RAYLEIGH_MEDIAN, REJECT_MEDIAN, consensus_start, masked_median

__all__ = [
    "DEFAULT_ROBUST_ROUNDS", "DEFAULT_SUBSTEPS", "LM_CONVERGED", "LM_DIVERGED", "LM_MAX_STEPS", "LM_UNSETTLED",
    "LOSSES", "LOSS_C", "RAYLEIGH_MEDIAN", "REJECT_MEDIAN", "SOLVERS", "STENCIL", "BatchResult", "Cauchy", "Eliminated",
    "GyroReprojectionModel", "GyroStream", "Huber", "Linear", "Linearization", "Loss", "ReprojectionModel", "apply_c", "apply_ct",
    "arrow_solve", "as_loss", "calibrate_batch", "cct", "consensus_start", "eliminate", "fit_frame_model", "frame_coupling",
    "frame_model", "frame_parts", "gauss_newton_covariance", "gyro_stream", "huu_inverse_trace", "initial_bearings", "interpolate_rates",
    "marginal_bound", "masked_median", "place_blocks", "rates_at", "reference_frames", "remove_translation",
    "rotation_guess", "rotations_from_rates", "sampled_rotations", "stream_from_tracks",
]
