r"""The Cramér-Rao lower bound of the intrinsics for a scenario or for tracks.

**Full model** (default). The measurement model is the batch fit's (eq 6 of bearings
rotated by the sampled gyro, see :class:`ReprojectionModel` and
:mod:`camobs_jax._batch._gyro_model`), with white Gaussian pixel noise of std σ on every observed
coordinate. The Fisher information of the unknowns x = (fx, fy, u0, v0, bearings[, gyro
bias][, time offset]) is :math:`F = J^\top J/\sigma^2`, J = ∂(predicted pixels)/∂x at
the true x (``jax.jacfwd``). The bound on any unbiased estimate of the intrinsics is
the 4×4 block of :math:`F^{-1}`: bearings, bias and offset are nuisance parameters, so
this is the marginal bound, not :math:`(F_{kk})^{-1}`.

**Differences** (``model="differences"``): the paper's observer sees only
:math:`y_i = p_i - p_1` (i = 2..N) per frame, whose noise has covariance
:math:`\sigma^2 D D^\top` (D the differencing matrix). Its information is

.. math:: F_{diff} = \sum_k J_k^\top D^\top (\sigma^2 D D^\top)^{-1} D J_k
                   = \sigma^{-2}\sum_k J_k^\top (I - \tfrac{1}{N}\mathbf{1}\mathbf{1}^\top) J_k,

per image coordinate, since :math:`D^\top(DD^\top)^{-1}D` is the projector that removes
the mean over the points. So :math:`F_{full} = F_{diff} + F_{centroid}` with
:math:`F_{centroid} = \sigma^{-2}\sum_k N \bar J_k^\top \bar J_k` (:math:`\bar J_k` the
Jacobian of the centroid), and an unknown image translation per frame gives the same
:math:`F_{diff}`. With missing tracks the mean runs over the points observed in that
frame (the same for any choice of reference point). Because
:math:`\partial y/\partial(u_0, v_0) \equiv 0`, :math:`F_{diff}` is singular: u0 and v0
are reported with an infinite bound (``identifiable`` False), and the bound on the
other parameters is taken on the identifiable subspace (see
:func:`camobs_jax._batch.marginal_bound`).

**Gyro noise** (``gyro_std`` = σ_g > 0): every gyro sample reads
:math:`\tilde\omega_j = u_j + n_j`, :math:`n_j \sim N(0, \sigma_g^2 I)`, on its measured
axes. The noise-free readings :math:`u_j` become nuisance parameters, with information
:math:`\sigma_g^{-2} I` from the samples, and the rotations are built from them. The
bound on θ is that of the Schur complement
:math:`F_{\theta\theta} - F_{\theta u}(F_{uu} + \sigma_g^{-2}I)^{-1}F_{u\theta}`, computed
without forming :math:`F_{uu}` (:mod:`camobs_jax._batch._gyro_model`).

**Time** (``times``): the bound for the data up to each time t (the frames with
:math:`t_k \le t`, and the gyro; the gyro interpolation is that of the whole record).
Without gyro noise it is one cumulative sum of per-frame Fisher matrices; with it, one
reduced solve per time."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from ._batch import (
    DEFAULT_SUBSTEPS,
    GyroReprojectionModel,
    GyroStream,
    ReprojectionModel,
    cct,
    eliminate,
    gauss_newton_covariance,
    gyro_stream,
    initial_bearings,
    marginal_bound,
    remove_translation,
    stream_from_tracks,
)
from ._batch._eliminate import _cumsum0
from ._camera import DISTORTION_MODELS, Pinhole
from ._errors import CamobsInputError
from ._recording import Recording, is_traced
from ._simulate import Scenario, simulate_truth

MODELS = ("full", "differences")


class CRLBCurve(eqx.Module):
    """The bound for the data up to each of ``times`` (M,): ``std`` (M, 4) and
    ``covariance`` (M, 4, 4) of [fx, fy, u0, v0] (∞ where not identifiable)."""

    times: Float[Array, " M"]
    std: Float[Array, "M 4"]
    covariance: Float[Array, "M 4 4"]


class CRLBResult(eqx.Module):
    """``covariance`` (4, 4) bound on cov([fx, fy, u0, v0]); ``std`` its root diagonal
    (∞ for a parameter that cannot be identified); ``fisher`` (P, P) the information
    about the unknowns x (with gyro noise: after the gyro readings are eliminated);
    ``full_covariance`` its (pseudo-)inverse on the identifiable subspace;
    ``parameters`` the true x at which it was evaluated (see
    :class:`ReprojectionModel` for the order, then bias, then offset);
    ``identifiable`` (4,); ``curve`` a :class:`CRLBCurve` when ``times`` were given."""

    covariance: Float[Array, "4 4"]
    std: Float[Array, "4"]
    fisher: Float[Array, "P P"]
    full_covariance: Float[Array, "P P"]
    parameters: Float[Array, " P"]
    identifiable: Bool[Array, "4"] | None = None
    curve: CRLBCurve | None = None


@eqx.filter_jit
def _crlb(model: ReprojectionModel, x: Float[ArrayLike, " P"], pixel_std) -> CRLBResult:
    jac = model.jacobian(x)
    sigma2 = jnp.asarray(pixel_std, float) ** 2
    fisher = jac.T @ jac / sigma2
    cov = gauss_newton_covariance(jac, sigma2)
    return CRLBResult(cov[:4, :4], jnp.sqrt(jnp.diag(cov)[:4]), fisher, cov, x, jnp.ones(4, bool))


def _frame_counts(ts, times):
    return jnp.searchsorted(ts, jnp.asarray(times, float) + 1e-9 * (1.0 + jnp.abs(ts[-1])), side="right")


@eqx.filter_jit
def _crlb_general(model: GyroReprojectionModel, x, u, pixel_std, gyro_std, differences: bool, noisy: bool,
                  times) -> CRLBResult:
    w = 1.0 / jnp.asarray(pixel_std, float) ** 2
    # The gyro-noise pieces only where the gyro is noisy (a rolling shutter has none yet).
    lin = model.linearize(x, u) if noisy else None
    jac0 = lin.jac if noisy else model.jacobian(x, u)
    jac = jac0
    if differences:
        jac = remove_translation(jac0, model.mask)
        if noisy:
            lin = lin._replace(jac=jac, a=remove_translation(lin.a, model.mask))
    n_t = model.ts.shape[0]
    # Per-frame column norms of the (projected) Jacobian and of the plain one: a
    # parameter whose projected column vanishes carries no information at all.
    col_proj = _cumsum0(jnp.sum(jac**2, axis=(1, 2)))
    col_ref = _cumsum0(jnp.sum(jac0**2, axis=(1, 2)))

    def structural(n_frames):
        i = jnp.maximum(n_frames - 1, 0)
        zero = col_proj[i] <= 1e-20 * col_ref[i]
        return zero | (n_frames == 0)

    if noisy:
        wg = 1.0 / jnp.asarray(gyro_std, float) ** 2
        zeros = jnp.zeros_like(u)
        cc = cct(lin, u.size, model.band)

        def fisher_upto(n_frames):
            fw = (jnp.arange(n_t) < n_frames).astype(float)
            return eliminate(lin, zeros, w, wg, frame_weight=fw, cc=cc, band=model.band).schur
    else:
        per_frame = _cumsum0(w * jnp.einsum("tnci,tncj->tij", jac, jac))

        def fisher_upto(n_frames):
            return jnp.where(n_frames > 0, per_frame[jnp.maximum(n_frames - 1, 0)], 0.0)

    fisher = fisher_upto(jnp.asarray(n_t))
    cov, std, ident, full = marginal_bound(fisher, structural(jnp.asarray(n_t)))
    curve = None
    if times is not None:
        counts = _frame_counts(model.ts, times)

        def one(n_frames):
            c4, s4, _, _ = marginal_bound(fisher_upto(n_frames), structural(n_frames))
            return s4, c4

        stds, covs = jax.lax.map(one, counts)
        curve = CRLBCurve(jnp.asarray(times, float), stds, covs)
    return CRLBResult(cov, std, fisher, full, x, ident, curve)


def _check_options(pixel_std, gyro_std, model, times, time_offset):
    if model not in MODELS:
        raise CamobsInputError(f"model must be one of {MODELS}, got {model!r}")
    if not is_traced(pixel_std):
        p = np.asarray(pixel_std, float)
        if p.shape != () or not np.isfinite(p) or p <= 0:
            raise CamobsInputError(f"pixel_std must be a positive number (px), got {pixel_std!r}")
    if gyro_std is not None and not is_traced(gyro_std):
        g = np.asarray(gyro_std, float)
        if g.shape != () or not np.isfinite(g) or g < 0:
            raise CamobsInputError(f"gyro_std must be a number >= 0 (rad/s per sample), got {gyro_std!r}")
    if times is not None and not is_traced(times):
        t = np.asarray(times, float)
        if t.ndim != 1 or t.shape[0] == 0 or not np.all(np.isfinite(t)):
            raise CamobsInputError(f"times must be a non-empty 1-D array of finite times (s), got shape {t.shape}")
    if not is_traced(time_offset):
        d = np.asarray(time_offset, float)
        if d.shape != () or not np.isfinite(d):
            raise CamobsInputError(f"time_offset must be a finite number (s), got {time_offset!r}")


def _is_zero(v) -> bool:
    return v is None or (not is_traced(v) and float(np.asarray(v)) == 0.0)


def crlb(
    source: Scenario | Recording,
    pixel_std: float | Float[ArrayLike, ""],
    *,
    intrinsics: Float[ArrayLike, "4"] | list[float] | None = None,
    bearings: Float[ArrayLike, "N 2"] | None = None,
    estimate_gyro_bias: bool = False,
    substeps: int | None = None,
    model: str = "full",
    gyro_std: float | Float[ArrayLike, ""] | None = None,
    estimate_time_offset: bool = False,
    time_offset: float | Float[ArrayLike, ""] = 0.0,
    gyro_t: ArrayLike | list | None = None,
    gyro: ArrayLike | list | None = None,
    times: ArrayLike | list | None = None,
    distortion: str = "none",
    distortion_coefficients: ArrayLike | list | tuple | None = None,
    estimate_readout: bool = False,
    readout: float = 0.0,
) -> CRLBResult:
    """The Cramér-Rao bound on [fx, fy, u0, v0] at pixel-noise std ``pixel_std`` px
    (module docstring for the models).

    - ``source`` a :class:`Scenario`: its noise-free truth (all frames, visible points)
      at its intrinsics at t = 0 (a time-varying schedule is not modelled), with the
      true bearings of its points.
    - ``source`` :class:`Recording`: evaluated at ``intrinsics`` (required; e.g. a batch
      estimate) and ``bearings`` (default: the first observation of each track
      back-projected with ``intrinsics``, exact on noise-free tracks).

    Options:

    - ``model``: ``"full"`` (absolute pixels) or ``"differences"`` (only p_i - p_1 per
      frame, with their correlated noise): u0, v0 then get ∞.
    - ``gyro_std``: white gyro noise σ_g (rad/s) on every sample of each measured axis
      (None or 0: the gyro is exact).
    - ``estimate_gyro_bias``: a constant gyro bias (2 or 3 components, as in
      :func:`calibrate_batch`) among the unknowns (its value is taken as 0).
    - ``estimate_time_offset``: a constant camera-gyro clock offset δ among the unknowns,
      evaluated at ``time_offset`` (a Recording only; a Scenario is evaluated at δ = 0).
    - ``gyro_t``, ``gyro``: a gyro stream at its own rate (e.g. 200 Hz). For a Scenario
      give ``gyro_t`` alone (its true rates are sampled there); for a Recording both.
      Default: the tracks' gyro at the frame times.
    - ``times`` (M,): also the bound for the data up to each time (``result.curve``).
    - ``distortion`` (``none``, ``kb4``, ``radtan``; a Recording only): the lens, its
      coefficients ``distortion_coefficients`` (default 0) among the unknowns.
    - ``estimate_readout``: a rolling shutter's readout time among the unknowns,
      evaluated at ``readout`` (s; a Recording only, the gyro exact).

    Jit/vmap friendly: ``eqx.filter_vmap(lambda s: crlb(s, 0.316))(scenarios)``."""
    _check_options(pixel_std, gyro_std, model, times, time_offset)
    if distortion not in DISTORTION_MODELS:
        raise CamobsInputError(f"distortion must be one of {', '.join(DISTORTION_MODELS)}, got {distortion!r}")
    lens = DISTORTION_MODELS[distortion]
    lensed = distortion != "none" or estimate_readout
    if lensed and isinstance(source, Scenario):
        raise CamobsInputError("crlb with a lens or a rolling shutter takes a Recording (a Scenario is the pinhole)")
    if estimate_readout and not _is_zero(gyro_std):
        raise CamobsInputError("crlb with a rolling shutter takes the gyro as exact (gyro_std None or 0)")
    plain = (model == "full" and _is_zero(gyro_std) and not estimate_time_offset and gyro_t is None
             and gyro is None and times is None and _is_zero(time_offset) and not lensed)
    if isinstance(source, Scenario):
        truth = simulate_truth(source)
        tracks = truth.recording()
        k = source.intrinsics(truth.ts[0]) if intrinsics is None else jnp.asarray(intrinsics, float)
        if gyro is not None:
            raise CamobsInputError("crlb on a Scenario takes gyro_t alone (its true rates are sampled there)")
        if not _is_zero(time_offset):
            raise CamobsInputError("crlb on a Scenario is evaluated at time_offset = 0")
        if gyro_t is not None:
            gt = jnp.asarray(gyro_t, float)
            gyro = jax.vmap(source.omega)(gt)[:, :2]
    elif isinstance(source, Recording):
        if intrinsics is None:
            raise CamobsInputError("crlb on a recording needs intrinsics= (the point to evaluate the bound at)")
        tracks, k = source, jnp.asarray(intrinsics, float)
        if (gyro_t is None) != (gyro is None):
            raise CamobsInputError("crlb on tracks needs both gyro_t and gyro, or neither")
    else:
        raise CamobsInputError(f"crlb needs a Scenario or a Recording, got {type(source).__name__}")
    if not is_traced(k) and k.shape != (4,):
        raise CamobsInputError(f"intrinsics must be [fx, fy, u0, v0], got shape {k.shape}")
    if plain:
        n_bias = (3 if tracks.has_omega_z else 2) if estimate_gyro_bias else 0
        s = DEFAULT_SUBSTEPS if substeps is None else substeps
        rmodel = ReprojectionModel.from_tracks(tracks, n_bias, s)
        if bearings is None:
            if isinstance(source, Scenario):
                m = jnp.einsum("nij,nj->ni", rmodel.rotations0[rmodel.ref], source.points)
                bearings = m[:, :2] / m[:, 2:]
            else:
                bearings = initial_bearings(k, rmodel)
        return _crlb(rmodel, rmodel.pack(k, bearings), pixel_std)

    stream = stream_from_tracks(tracks) if gyro_t is None else gyro_stream(gyro_t, gyro, tracks.ts)
    n_bias = stream.n_axes if estimate_gyro_bias else 0
    gmodel = _build(tracks, stream, n_bias, estimate_time_offset, substeps, time_offset, lens, estimate_readout)
    dist = jnp.zeros(lens.n_distortion()) if distortion_coefficients is None else jnp.asarray(
        distortion_coefficients, float)
    if bearings is None:
        if isinstance(source, Scenario):
            m = jnp.einsum("nij,nj->ni", gmodel.chart, source.points)
            bearings = m[:, :2] / m[:, 2:]
        else:
            bearings = initial_bearings(k, gmodel, lens(k, dist) if lensed else None)
    x = gmodel.pack(k, bearings, None, time_offset, dist=dist, readout=readout)
    noisy = not _is_zero(gyro_std)
    return _crlb_general(gmodel, x, gmodel.measured_u(), pixel_std, gyro_std if noisy else 0.0,
                         model == "differences", noisy, times)


@eqx.filter_jit
def _build(tracks, stream: GyroStream, n_bias, estimate_offset, substeps, offset0, lens=Pinhole,
           estimate_readout: bool = False) -> GyroReprojectionModel:
    return GyroReprojectionModel.build(tracks.ts, tracks.pixels, tracks.mask, stream, n_bias=n_bias,
                                       estimate_offset=estimate_offset, substeps=substeps, offset0=offset0,
                                       lens=lens, estimate_readout=estimate_readout,
                                       height=float(tracks.image_size[1]))


def crlb_curve(source: Scenario | Recording, pixel_std, times: ArrayLike | list, **options) -> CRLBCurve:
    """The bound for the data up to each of ``times``: ``crlb(source, pixel_std,
    times=times, **options).curve`` (see :func:`crlb` for the options)."""
    return crlb(source, pixel_std, times=times, **options).curve
