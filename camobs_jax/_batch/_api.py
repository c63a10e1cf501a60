"""The entry point: :func:`calibrate_batch`, its options checked and the fit chosen."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .._camera import DISTORTION_MODELS
from .._errors import CamobsInputError
from .._imu import rotate_gyro
from .._recording import Recording, is_traced
from .._results import raise_if_failed
from ._constraints import check_fix
from ._fit_frame import _build_model, _fit
from ._fit_gyro import _build_general, _fit_general
from ._frame import DEFAULT_SUBSTEPS
from ._gyro_model import GYRO_MARGIN, gyro_stream, stream_from_tracks
from ._losses import Loss, as_loss
from ._optx import _fit_optimistix
from ._result import BatchResult
from ._robust import DEFAULT_ROBUST_ROUNDS, REJECT_MEDIAN

# ``calibrate_batch(solver=...)``: the structured Levenberg-Marquardt (default), or
# optimistix's, the reference to compare against (frame-rate model, linear loss).
SOLVERS = ("structured", "optimistix")


def _check_number(name, value, *, allow_zero: bool = False):
    """A host-side scalar must be finite and > 0 (or >= 0); traced values pass."""
    if value is None or is_traced(value):
        return
    try:
        v = np.asarray(value, float)
    except (TypeError, ValueError):
        v = np.asarray(np.nan)
    if v.shape != () or not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise CamobsInputError(f"{name} must be a number {'>=' if allow_zero else '>'} 0, got {value!r}")


def calibrate_batch(
    tracks: Recording,
    *,
    estimate_gyro_bias: bool = False,
    initial_intrinsics: Float[ArrayLike, "4"] | list[float] | None = None,
    substeps: int | None = None,
    max_steps: int = 200,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    pixel_std: float | Float[ArrayLike, ""] | None = None,
    gyro_std: float | Float[ArrayLike, ""] | str | None = None,
    estimate_time_offset: bool = False,
    initial_time_offset: float | Float[ArrayLike, ""] = 0.0,
    gyro_t: ArrayLike | list | None = None,
    gyro: ArrayLike | list | None = None,
    variance_steps: int = 3,
    loss: str | Loss = "linear",
    loss_c: float | None = None,
    robust_rounds: int = DEFAULT_ROBUST_ROUNDS,
    reject_threshold: float = REJECT_MEDIAN,
    solver: str = "structured",
    imu_rotation: Float[ArrayLike, "3 3"] | None = None,
    estimate_imu_rotation: bool = False,
    distortion: str = "none",
    initial_distortion: Float[ArrayLike, " D"] | list[float] | tuple | None = None,
    estimate_readout: bool = False,
    initial_readout: float = 0.0,
    square_pixels: bool = False,
    fix: tuple[str, ...] | list[str] | str = (),
    throw: bool = True,
) -> BatchResult:
    r"""Maximum-likelihood intrinsics from tracks and gyro by Levenberg-Marquardt on
    the reprojection error (module docstring, and :mod:`camobs_jax._batch._gyro_model` for the
    time offset, raw gyro and gyro noise).

    - ``estimate_gyro_bias`` adds a constant gyro bias (bx, by, and bz when the gyro
      measures ωz) to the unknowns.
    - ``initial_intrinsics`` defaults to :func:`rotation_guess` (image centre,
      first-order focal lengths): no prior knowledge is needed.
    - ``pixel_std`` σ (px): given, or (None) estimated from the residuals,
      σ̂² = SSR/(2·observed - P) with an exact gyro, and by variance components with
      gyro noise (below).
    - ``gyro_std`` σ_g (rad/s, per sample and measured axis): None (or 0) takes the
      integrated gyro as exact (the fit of earlier versions); a value > 0 models white
      gyro noise: the noise-free readings u_j become nuisance parameters tied to the
      readings by (ω̃_j - u_j)/σ_g, and the fit minimises
      :math:`\sum \|p^{obs} - p(\theta, u)\|^2/(2\sigma^2) + \sum_j \|\tilde\omega_j - u_j\|^2/(2\sigma_g^2)`,
      each step with u eliminated exactly (cost of one 3(T-1) Cholesky, whatever the
      gyro rate). ``"estimate"`` also estimates σ_g. Estimated σ and σ_g come from
      ``variance_steps`` rounds of Helmert variance-component estimation,
      σ̂² = SSR_p/(m_p - r_p), σ̂_g² = SSR_g/(m_g - r_g), with the redundancy shares
      r_g = tr(H⁻¹ H_g), r_p = P + cG - r_g. ``std`` is the root diagonal of the
      Schur complement's inverse, so it counts both noise sources.
    - ``estimate_time_offset``: a constant camera-gyro clock offset δ (frame k was
      exposed at t_k + δ on the gyro clock), started at ``initial_time_offset``.
    - ``gyro_t`` (G,), ``gyro`` (G, 2) or (G, 3): a raw gyro stream at its own rate on
      the gyro clock (e.g. 200 Hz), used instead of the tracks' frame-rate ``omega``.
      It must cover the frames.

    - ``loss``: ``"linear"`` (plain maximum likelihood, the default), ``"huber"`` or
      ``"cauchy"``: a robust loss ρ(|e_tn|/σ̂) on each observation's 2-D residual e_tn
      (track n, frame t), by iteratively reweighted least squares. After the plain
      fit, ``robust_rounds`` rounds each (i) estimate the scale σ̂ = median |e| /
      √(2 ln 2) over the observations of the tracks not rejected (the consistent
      median for 2-D Gaussian residuals; ``pixel_std`` instead when given), (ii)
      test every track: rejected when the median of its |e|/σ̂ exceeds
      ``reject_threshold`` (default 3: 98.9 % of an inlier's normalised residuals
      are below it), (iii) weight each observation by w = ψ(r)/r (Huber
      min(1, c/r), Cauchy 1/(1 + (r/c)²), r = |e|/σ̂; rejected tracks 0) and
      refit, warm-started (rejected tracks' bearings are refitted alone, so a track
      can come back). ``loss_c`` is c in units of σ̂ (default 1.94 Huber, 3.64 Cauchy:
      98 % efficiency at Gaussian noise). ``loss`` may also be a loss object,
      :class:`Linear`, :class:`Huber` or :class:`Cauchy` (``Huber(c=2.5)``), which
      carries its own c (``loss_c`` is then an error). The result names the rejected tracks
      (``rejected_tracks``) and gives the final ``weights``. Its covariance is Huber's
      sandwich A⁻¹BA⁻¹ over the inliers (A = Σ (w + w'r/2) JᵀJ, B = Σ w²|e|²/2 JᵀJ,
      times m/(m - P)), so ``std`` does not rely on the weights being right; with
      ``gyro_std`` it is the weighted fit's Schur complement at the final weights.
      ``noise_std`` is then σ̂. All shapes stay fixed (rejection is a mask), so it
      jits and vmaps as the linear loss does.

    - ``imu_rotation`` R_ci (3, 3), ω_camera = R_ci ω_imu: the gyro's readings (the
      tracks' ``omega`` and a raw stream) are in the IMU's axes, which R_ci turns
      into the camera's (default: the identity, the readings are in the camera
      frame). ``estimate_imu_rotation`` (a 3-axis gyro only) refines it: the body
      rate is C(φ) R_ci (ω̃ - b) with a small rotation φ (Cayley) estimated with the
      rest; ``imu_rotation`` is then the refined C(φ) R_ci and ``imu_rotation_std``
      the std of φ about each camera axis (rad). The bias is in the IMU's axes. A
      rotation about an axis the motion never turns about is not identified (its
      std is large): see :mod:`camobs_jax._imu` for the discrete search of
      ``estimate --imu-rotation auto``.

    - ``distortion``: the lens, ``"none"`` (the paper's pinhole, eqs 5-7),
      ``"kb4"`` (Kannala-Brandt, OpenCV ``fisheye``) or ``"radtan"`` (OpenCV's
      k1, k2, p1, p2, k3): :mod:`camobs_jax._camera`. Its coefficients are estimated
      with the intrinsics, started at ``initial_distortion`` (default 0).
    - ``estimate_readout``: a rolling shutter, row v of frame k exposed at
      t_k + δ + ρ v/H (H the image height; the frame's time is its top row's, as
      Gyroflow's ``frame_readout_time``); ρ is estimated from ``initial_readout`` (s).
      With the gyro taken as exact only (no ``gyro_std``).
    - ``square_pixels``: fy = fx (one focal length; OpenCV's
      ``CALIB_FIX_ASPECT_RATIO`` at 1). A pan-only recording carries no fy
      information (eq 11 under ω = (0, ω_y, 0)), so this is what lets it identify the
      focal length, u0 and v0.
    - ``fix``: parameters held at their start, among ``"focal_length"`` (fx, fy at
      ``initial_intrinsics``'), ``"principal_point"`` (at
      ``initial_intrinsics``' u0, v0, or the image centre), ``"distortion"`` (at
      ``initial_distortion``, e.g. a lens profile's) and ``"readout"`` (a rolling
      shutter at ``initial_readout``, e.g. a profile's ``frame_readout_time``). Held
      parameters have std 0. Constraints are linear maps on the shared parameters
      (:mod:`camobs_jax._batch._constraints`); they take the gyro-stream model (the
      same likelihood as the frame-rate one, tests/test_batch_gyro.py).

    Solvers: without these options (``gyro_std``, ``estimate_time_offset``,
    ``initial_time_offset``, ``gyro_t``), a Levenberg-Marquardt on the frame-rate
    model whose normal equations are assembled track by track from an analytic
    Jacobian (the rotations integrated once), solved by a Jacobi-scaled Cholesky; it
    stops when the Gauss-Newton step's predicted decrease is below ``rtol``·cost or
    every step component is below ``atol + rtol·|x|``. With any of them, the
    Levenberg-Marquardt of :mod:`camobs_jax._batch._gyro_model`'s model, stopped when the
    predicted decrease is below 1e-12 of the cost (``rtol``/``atol`` are not used);
    ``substeps`` (RK4 steps per frame) defaults to 2, or more for a gyro faster than
    the frames. ``max_steps`` bounds each Levenberg-Marquardt run.

    ``solver``: ``"structured"`` (the default: the Levenberg-Marquardt solvers
    above) or ``"optimistix"``, the reference to compare against:
    ``optimistix.LevenbergMarquardt(rtol, atol)`` with ``optimistix.least_squares``
    on the frame-rate model's residuals (dense Jacobian, Jacobi-scaled variables),
    its covariance computed as the default's. It takes the frame-rate model with
    ``loss="linear"`` only (``estimate_gyro_bias`` included); other options raise
    :class:`CamobsInputError`. Its ``result`` is optimistix's code (promoted).

    Jit- and vmap-friendly: ``eqx.filter_vmap(calibrate_batch)`` over stacked
    :class:`Recording` works (shapes, hence N, fixed), with any of the options (bind
    them with a lambda); success is ``result.successful`` (a
    :class:`~camobs_jax._results.RESULTS`, judged on the intrinsics and their std).
    With ``throw`` (concrete calls only) an unsuccessful result raises
    :class:`~camobs_jax._results.EstimationError`. Bad options raise
    :class:`CamobsInputError`."""
    if substeps is not None and (not isinstance(substeps, int) or substeps < 1):
        raise CamobsInputError(f"substeps must be an integer >= 1, got {substeps!r}")
    k0 = None if initial_intrinsics is None else jnp.asarray(initial_intrinsics, float)
    if k0 is not None and not is_traced(k0) and k0.shape != (4,):
        raise CamobsInputError(f"initial_intrinsics must be [fx, fy, u0, v0], got shape {k0.shape}")
    _check_number("pixel_std", pixel_std)
    estimate_gyro_std = isinstance(gyro_std, str)
    if estimate_gyro_std and gyro_std != "estimate":
        raise CamobsInputError(f"gyro_std must be a number >= 0, None or 'estimate', got {gyro_std!r}")
    if not estimate_gyro_std:
        _check_number("gyro_std", gyro_std, allow_zero=True)
    if not is_traced(initial_time_offset):
        d = np.asarray(initial_time_offset, float)
        if d.shape != () or not np.isfinite(d):
            raise CamobsInputError(f"initial_time_offset must be a finite number (s), got {initial_time_offset!r}")
    if (gyro_t is None) != (gyro is None):
        raise CamobsInputError("a raw gyro stream needs both gyro_t and gyro")
    if not isinstance(variance_steps, int) or variance_steps < 1:
        raise CamobsInputError(f"variance_steps must be an integer >= 1, got {variance_steps!r}")
    if not isinstance(robust_rounds, int) or isinstance(robust_rounds, bool) or robust_rounds < 1:
        raise CamobsInputError(f"robust_rounds must be an integer >= 1, got {robust_rounds!r}")
    _check_number("loss_c", loss_c)
    loss_fn = as_loss(loss, loss_c)
    _check_number("reject_threshold", reject_threshold)
    if not isinstance(solver, str) or solver not in SOLVERS:
        raise CamobsInputError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if estimate_imu_rotation and not tracks.has_omega_z:
        raise CamobsInputError("estimate_imu_rotation needs a 3-axis gyro (omega_z measured): a pan-tilt gyro's "
                               "frame can only be searched among the turns of its x-y plane")
    r0 = None if imu_rotation is None else jnp.asarray(imu_rotation, float)
    if r0 is not None:
        if not is_traced(r0):
            rn = np.asarray(r0)
            if rn.shape != (3, 3) or not np.allclose(rn @ rn.T, np.eye(3), atol=1e-6) or np.linalg.det(rn) < 0:
                raise CamobsInputError("imu_rotation must be a 3x3 rotation matrix (orthonormal, det +1)")
        tracks = rotate_gyro(tracks, r0)
        if gyro is not None:
            g = jnp.asarray(gyro, float)
            gyro = (jnp.pad(g, ((0, 0), (0, 3 - g.shape[1]))) @ r0.T)[:, : g.shape[1]]
    n_rot = 3 if estimate_imu_rotation else 0
    if not isinstance(distortion, str) or distortion not in DISTORTION_MODELS:
        raise CamobsInputError(f"distortion must be one of {', '.join(DISTORTION_MODELS)}, got {distortion!r}")
    lens = DISTORTION_MODELS[distortion]
    if initial_distortion is not None and not is_traced(initial_distortion):
        d0 = np.asarray(initial_distortion, float).reshape(-1)
        if d0.shape != (lens.n_distortion(),) or not np.all(np.isfinite(d0)):
            raise CamobsInputError(f"initial_distortion for {distortion!r} must be {lens.n_distortion()} finite "
                                   f"numbers ({', '.join(lens.coefficient_names) or 'none'}), got {initial_distortion!r}")
    if not is_traced(initial_readout) and not np.isfinite(float(initial_readout)):
        raise CamobsInputError(f"initial_readout must be a finite number (s), got {initial_readout!r}")
    robust = dict(loss=loss_fn, rounds=robust_rounds, reject=float(reject_threshold))
    noisy = estimate_gyro_std or not (gyro_std is None or (not is_traced(gyro_std) and float(gyro_std) == 0.0))
    offset_given = is_traced(initial_time_offset) or float(initial_time_offset) != 0.0
    if estimate_readout and noisy:
        raise CamobsInputError("estimate_readout (a rolling shutter) is fitted with the gyro taken as exact: "
                               "leave gyro_std unset (None or 0)")
    if not isinstance(square_pixels, bool):
        raise CamobsInputError(f"square_pixels must be True or False, got {square_pixels!r}")
    fix = check_fix(fix, distortion, initial_distortion, initial_readout)
    if "readout" in fix and noisy:
        raise CamobsInputError("fix=readout (a rolling shutter) is fitted with the gyro taken as exact: "
                               "leave gyro_std unset (None or 0)")
    constrained = square_pixels or bool(fix)
    lensed = distortion != "none" or estimate_readout or "readout" in fix
    frame_rate = not (noisy or estimate_time_offset or gyro_t is not None or offset_given or lensed or constrained)
    if solver == "optimistix" and (loss_fn.robust or not frame_rate or n_rot):
        raise CamobsInputError(
            'solver="optimistix" (the reference solver) takes the frame-rate model with loss="linear" only: '
            "no robust loss, gyro_std, estimate_time_offset, initial_time_offset, raw gyro stream, square_pixels "
            f"or fix (got loss={loss!r}{'' if frame_rate else ' and a gyro-stream option'})")
    # The frame-rate model's gyro columns (bias, rotation) run through its rotation
    # chain by forward mode, which XLA's CPU backend runs ~30x slower inside the LM's
    # loop than outside it (jaxlib 0.10.2): those fits take the gyro-stream model, the
    # same likelihood on the same samples (tests/test_batch_gyro.py), 20x faster.
    if frame_rate and (solver == "optimistix" or not (estimate_gyro_bias or n_rot)):
        n_bias = (3 if tracks.has_omega_z else 2) if estimate_gyro_bias else 0
        model = _build_model(tracks, n_bias, DEFAULT_SUBSTEPS if substeps is None else substeps, n_rot)
        if solver == "optimistix":
            return _thrown(_fit_optimistix(model, k0, tracks.image_size, max_steps, rtol, atol, pixel_std), throw)
        res = _fit(model, k0, tracks.image_size, max_steps, rtol, atol, pixel_std, **robust)
        return _thrown(_in_imu_frame(res, r0, n_bias), throw)
    if gyro_t is None:
        stream = stream_from_tracks(tracks)
    else:
        # The log beyond the frames (plus the offset's room) only inflates the model's
        # static window and substeps (sized from samples per frame interval).
        off0 = 0.0 if is_traced(initial_time_offset) else abs(float(initial_time_offset))
        stream = gyro_stream(gyro_t, gyro, tracks.ts, margin=GYRO_MARGIN + off0)
    n_bias = stream.n_axes if estimate_gyro_bias else 0
    model = _build_general(tracks, stream, n_bias, estimate_time_offset, substeps, initial_time_offset, n_rot,
                           lens, estimate_readout or "readout" in fix)
    sg0 = 1e-3 if estimate_gyro_std else (gyro_std if noisy else 0.0)
    res = _fit_general(model, k0, tracks.image_size, max_steps, pixel_std, sg0, noisy,
                       estimate_gyro_std, variance_steps, **robust, dist0=initial_distortion,
                       readout0=initial_readout, square_pixels=square_pixels, fix=fix)
    return _thrown(_in_imu_frame(res, r0, n_bias), throw)


def _in_imu_frame(res: BatchResult, r0, n_bias: int) -> BatchResult:
    """The fit ran on readings turned by R0 (``imu_rotation``): R_ci = C(φ) R0, and
    the bias (estimated in R0's frame) back in the gyro's own axes, with its std."""
    if r0 is None:
        return res
    n = res.bearings.shape[0]
    first = 4 + 2 * n
    cov_b = jnp.zeros((3, 3), r0.dtype).at[:n_bias, :n_bias].set(
        res.full_covariance[first : first + n_bias, first : first + n_bias])
    std_b = jnp.sqrt(jnp.maximum(jnp.diag(r0.T @ cov_b @ r0), 0.0))
    return eqx.tree_at(lambda r: (r.imu_rotation, r.gyro_bias, r.gyro_bias_std), res,
                       (res.imu_rotation @ r0, r0.T @ res.gyro_bias, std_b))


def _thrown(res: BatchResult, throw: bool) -> BatchResult:
    if throw and not is_traced(res):
        raise_if_failed(res.result, "calibrate_batch")
    return res
