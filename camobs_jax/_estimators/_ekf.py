r"""Beyond the paper: an extended Kalman filter on the un-differenced pixel motion.

The paper's observer (eqs 13-18) works on the differences y = p_i - p_1. Differencing
removes the common image translation, whose first-order term -f·ω carries most of
the information on fx and fy, and the principal point cannot be identified from the
differences at all (``shared/notes/paper.md``). This filter keeps every point's
absolute pixel position in its state and so loses nothing.

State x = (p_1, …, p_N, fx, fy, u0, v0[, b]) with p_i the current pixel of track i
(2 each, point-major), the intrinsics, and optionally a constant 3-axis gyro bias b.

- **Prediction** (continuous, ``vector_field``): for a rotating camera (v = 0 in
  eq 9) the image motion does not depend on depth,

  .. math:: \dot p_i = J_\omega(A, p_i)\,(\tilde\omega - b),

  with J_ω the rotational (last three) columns of eq 9's image Jacobian; with
  ω = (ωx, ωy, 0) this is eq 11. The intrinsics (and b) are constant. The
  covariance follows :math:`\dot P = F P + P F^T + G Q_\omega G^T` (+ the bias walk;
  the intrinsics' walk is added once per frame interval, below),
  F = ∂f/∂x and G = ∂f/∂ω (written out for the pinhole, ``jax.jacfwd`` through a lens), symmetrised.
- **Update** (discrete, ``update``, at each frame t_1..t_{T-1}): z = the observed
  pixels, H = [I 0] on the rows of observed, active tracks, R = diag(σ_p²) (one σ_p,
  or one per track and axis), :math:`P^+ = P - P H^T S^{-1} H P`, symmetrised,
  applied one track at a time (R is block diagonal, so this is the batch update,
  with a 2x2 inverse per track). Missing tracks skip their rows (zero gain).
- **Gate** (``gate_probability``, ``drop_after``): before the update, each observed,
  active track's innovation ν_i = z_i - p̂_i is tested against its own 2x2
  innovation covariance S_i = H_i P H_iᵀ + R_i (the prior P_ii block + σ_p² I):
  d_i² = ν_iᵀ S_i⁻¹ ν_i, χ² with 2 dof for a track that follows the static-scene
  model, so the test passes d_i² <= -2 ln(1 - p) (13.8 for p = 0.999). A track that
  fails is left out of this frame's update; one that fails ``drop_after`` tested
  frames in a row is dropped for good (never used again, still predicted). Why
  consecutive failures and not m of the last n: a track on a moving object or one
  that slipped is no longer followed by the filter once gated (its prediction moves
  with the camera, its pixels do not), so it fails every frame from then on, while
  a consistent track fails a frame with probability 1 - p independently, so k in a
  row has (1 - p)^k (1e-15 for p = 0.999, k = 5). A track that passes again between
  failures is consistent on those frames, and its failed frames are skipped anyway;
  one counter per track is all the state needs.
- **Tracks.** Every track has preallocated slots. A track not seen in the first
  frame is inactive (held still, no cross-covariance) until it first appears; it
  then joins with its measured pixel, variance σ_p² and zero cross-covariance (that
  frame is not also used as an update). A lost track stays active and keeps being
  predicted, so it needs no re-initialisation when it comes back.

Gyro noise. The measured rate is ω̃_k = ω(t_k) + n_k at the sample period h (the
frame period), n_k white with the per-sample std σ_g (``gyro_std``). The filter
integrates the interpolated samples; each sample enters the integrated rotation
angle with weight h (linear interpolation: h/2 on each side; the causal quadratic:
h(5 + 8 - 1)/12), so the angle error after time t has variance σ_g² h t. Continuous
white noise of power spectral density q gives q t, hence

.. math:: Q_\omega = \sigma_g^2\, h\; I \quad [\mathrm{rad^2/s}],

a density σ_g √h rad/√s. (On one interval alone the white model overstates the
increment's variance, h²σ_g² against h²σ_g²/2 for linear interpolation, and it
ignores the correlation of neighbouring intervals; over the many frames that
calibration averages, the two agree. Tested: the predicted covariance against a
Monte Carlo spread, and the filter's RMSE against a Fisher bound with gyro noise.)
The z axis gets this noise only when the measurements carry ωz; with (ωx, ωy) alone
the camera is taken as pan-tilt (ωz = 0 exactly, eq 10).

Relinearisation (``relinearise_at`` t_r > 0; 1 s in ``[observer] kind = "ekf"``).
For a static parameter the filter's estimate at t_r is also its smoothed estimate
for every earlier time. Early in a run the intrinsics are poorly determined (the
paper's motion starts at rest), their estimate wanders by tens of px, and the
Jacobians of the prediction are taken at those points; the information gathered
then is summarised with the wrong Jacobians and never revisited. On the paper scene
(200 runs, σ = 0.316 px) this cost 13 % over batch ML on the same data at 2 s in
fx, and the same with the run started at the true intrinsics (so it is not the
guess). The drivers therefore run the filter twice (``_solve.solve_observer``): the
second pass linearises the prediction at every time t < t_r (t_r: the frame nearest
``relinearise_at``; the last RK4 stage of the interval ending there, at t_r itself,
is already the plain one) about the first pass's intrinsics at t_r, k_r: it
propagates the mean by f(p̂, k_r) + ∂f/∂k|_{k_r} (k̂ - k_r) and takes F, G at
(p̂, k_r), with p̂ the second pass's own estimate; from t_r on it is the plain EKF.
In the spirit of one Gauss-Newton step of the iterated extended Kalman smoother
(Bell 1994), for the intrinsics only (the pixels are well known from the start):
a second step changed nothing measurable. With ``intrinsics_walk`` > 0 the
intrinsics are not constant, and k_r is then only an approximate smoothed value
for earlier times. The estimates before t_r are the first pass's, so every
reported value uses only data up to its own time; from t_r on every output
(including ``dropped``, whose gate decisions the second pass makes afresh) is the
second pass's.

Lens (``lens``, ``distortion``; default the paper's pinhole). With a camera model of
:mod:`camobs_jax._camera` with *fixed* coefficients the pixel of a fixed direction
moves as d/dt project(R(t)ᵀ m) (``camera_pixel_velocity``): the ray m = unproject(p)
turns by ṁ = m × (ω̃ - b) and ṗ = J_project(m) ṁ, which is eq 11 for the pinhole
(tested to 1e-12). The walk's B below is the same for every model, since each maps
its distorted normalised coordinates to pixels by p = K x_d.

Random walks: ``intrinsics_walk`` (px/√s; e.g. for the eq 29 ramp of 6 px/s) and
``bias_walk`` (rad/s/√s). The bias walk adds diag(walk²) to Ṗ on its rows. The
intrinsics' walk moves the pixels with the intrinsics, since a point's pixel is
p_i = K m_i with its normalised coordinates m_i fixed by the rotation alone: its
noise is B diag(walk²) Bᵀ with B = [∂p_i/∂k; I_4; 0], ∂p_x/∂(fx, fy, u0, v0) = (x, 0, 1, 0)
and ∂p_y/∂(…) = (0, y, 0, 1), x = (p_x - u0)/fx, y = (p_y - v0)/fy, added once per frame
interval, h B diag(walk²) Bᵀ (h = ``sample_period``) at the predicted mean before the
frame's update, rather than to Ṗ at every RK4 stage (the same to O(h²) of the interval's
walk; experiment 3's cells moved by < 2e-5 of themselves).
"""

import dataclasses
from typing import Any, ClassVar, no_type_check

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from .. import _paper
from .._camera import DISTORTION_MODELS, CameraModel, Pinhole, theta_from_intrinsics
from .._errors import CamobsInputError
from .._options import fail, key_like, keys_of, option, param, require, table
from ._base import INTERPOLATIONS, AbstractEstimator, EstimatorOptions, count_gate_failures, drop_after_field

DEFAULT_PIXEL_STD = float(np.sqrt(_paper.EXP1_VARIANCE))   # 0.316 px, experiment 1's noise
DEFAULT_INTRINSICS_PRIOR_STD = (200.0, 200.0, 50.0, 50.0)
DEFAULT_BIAS_PRIOR_STD = 0.01   # rad/s, each axis
DEFAULT_SAMPLE_PERIOD = 1.0 / 30.0
# The innovation gate: χ²(2) probability of a consistent track passing (drop_after: _base).
DEFAULT_GATE_PROBABILITY = 0.999
# [observer] kind = "ekf": relinearise the first second (module docstring).
DEFAULT_RELINEARISE_AT = 1.0
# The innovation consistency check (PixelEKF.explains): each test's d² capped at the
# χ²(2) 0.999 quantile (so a track that slipped, until dropped, weighs as a bounded
# outlier), their mean against its value for a filter told the right noise,
# 2 (1 - e^{-cap/2}). The filter's noise model does not explain the tracks when the
# mean is above NIS_LIMIT times that and above it by NIS_SIGNIFICANCE standard errors
# (a capped χ²₂ has std <= 2). Measured on the paper's motion, 5 seeds: told the right
# σ_p 0.92-1.00, σ_p 1.58x too small 2.25-2.46, 3.16x too small 4.98-5.71.
NIS_CAP = float(-2.0 * np.log1p(-DEFAULT_GATE_PROBABILITY))   # chi2_2dof_threshold(0.999), without JAX at import
NIS_EXPECTED = float(2.0 * (1.0 - np.exp(-NIS_CAP / 2)))
NIS_LIMIT = 1.5
NIS_SIGNIFICANCE = 5.0


def _f64(x):
    return jnp.asarray(x, dtype=float)


def chi2_2dof_threshold(probability: Float[ArrayLike, "*B"]) -> Float[Array, "*B"]:
    """The χ² quantile with 2 degrees of freedom, -2 ln(1 - p) (its CDF is
    1 - exp(-x/2)); p = 0 means no gate (an infinite threshold)."""
    p = jnp.asarray(probability, float)
    safe = jnp.where(p > 0, p, 0.5)
    return jnp.where(p > 0, -2.0 * jnp.log1p(-safe), jnp.inf)


def omega3(omega: Float[Array, " W"]) -> Float[Array, "3"]:
    """(ωx, ωy) padded with ωz = 0, or (ωx, ωy, ωz) as given."""
    if omega.shape[-1] == 2:
        return jnp.concatenate([omega, jnp.zeros_like(omega[..., :1])], axis=-1)
    if omega.shape[-1] != 3:
        raise CamobsInputError(f"omega needs 2 or 3 components, got shape {omega.shape}")
    return omega


def rotational_pixel_velocity(
    k: Float[Array, "4"], p: Float[Array, "2"], omega: Float[Array, "3"]
) -> Float[Array, "2"]:
    """ṗ = J_ω(A, p) ω: the rotational (last three) columns of eq 9's image Jacobian,
    v = 0, so depth drops out; eq 11 when ωz = 0. In normalised coordinates
    x = (px - u0)/fx, y = (py - v0)/fy:

        ṗx = fx (x y ωx - (1 + x²) ωy + y ωz),   ṗy = fy ((1 + y²) ωx - x y ωy - x ωz).

    (Written out rather than sliced from ``image_jacobian``: its forward-mode
    Jacobian then compiles to a third of the kernels on CPU; equal to eq 9, tested.)"""
    fx, fy, u0, v0 = k[0], k[1], k[2], k[3]
    x, y = (p[0] - u0) / fx, (p[1] - v0) / fy
    return jnp.stack([fx * (x * y * omega[0] - (1 + x * x) * omega[1] + y * omega[2]),
                      fy * ((1 + y * y) * omega[0] - x * y * omega[1] - x * omega[2])])


def rotational_pixel_jacobians(
    k: Float[Array, "4"], p: Float[Array, "2"], omega: Float[Array, "3"]
) -> tuple[Float[Array, "2"], Float[Array, "2 2"], Float[Array, "2 4"], Float[Array, "2 3"]]:
    """:func:`rotational_pixel_velocity` ṗ with its Jacobians ∂ṗ/∂p, ∂ṗ/∂(fx, fy, u0, v0)
    and ∂ṗ/∂ω, written out (with d = p - (u0, v0): ∂ṗ/∂(u0, v0) = -∂ṗ/∂p, and ∂ṗ/∂ω
    is eq 9's rotational columns). Equal to ``jax.jacfwd`` of it (tested to 1e-12);
    under vmap over runs the forward-mode Jacobian of the 9-vector compiled to a
    tensor laid out tangent-first, read with a transpose by every product of F P,
    and the filter's prediction ran 1.6x slower with it."""
    fx, fy, u0, v0 = k[0], k[1], k[2], k[3]
    wx, wy, wz = omega[0], omega[1], omega[2]
    dx, dy = p[0] - u0, p[1] - v0
    x, y = dx / fx, dy / fy
    rate = jnp.stack([fx * (x * y * wx - (1 + x * x) * wy + y * wz), fy * ((1 + y * y) * wx - x * y * wy - x * wz)])
    jp = jnp.stack([jnp.stack([y * wx - 2 * x * wy, x * wx * fx / fy + wz * fx / fy]),
                    jnp.stack([-y * wy * fy / fx - wz * fy / fx, 2 * y * wx - x * wy])])
    d_fx = jnp.stack([-(1 - x * x) * wy + y * wz, x * y * wy * fy / fx + x * wz * fy / fx])
    d_fy = jnp.stack([-x * y * wx * fx / fy - y * wz * fx / fy, (1 - y * y) * wx - x * wz])
    jk = jnp.stack([d_fx, d_fy, -jp[:, 0], -jp[:, 1]], axis=1)
    jw = jnp.stack([jnp.stack([fx * x * y, -fx * (1 + x * x), fx * y]),
                    jnp.stack([fy * (1 + y * y), -fy * x * y, -fy * x])])
    return rate, jp, jk, jw


def camera_pixel_velocity(
    camera: CameraModel, p: Float[Array, "2"], omega: Float[Array, "3"]
) -> Float[Array, "2"]:
    r"""ṗ = d/dt project(R(t)ᵀ m) for a pixel p of a fixed direction seen by a camera
    turning at ω (camera frame): the ray m = unproject(p) moves by ṁ = -ω × m = m × ω
    (eq 9's rotation, v = 0), and ṗ = J_project(m) ṁ (one ``jax.jvp``). For
    :class:`Pinhole` this is :func:`rotational_pixel_velocity` (eq 11; tested to 1e-12).

    Differentiable in p, ``camera.k`` and ω without differentiating the iterative
    ``unproject``: it is taken as a constant m₀ (on the chart z = 1: rays in front of
    the camera), then one Newton step m = m₀ + (δ, 0), δ = (∂p/∂(x, y))⁻¹ (p - project(m₀)),
    whose value is m₀ (the residual is the unprojection's, ~1e-12 px) and whose first
    derivatives are the implicit function's, exactly."""
    m0 = jax.lax.stop_gradient(camera.unproject(p))
    xy0 = m0[:2] / m0[2]

    def pixel(xy):
        return camera.project(jnp.concatenate([xy, jnp.ones(1, xy.dtype)]))

    res, j = p - pixel(xy0), jax.jacfwd(pixel)(xy0)
    det = j[0, 0] * j[1, 1] - j[0, 1] * j[1, 0]
    xy = xy0 + jnp.stack([j[1, 1] * res[0] - j[0, 1] * res[1], j[0, 0] * res[1] - j[1, 0] * res[0]]) / det
    m = jnp.concatenate([xy, jnp.ones(1, xy.dtype)])
    return jax.jvp(camera.project, (m,), (jnp.cross(m, omega),))[1]


def _optional_f64(x):
    return None if x is None else _f64(x)


def _shown(x):
    return f"shape {x.shape}" if isinstance(x, jax.core.Tracer) else np.asarray(x).tolist()


class EKFState(eqx.Module):
    """``mean`` (2N+4[+3],): pixels (point-major), fx, fy, u0, v0[, bias];
    ``cov`` its covariance; ``active`` (N,) 1.0 once a track has joined; ``fails``
    (N,) the track's consecutive failed gate tests; ``dropped`` (N,) 1.0 once it has
    been dropped (floats so that they integrate like the rest, with rate 0); ``nis``
    (2,) the sum of every gate test's d², capped at ``NIS_CAP``, and the number of
    tests (:meth:`PixelEKF.explains`)."""

    mean: Float[Array, " M"]
    cov: Float[Array, "M M"]
    active: Float[Array, " N"]
    fails: Float[Array, " N"]
    dropped: Float[Array, " N"]
    nis: Float[Array, " 2"]


class PixelEKF(AbstractEstimator):
    """Continuous-discrete EKF on eq 11 (eq 9 with v = 0); see the module docstring.

    - ``pixel_std`` σ_p (px): white measurement noise on every observed coordinate,
      or (N, 2): one σ per track and axis (e.g. experiment 1, whose noise is on x of
      points 1, 3 and y of points 2, 4 only).
    - ``start_offset`` (px): the known error of the starting pixels (a start with an
      output error, ``[observer] start_offset``); their prior variance is
      σ_p² + offset² (else the gate rejects every track at the first frames).
    - ``gyro_std`` σ_g (rad/s): std of each gyro sample; 0 = exact gyro. Converted to
      the density Q_ω = σ_g² ``sample_period`` (rad²/s).
    - ``sample_period`` h (s): the gyro sample period (the frame period, 1/30 s).
    - ``intrinsics_prior_std`` (px): prior std of (fx, fy, u0, v0) around the guess.
    - ``intrinsics_walk`` (px/√s): random walk on (fx, fy, u0, v0); 0 = constant.
    - ``estimate_bias``: add a constant 3-axis gyro bias b to the state (prior 0 with
      std ``bias_prior_std`` rad/s, random walk ``bias_walk`` rad/s/√s).
    - ``gate_probability`` p in [0, 1): the per-track innovation gate passes
      d² = νᵀ S⁻¹ ν <= χ²₂(p) = -2 ln(1 - p); 0 = no gate.
    - ``drop_after``: a track that fails this many tested frames in a row is dropped
      for good; 0 = never drop (failed frames are still skipped).
    - ``lens`` (static, a :class:`CameraModel` subclass; default :class:`Pinhole`, the
      paper's eq 11) and its fixed coefficients ``distortion`` (D,) (default zeros):
      the prediction is :func:`camera_pixel_velocity` through this lens, with the
      state's intrinsics.
    - ``relinearise_at`` t_r (s, static): run twice, the second pass linearised up to
      t_r about the first pass's intrinsics at t_r (module docstring); 0 = one pass,
      the plain EKF (the default here; ``[observer] kind = "ekf"`` uses 1 s).

    Every option is an array (vmappable, differentiable), declared once with its bounds
    (``param``; ``EKFOptions`` takes its keys from here). ``valid`` checks them: a
    concrete value out of bounds is an error at construction, a traced one makes the
    drivers' result ``RESULTS.invalid_input``.

    Drivers: run it with ``interpolation="quadratic"`` (linear interpolation of the
    gyro biases fx by about fx·b²h²/12 = 0.17 px on the paper's motion, see
    ``_scan_driver.quadratic_weights``). Its ODE is smooth, so ``substeps=1`` is enough:
    on the paper scene 10 substeps moved the estimates by < 2e-5 of their std
    (measured), at a tenth of the cost."""

    # The options, each declared once (bounds, unit and doc as metadata: ``param``); the
    # ``[observer] kind = "ekf"`` table takes its keys from here (``EKFOptions``).
    pixel_std: Float[Array, ""] | Float[Array, "N 2"] = param(
        DEFAULT_PIXEL_STD, shape=((), ("N", 2)), lo=0, lo_open=True, unit="px",
        doc="measurement noise σ_p per pixel coordinate (default: experiment 1's)")
    gyro_std: Float[Array, ""] = param(0.0, lo=0, unit="rad/s", doc="gyro noise σ_g per sample (0: exact gyro)")
    start_offset: Float[Array, ""] = param(0.0, lo=0, unit="px", key=False,
                                           doc="the known error of the starting pixels")
    sample_period: Float[Array, ""] = param(DEFAULT_SAMPLE_PERIOD, lo=0, lo_open=True, unit="s", key=False,
                                            doc="the gyro sample period h")
    intrinsics_prior_std: Float[Array, "4"] = param(DEFAULT_INTRINSICS_PRIOR_STD, shape=(4,), lo=0, lo_open=True,
                                                    unit="px", doc="prior std of (fx, fy, u0, v0) around `initial`")
    intrinsics_walk: Float[Array, "4"] = param((0.0, 0.0, 0.0, 0.0), shape=(4,), lo=0, unit="px/√s",
                                               doc="random walk on (fx, fy, u0, v0) (e.g. for the eq 29 ramp)")
    estimate_bias: bool = param(False, static=True, doc="add a constant 3-axis gyro bias to the state")
    bias_prior_std: Float[Array, ""] | Float[Array, "3"] = param(
        DEFAULT_BIAS_PRIOR_STD, shape=((), (3,)), lo=0, lo_open=True, unit="rad/s",
        doc="prior std of each bias axis (with estimate_bias)")
    bias_walk: Float[Array, ""] | Float[Array, "3"] = param(0.0, shape=((), (3,)), lo=0, unit="rad/s/√s",
                                                            doc="random walk on the bias (with estimate_bias)")
    gate_probability: Float[Array, ""] = param(
        DEFAULT_GATE_PROBABILITY, lo=0, hi=1, hi_open=True, why="0: no gate",
        doc="per-track innovation gate: a track passes when its Mahalanobis d² <= the χ²(2 dof) quantile of this "
            "probability (0: no gate)")
    drop_after: int = drop_after_field("drop a track for good after this many failed gate tests in a row (0: never)")
    # Whether the gyro measures ωz (it then gets Q_ω noise too); None: it does when
    # the rates given to ``vector_field`` have 3 components.
    measures_omega_z: bool | None = eqx.field(static=True, default=None)
    # Two passes, the second linearised about the first's intrinsics at this time (s
    # after the first frame; 0: one pass, the plain EKF). See the module docstring.
    relinearise_at: float = param(0.0, static=True, lo=0, unit="s", why="0: one pass",
                                  key=dict(default=DEFAULT_RELINEARISE_AT),
                                  doc="run twice; the second pass linearises the prediction up to this time about "
                                      "the first pass's intrinsics then (0: one pass)")
    # Set by the drivers for the second pass: the intrinsics that the prediction is
    # linearised about, up to time ``reference_until`` (-inf: never).
    # (A finite placeholder, not NaN: JAX_DEBUG_NANS must stay usable; -inf switches it off.)
    reference_intrinsics: Float[Array, "4"] = eqx.field(converter=_f64, default=(0.0,) * 4)
    reference_until: Float[Array, ""] = eqx.field(converter=_f64, default=-np.inf)
    # Whether the update adds the intrinsics' walk (an M x M sum, ``_walk_noise``):
    # set at construction, False where the walk is concrete and zero, True where it is
    # traced (a sweep axis, a gradient). Not an option; ``valid`` flags a stale False.
    walk_term: bool = eqx.field(static=True, default=True, repr=False)
    # Likewise for the gyro noise's G Q_ω Gᵀ (False where ``gyro_std`` is concrete and zero).
    gyro_term: bool = eqx.field(static=True, default=True, repr=False)
    lens: Any = eqx.field(static=True, default=Pinhole)   # a CameraModel subclass (checked: a clear error)
    distortion: Float[Array, " D"] | None = eqx.field(converter=_optional_f64, default=None)

    has_update: ClassVar[bool] = True
    joins_late_tracks: ClassVar[bool] = True

    def __post_init__(self):
        # before the converter: any array-like; a tracer (TypeError) is decided at run time,
        # so its term stays
        try:
            self.walk_term = bool(np.any(np.asarray(self.intrinsics_walk, float) != 0))
        except TypeError:
            pass
        try:
            self.gyro_term = bool(np.any(np.asarray(self.gyro_std, float) != 0))
        except TypeError:
            pass

    def __check_init__(self):
        if not (isinstance(self.lens, type) and issubclass(self.lens, CameraModel)):
            names = ", ".join(c.__name__ for c in DISTORTION_MODELS.values())
            raise CamobsInputError(f"PixelEKF lens must be a camera model class ({names}), got {self.lens!r}")
        self.valid()   # concrete values are checked here (any leading batch shape), traced ones in the drivers

    @property
    def coefficients(self) -> Float[Array, " D"]:
        """The lens's fixed distortion coefficients (zeros where not given)."""
        return jnp.zeros(self.lens.n_distortion()) if self.distortion is None else self.distortion

    # -- validation: the declared bounds (``AbstractEstimator.valid``) and these ----

    def requirements(self):
        lens = True
        if self.distortion is not None:
            n_d, d = self.lens.n_distortion(), self.distortion
            lens = require(d.shape[-1:] == (n_d,) and jnp.all(jnp.isfinite(d)),
                           lambda: f"PixelEKF distortion must be the {n_d} finite coefficients of the "
                                   f"{self.lens.__name__} lens ({', '.join(self.lens.coefficient_names) or 'none'}), "
                                   f"got {_shown(d)}")
        # a walk put in by tree_at past ``__post_init__`` (not an input error: a flag)
        walk = jnp.asarray(self.walk_term) | jnp.all(self.intrinsics_walk == 0)
        gyro = jnp.asarray(self.gyro_term) | jnp.all(self.gyro_std == 0)
        return lens & walk & gyro

    def check(self, n_points: int) -> None:
        super().check(n_points)
        if n_points < 1:
            raise CamobsInputError(f"PixelEKF needs at least one track, got {n_points}")

    # -- state layout ------------------------------------------------------------

    @property
    def _n_extra(self) -> int:
        return 7 if self.estimate_bias else 4

    def _pixel_var(self, n: int) -> Float[Array, "N 2"]:
        """σ_p² per track and axis."""
        return jnp.broadcast_to(self.pixel_std**2, (n, 2))

    @staticmethod
    def n_tracks(state: EKFState) -> int:
        return state.active.shape[-1]

    def pixels(self, state: EKFState) -> Float[Array, "N 2"]:
        n = self.n_tracks(state)
        return state.mean[: 2 * n].reshape(n, 2)

    def intrinsics(self, state: EKFState) -> Float[Array, "4"]:
        n = self.n_tracks(state)
        return state.mean[2 * n : 2 * n + 4]

    def bias(self, state: EKFState) -> Float[Array, "3"]:
        """The gyro bias estimate (zeros without ``estimate_bias``)."""
        n = self.n_tracks(state)
        return state.mean[2 * n + 4 : 2 * n + 7] if self.estimate_bias else jnp.zeros(3, state.mean.dtype)

    # -- the estimator interface -------------------------------------------------

    def init(self, pixels0, mask0, intrinsics0) -> EKFState:
        """First frame's observed pixels with variance σ_p² (+ start_offset²), the guess with the
        prior std, b = 0; unobserved tracks wait inactive at the guessed principal point."""
        intrinsics0 = jnp.asarray(intrinsics0, float)
        n = pixels0.shape[0]
        pix = jnp.where(mask0[:, None], pixels0, intrinsics0[None, 2:4]).reshape(-1)
        var0 = self._pixel_var(n) + self.start_offset**2
        parts, var = [pix, intrinsics0], [var0.reshape(-1), self.intrinsics_prior_std**2]
        if self.estimate_bias:
            parts.append(jnp.zeros(3, pix.dtype))
            var.append(jnp.broadcast_to(self.bias_prior_std**2, (3,)))
        zeros = jnp.zeros(n, pix.dtype)
        return EKFState(jnp.concatenate(parts), jnp.diag(jnp.concatenate(var)), mask0.astype(pix.dtype), zeros, zeros,
                        jnp.zeros(2, pix.dtype))

    def _point_jacobians(self, t, mean, omega, n):
        """Per track: ṗ_i = f(p_i, k, ω̃ - b) and its Jacobians
        ∂f/∂p_i (N, 2, 2), ∂f/∂k (N, 2, 4), ∂f/∂ω (N, 2, 3). F = ∂f/∂x is block
        structured: [[blockdiag(∂f/∂p_i), ∂f/∂k, -∂f/∂ω], [0, 0, 0]], G = [∂f/∂ω; 0].
        Before ``reference_until`` all of them are taken at k_r =
        ``reference_intrinsics`` and f is its first-order expansion about k_r (the
        relinearised pass); otherwise k_r = k̂ and the expansion term is exactly 0.

        (The pinhole's by :func:`rotational_pixel_jacobians`; a lens's by one jacfwd in the
        stacked 9-vector (p_i, k, ω): on CPU that compiles to far fewer kernels than
        ``jacfwd(..., argnums=(0, 1, 2))``, and runs ~10x faster.)"""
        pix = mean[: 2 * n].reshape(n, 2)
        k = mean[2 * n : 2 * n + 4]
        w = omega - mean[2 * n + 4 : 2 * n + 7] if self.estimate_bias else omega
        k_lin = jnp.where(t < self.reference_until, self.reference_intrinsics, k)

        if self.lens is Pinhole:   # the paper's eq 11 and its Jacobians written out (the fast default)
            rates, jp, jk, jw = jax.vmap(rotational_pixel_jacobians, (None, 0, None))(k_lin, pix, w)
        else:
            def one(z):
                return camera_pixel_velocity(self.lens(z[2:6], self.coefficients), z[:2], z[6:9])

            z = jnp.concatenate([pix, jnp.broadcast_to(k_lin, (n, 4)), jnp.broadcast_to(w, (n, 3))], axis=1)
            jac = jax.vmap(jax.jacfwd(one))(z)                   # (N, 2, 9)
            rates, jp, jk, jw = jax.vmap(one)(z), jac[..., :2], jac[..., 2:6], jac[..., 6:9]
        dk = k - k_lin
        return rates + sum(jk[..., c] * dk[c] for c in range(4)), jp, jk, jw

    # -- the two-pass drivers' protocol (``_solve.solve_observer``) ------------------

    def relinearise_time(self) -> float:
        return self.relinearise_at

    def with_reference(self, intrinsics: Float[ArrayLike, "4"], until: Float[ArrayLike, ""]) -> "PixelEKF":
        """This filter, linearising its prediction about ``intrinsics`` up to time ``until``."""
        return eqx.tree_at(lambda e: (e.reference_intrinsics, e.reference_until), self,
                           (jnp.asarray(intrinsics, float), jnp.asarray(until, float)))

    def _process_noise(self, n_axes: int, dtype) -> tuple[Float[Array, "3"], Float[Array, " C"]]:
        """Diagonal Q_ω (rad²/s; z only if the gyro measures it) and the random-walk
        densities of the constant rows (intrinsics[, bias]; Ṗ takes the bias's only, the
        intrinsics' walk is added once per frame interval, ``_walk_noise``)."""
        q = self.gyro_std**2 * self.sample_period
        q_omega = q * jnp.array([1.0, 1.0, 1.0 if n_axes == 3 else 0.0], dtype)
        rw = [self.intrinsics_walk**2]
        if self.estimate_bias:
            rw.append(jnp.broadcast_to(self.bias_walk**2, (3,)))
        return q_omega, jnp.concatenate(rw)

    def vector_field(self, t, state: EKFState, pixels, omega, mask) -> EKFState:
        """Mean by eq 9 (v = 0) driven by ω̃ - b; Ṗ = FP + PFᵀ + G Q_ω Gᵀ (+ the bias walk).
        Inactive tracks are held (zero rows of f, F, G). ``pixels``/``mask`` unused.
        F P is formed from F's blocks (O(N·M) work instead of a dense O(M³) product)."""
        n = pixels.shape[0]
        m = state.mean.shape[0]
        w = omega3(omega)
        rates, jp, jk, jw = self._point_jacobians(t, state.mean, w, n)
        act = state.active[:, None, None]
        rates, jp, jk, jw = rates * act[..., 0], jp * act, jk * act, jw * act
        jc = jnp.concatenate([jk, -jw], axis=-1) if self.estimate_bias else jk   # ∂f/∂(k[, b])
        p = state.cov
        # F P and G Q Gᵀ as explicit sums of outer products (no dot, no reduction):
        # XLA fuses them into a few loops, where each small dot would be a call.
        pp = p[: 2 * n].reshape(n, 2, m)
        fp_top = jp[..., 0:1] * pp[:, None, 0] + jp[..., 1:2] * pp[:, None, 1]        # (N, 2, M)
        for c in range(jc.shape[-1]):
            fp_top = fp_top + jc[..., c : c + 1] * p[2 * n + c][None, None, :]
        fp = jnp.concatenate([fp_top.reshape(2 * n, m), jnp.zeros((m - 2 * n, m), p.dtype)])
        axes = omega.shape[-1] if self.measures_omega_z is None else (3 if self.measures_omega_z else 2)
        q_omega, q_rw = self._process_noise(axes, p.dtype)
        noise = jnp.zeros((m, m), p.dtype)
        if self.gyro_term:
            g = jw.reshape(2 * n, 3)
            gqg = sum(q_omega[a] * g[:, a : a + 1] * g[None, :, a] for a in range(3))   # G Q_ω Gᵀ
            noise = jnp.pad(gqg, ((0, m - 2 * n), (0, m - 2 * n)))
        if self.estimate_bias:   # the bias walk, on the bias rows
            noise = noise + jnp.diag(jnp.concatenate([jnp.zeros(2 * n + 4, p.dtype), q_rw[4:]]))
        # P Fᵀ is taken as (F P)ᵀ, so Ṗ is symmetric to the last bit (x + y = y + x,
        # and G Q Gᵀ is formed symmetrically): this is the symmetrisation.
        dcov = fp + fp.T + noise
        dmean = jnp.concatenate([rates.reshape(-1), jnp.zeros(m - 2 * n, p.dtype)])
        zeros = jnp.zeros_like(state.active)
        return EKFState(dmean, dcov, zeros, zeros, zeros, jnp.zeros_like(state.nis))

    def _walk_noise(self, state: EKFState) -> Float[Array, "M M"]:
        """P + h B diag(q_k) Bᵀ: the intrinsics' walk over one frame interval h
        (``sample_period``), added once, before the frame's update. The walk moves the
        pixels with the intrinsics (p_i = K m_i at fixed normalised m_i): B = [∂p_i/∂k;
        I_4; 0] at the predicted mean. (On the k rows alone the pixels would not follow,
        and the gate would drop every track on a ramp.) Once per interval, not in Ṗ at
        every RK4 stage: the terms it leaves out are O(h²) of the interval's walk, and on
        experiment 3's cells (200 runs, paper and random scenes) no RMSE, std or median
        error moved by more than 2e-5 of itself, at a fifth of the filter's cost with a walk."""
        n = self.n_tracks(state)
        p = state.cov
        m = p.shape[0]
        q = self.intrinsics_walk**2 * self.sample_period

        def walk(cov):
            pix, k = state.mean[: 2 * n].reshape(n, 2), state.mean[2 * n : 2 * n + 4]
            one, zero = jnp.ones(n, p.dtype), jnp.zeros(n, p.dtype)
            xn, yn = (pix[:, 0] - k[2]) / k[0], (pix[:, 1] - k[3]) / k[1]
            bp = jnp.stack([jnp.stack([xn, zero, one, zero], -1), jnp.stack([zero, yn, zero, one], -1)], 1)
            bp = bp * state.active[:, None, None]
            b = jnp.concatenate([bp.reshape(2 * n, 4), jnp.eye(4, dtype=p.dtype), jnp.zeros((m - 2 * n - 4, 4), p.dtype)])
            return cov + sum(q[c] * b[:, c : c + 1] * b[None, :, c] for c in range(4))

        # A traced walk (a sweep axis, a gradient) that is zero at run time skips the term
        # too (a real branch where its value is not batched under vmap; a select where it is).
        return jax.lax.cond(jnp.any(q != 0), walk, lambda x: x, p)

    def gate(self, state: EKFState, pixels: Float[Array, "N 2"], mask) -> tuple:
        """Each track's squared Mahalanobis distance d² = νᵀ S⁻¹ ν of its innovation
        ν = z - p̂ under S = P_ii + σ_p² I (the 2x2 prior block: the batch update's
        S_i = H_i P H_iᵀ + R_i), and whether it was tested (observed, active, not
        dropped) and passed (d² <= χ²₂(``gate_probability``))."""
        n = pixels.shape[0]
        nu = jnp.where(mask[:, None], pixels, 0.0) - jnp.where(mask[:, None], self.pixels(state), 0.0)
        idx = 2 * jnp.arange(n)
        r = self._pixel_var(n)
        s00, s11, s01 = state.cov[idx, idx] + r[:, 0], state.cov[idx + 1, idx + 1] + r[:, 1], state.cov[idx, idx + 1]
        # the 2x2 inverse written out: S is positive definite (P is PSD, R > 0)
        d2 = (s11 * nu[:, 0] ** 2 - 2 * s01 * nu[:, 0] * nu[:, 1] + s00 * nu[:, 1] ** 2) / (s00 * s11 - s01 * s01)
        tested = mask & (state.active > 0.5) & (state.dropped < 0.5)
        return d2, tested, d2 <= chi2_2dof_threshold(self.gate_probability)

    def update(self, t, state: EKFState, pixels, mask) -> EKFState:
        """Gate, then the Kalman update on the observed active tracks that pass it;
        tracks seen for the first time join (measured pixel, variance σ_p², no
        cross-covariance).

        R is diagonal, so the update is done one track at a time (exactly the batch
        update in exact arithmetic): for track i's rows ab of H = [I 0],
        C = P[:, ab], S = P[ab, ab] + R_i (2x2, inverted in closed form),
        x += C S⁻¹ (z_ab - x_ab), P -= C S⁻¹ Cᵀ (a rank-2 correction, the Schur
        complement: positive semi-definite), then P is symmetrised; a missing, gated
        or dropped track is skipped by a zero gain. (The Joseph form, one coordinate
        at a time, gave the same values to rounding at three times the passes over P:
        at batch 1024 the update was the larger half of the filter's time.) The gate
        is decided on the prior P for every track at once, so the order of the tracks
        does not matter."""
        n = pixels.shape[0]
        if self.walk_term:   # exactly zero without a walk
            state = eqx.tree_at(lambda s: s.cov, state, self._walk_noise(state))
        active = state.active > 0.5
        pix_hat = state.mean[: 2 * n].reshape(n, 2)
        z = jnp.where(mask[:, None], pixels, pix_hat).reshape(-1)   # NaN-safe where missing
        d2, tested, passed = self.gate(state, pixels, mask)
        capped = jnp.where(tested, jnp.minimum(d2, NIS_CAP), 0.0)
        nis = state.nis + jnp.stack([jnp.sum(capped), jnp.sum(tested.astype(capped.dtype))])
        fails, dropped = count_gate_failures(tested, passed, state.fails, state.dropped > 0.5, self.drop_after)
        r_rows = self._pixel_var(n).reshape(-1)
        use_track = (tested & passed).astype(state.cov.dtype)

        mean, cov = state.mean, state.cov
        for i in range(n):
            # rows a = 2i, b = 2i + 1: S = P[ab, ab] + R, K = P[:, ab] S⁻¹ (2x2 inverse written out)
            a, b = 2 * i, 2 * i + 1
            ca, cb = cov[:, a], cov[:, b]
            saa, sbb, sab = ca[a] + r_rows[a], cb[b] + r_rows[b], 0.5 * (ca[b] + cb[a])
            g = use_track[i] / (saa * sbb - sab * sab)
            ka = (ca * sbb - cb * sab) * g
            kb = (cb * saa - ca * sab) * g
            mean = mean + ka * (z[a] - mean[a]) + kb * (z[b] - mean[b])
            cov = cov - ka[:, None] * ca[None, :] - kb[:, None] * cb[None, :]
        cov = 0.5 * (cov + cov.T)
        # late tracks join
        m = mean.shape[0]
        new = jnp.concatenate([jnp.repeat(mask & ~active, 2), jnp.zeros(m - 2 * n, bool)])
        mean = jnp.where(new, jnp.concatenate([z, mean[2 * n :]]), mean)
        r_all = jnp.concatenate([r_rows, jnp.zeros(m - 2 * n, r_rows.dtype)])
        cov = jnp.where(new[:, None] | new[None, :], 0.0, cov) + jnp.diag(jnp.where(new, r_all, 0.0))
        dt = state.active.dtype
        return EKFState(mean, cov, (active | mask).astype(dt), fails, dropped.astype(dt), nis)

    def explains(self, state: EKFState) -> Bool[Array, ""]:
        """Whether the filter's noise model explains the tracks it was given: the mean of
        the gate tests' d² = νᵀ S⁻¹ ν (each capped at ``NIS_CAP``) is at most ``NIS_LIMIT``
        times its value for a consistent filter (χ²₂ capped: 2 (1 - e^{-cap/2})), or
        not significantly above it (``NIS_SIGNIFICANCE`` standard errors). A filter told
        a σ_p 1.6x too small or less fails it; its std is then no promise, and the
        result is ``model_mismatch``."""
        n = jnp.maximum(state.nis[1], 1.0)
        excess = state.nis[0] / n - NIS_EXPECTED
        return (excess <= (NIS_LIMIT - 1.0) * NIS_EXPECTED) | (excess <= NIS_SIGNIFICANCE * 2.0 / jnp.sqrt(n))

    def dropped_tracks(self, state: EKFState) -> Bool[Array, " N"]:
        return state.dropped > 0.5

    def intrinsics_std(self, state: EKFState) -> Float[Array, "4"]:
        n = self.n_tracks(state)
        return jnp.sqrt(jnp.diagonal(state.cov)[2 * n : 2 * n + 4])

    def paper_state(self, state: EKFState) -> Float[Array, " D"]:
        """X̂ of eq 13 (D = 2N + 4): ŷ = p̂_i - p̂_1 (i = 2..N) and θ̂ of the intrinsics."""
        pix = self.pixels(state)
        return jnp.concatenate([(pix[1:] - pix[:1]).reshape(-1), theta_from_intrinsics(self.intrinsics(state))])


def ekf_state_dim(n_points: int, estimate_bias: bool = False) -> int:
    """Length of :class:`EKFState.mean` for N tracks."""
    return 2 * n_points + (7 if estimate_bias else 4)



@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class EKFOptions(EstimatorOptions):
    """``[observer] kind = "ekf"``: :class:`PixelEKF`, the recommended online
    estimator. Its gyro sample period is the recording's mean frame interval, and
    ωz gets gyro noise only when the recording measures it."""

    TAG = "ekf"
    substeps: int = option(1, lo=1, traced=False, doc="RK4 steps per frame interval (the EKF's ODE is smooth)")
    interpolation: str = option("quadratic", choices=INTERPOLATIONS, traced=False,
                                doc="samples between frames; quadratic: no gyro-interpolation bias")
    # The filter's keys are PixelEKF's fields (declared there once), in its order:
    _noise = keys_of(PixelEKF, "pixel_std")
    pixel_std_per_track = key_like(PixelEKF, "pixel_std", default=None, shape=("N", 2),
                                   doc="σ_p per track and axis, one [x, y] pair per track (replaces pixel_std; e.g. "
                                       "experiment 1's noise pattern)")
    _filter = keys_of(PixelEKF)    # gyro_std ... relinearise_at
    distortion: str = option("none", choices=tuple(DISTORTION_MODELS), traced=False,
                             doc="the filter's lens, with fixed coefficients distortion_k: none (eq 11, the "
                                 "paper's pinhole), kb4 or radtan")
    distortion_k: np.ndarray = option([], shape=("D",), doc="the lens's fixed coefficients (kb4: k1..k4; radtan: "
                                                           "k1 k2 p1 p2 k3)")

    @classmethod
    def check_table(cls, table, where):
        if "pixel_std" in table and "pixel_std_per_track" in table:
            fail(where, "pixel_std_per_track", "replaces pixel_std: give one of them, not both")

    def check(self, where):
        lens = DISTORTION_MODELS[self.distortion]
        got = int(np.size(self.distortion_k))
        if got != lens.n_distortion():
            fail(where, "distortion_k", f"lens {self.distortion!r} takes {lens.n_distortion()} coefficients "
                                        f"({', '.join(lens.coefficient_names) or 'none'}), got {got}")

    def inactive(self):
        out = set() if self.estimate_bias else {"bias_prior_std", "bias_walk"}
        out = out if self.distortion != "none" else out | {"distortion_k"}
        return out if self.pixel_std_per_track is None else out | {"pixel_std"}

    def _pixel_std(self):
        return self.pixel_std if self.pixel_std_per_track is None else self.pixel_std_per_track

    def design(self, rec) -> PixelEKF:
        ts = rec.ts
        period = (ts[-1] - ts[0]) / (ts.shape[-1] - 1)
        return PixelEKF(**dict(self.estimator_values(), pixel_std=self._pixel_std()), sample_period=period,
                        start_offset=jnp.abs(jnp.asarray(self.start_offset, float)),
                        measures_omega_z=rec.has_omega_z, lens=DISTORTION_MODELS[self.distortion],
                        distortion=None if self.distortion == "none" else self.distortion_k)

    def tunable(self, rec):
        """log pixel_std; log gyro_std where it is nonzero; log intrinsics_walk where some
        entry is nonzero (a zero entry stays zero: the model has no walk there)."""
        out = {"log_pixel_std": jnp.log(jnp.asarray(self._pixel_std(), float))}
        if not np.all(np.asarray(self.gyro_std) == 0):
            out["log_gyro_std"] = jnp.log(jnp.asarray(self.gyro_std, float))
        walk = np.asarray(self.intrinsics_walk, float)
        if np.any(walk > 0):
            # One entry per intrinsic; a zero walk's entry is ignored (with_tunable keeps it 0).
            out["log_intrinsics_walk"] = jnp.log(jnp.asarray(np.where(walk > 0, walk, 1.0)))
        return out

    def with_tunable(self, params):
        new = {"pixel_std" if self.pixel_std_per_track is None else "pixel_std_per_track":
               jnp.exp(params["log_pixel_std"])}
        if "log_gyro_std" in params:
            new["gyro_std"] = jnp.exp(params["log_gyro_std"])
        if "log_intrinsics_walk" in params:
            walk = jnp.asarray(self.intrinsics_walk, float)
            new["intrinsics_walk"] = jnp.where(walk > 0, jnp.exp(params["log_intrinsics_walk"]), 0.0)
        return dataclasses.replace(self, **new)
