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
``gyro``), :func:`calibrate_batch` uses the model of :mod:`camobs_jax._gyro` instead:
frames exposed at t_k + δ on the gyro clock, any gyro rate, and white gyro noise,

.. math:: -\log L = \frac{1}{2\sigma^2}\sum_{k,n} \|p^{obs}_{kn} - p_{kn}(\theta, u)\|^2
          + \frac{1}{2\sigma_g^2}\sum_j \|\tilde\omega_j - u_j\|^2,

with θ = (fx, fy, u0, v0, bearings, [b], [δ]) and u_j the noise-free gyro readings
(nuisance; the rotations are built from u - b). It is minimised by a
Levenberg-Marquardt of its own whose steps eliminate u exactly (Schur complement onto
θ, in Woodbury form: one 3(T-1) Cholesky factorisation per step, whatever the gyro
rate), started from the fit with the gyro taken as exact."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._camera import DISTORTION_MODELS, CameraModel, Pinhole
from ._errors import CamobsInputError
from ._gyro import (
    GyroReprojectionModel,
    arrow_solve,
    cct,
    eliminate,
    gyro_stream,
    place_blocks,
    stream_from_tracks,
)
from ._imu import cayley, rotate_gyro
from ._recording import Recording, is_traced
from ._results import RESULTS, judge, raise_if_failed
from ._results import result_name as result_name

DEFAULT_SUBSTEPS = 2
# Samples per interpolating polynomial of the gyro rates (degree STENCIL - 1).
STENCIL = 6


# ---------------------------------------------------------------------------------
# Rotations from sampled rates




def interpolate_rates(
    ts: Float[ArrayLike, " T"], omega: Float[ArrayLike, "T 3"], substeps: int
) -> Float[Array, "T-1 R 3"]:
    """ω at the RK4 stage times t_k + j h_k / (2S), j = 0..2S, of every interval,
    by the quintic through the ``STENCIL`` = 6 samples nearest the interval
    (one-sided at the ends)."""
    n = ts.shape[0]
    if n < 2:
        raise CamobsInputError(f"need at least 2 gyro samples, got {n}")
    return jnp.transpose(jnp.stack(_rates_soa(ts, omega, substeps)), (2, 1, 0))


def _rates_soa(ts, omega, substeps: int):
    """:func:`interpolate_rates` as 3 arrays (ωx, ωy, ωz), each (R, T-1) with the
    intervals minor (vectorised along them; see :func:`_soa_blocks`)."""
    n = ts.shape[0]
    size = min(STENCIL, n)
    om_t = jnp.transpose(omega)
    if size == STENCIL:
        # Interval k reads samples start_k + i, start_k = clip(k - 2, 0, n - 6): a slice
        # of the samples padded by 2 at each end (static, where a gather under vmap is
        # several times slower on the CPU).
        def window(v, i):
            return jnp.pad(v[..., i : i + n - 5], [(0, 0)] * (v.ndim - 1) + [(2, 2)], mode="edge")
    else:
        k = jnp.arange(n - 1)
        start = jnp.clip(k - (size // 2 - 1), 0, n - size)

        def window(v, i):
            return v[..., start + i]

    nodes = [window(ts, i) for i in range(size)]                     # size × (T-1,)
    om = [window(om_t, i) for i in range(size)]                      # size × (3, T-1)
    frac = jnp.arange(2 * substeps + 1) / (2 * substeps)
    t_eval = ts[None, :-1] + (ts[1:] - ts[:-1])[None, :] * frac[:, None]   # (R, T-1)
    out = [jnp.zeros_like(t_eval) for _ in range(3)]
    for i in range(size):
        w = jnp.ones_like(t_eval)
        for m in range(size):
            if m != i:
                w = w * (t_eval - nodes[m][None, :]) * (1.0 / (nodes[i] - nodes[m]))[None, :]
        out = [o + w * om[i][a][None, :] for a, o in enumerate(out)]
    return out


def _quat_rate_soa(q, w):
    """``quaternion_rate`` on component arrays: q = (w, x, y, z), ω = (ωx, ωy, ωz)."""
    qw, qx, qy, qz = q
    a, b, c = -w[0], -w[1], -w[2]
    return (0.5 * (-a * qx - b * qy - c * qz), 0.5 * (a * qw + b * qz - c * qy),
            0.5 * (-a * qz + b * qw + c * qx), 0.5 * (a * qy - b * qx + c * qw))


def _increments_soa(rates, h, substeps: int):
    """Each interval's quaternion φ (4 arrays (T-1,)), φ' = ½ (0, -ω) ⊗ φ from φ = 1 by
    RK4 with ``substeps`` steps, on the rates of :func:`_rates_soa`."""
    one = jnp.ones_like(h)
    q = (one, 0 * one, 0 * one, 0 * one)

    def axpy(q, k, c):
        return tuple(qi + c * ki for qi, ki in zip(q, k))

    for j in range(substeps):
        w0, wm, w1 = ([r[2 * j + i] for r in rates] for i in range(3))
        k1 = _quat_rate_soa(q, w0)
        k2 = _quat_rate_soa(axpy(q, k1, 0.5 * h), wm)
        k3 = _quat_rate_soa(axpy(q, k2, 0.5 * h), wm)
        k4 = _quat_rate_soa(axpy(q, k3, h), w1)
        q = tuple(qi + h / 6 * (a + 2 * b + 2 * c + d) for qi, a, b, c, d in zip(q, k1, k2, k3, k4))
        norm = jnp.sqrt(sum(qi**2 for qi in q))
        q = tuple(qi / norm for qi in q)
    return q


def _quat_mul(p, q):
    """Hamilton product p ⊗ q of quaternions [w, x, y, z] (broadcasting)."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def rotations_from_rates(rates: Float[ArrayLike, "I R 3"], ts: Float[ArrayLike, " T"]) -> Float[Array, "T 3 3"]:
    """Q(t_k) from the rates at the RK4 stage times (see :func:`interpolate_rates`)."""
    return _rotations_soa(jnp.moveaxis(rates, -1, 0).swapaxes(1, 2), ts)


def _rotations_soa(rates: Float[ArrayLike, "3 R I"], ts: Float[ArrayLike, " T"]) -> Float[Array, "T 3 3"]:
    """:func:`rotations_from_rates` on the rates of :func:`_rates_soa` (stacked)."""
    substeps = (rates.shape[1] - 1) // 2
    hs = (ts[1:] - ts[:-1]) / substeps
    # The increments in structure-of-arrays form (intervals minor): under vmap, the
    # per-interval 4-vectors would leave XLA a minor dimension of 4.
    phis = jnp.stack(_increments_soa(rates, hs, substeps), axis=-1)
    # q_k = φ_{k-1} ⊗ ... ⊗ φ_0: later increments multiply on the left.
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0], dtype=rates.dtype)

    def chain(q, phi):
        q = _quat_mul(phi, q)
        return q, q

    _, qs = jax.lax.scan(chain, q0, phis)
    qs = jnp.concatenate([q0[None], qs])
    return _rotation_soa(qs)


def _rotation_soa(qs):
    """Rotation matrices (T, 3, 3) of unit quaternions (T, 4), component-wise."""
    qs = qs / jnp.sqrt(jnp.sum(qs**2, axis=-1, keepdims=True))
    w, x, y, z = qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def sampled_rotations(
    ts: Float[ArrayLike, " T"], omega: Float[ArrayLike, "T 3"], substeps: int = DEFAULT_SUBSTEPS
) -> Float[Array, "T 3 3"]:
    """Q(t_k) with Q' = -[ω]× Q, Q(t_0) = I (the convention of ``frame_rotations``),
    from rate samples: RK4 on the unit quaternion, ``substeps`` steps per frame.

    The ODE is linear, so Q(t_{k+1}) = Φ_k Q(t_k) with Φ_k the interval's own
    solution from I: the increments are integrated independently (vectorised) and
    only the products are chained sequentially, which keeps the sequential part
    (and its derivative in a gyro bias) to one quaternion product per frame.
    Differentiable in ``omega``."""
    return rotations_from_rates(interpolate_rates(ts, omega, substeps), ts)


# ---------------------------------------------------------------------------------
# The reprojection model


def reference_frames(mask: Bool[ArrayLike, "T N"]) -> Int[Array, " N"]:
    """Each track's first observed frame: the frame its bearing is expressed in."""
    return jnp.argmax(mask, axis=0)


class ReprojectionModel(eqx.Module):
    """The measurement model shared by the batch fit and the CRLB.

    Parameters are one flat vector ``x = [fx, fy, u0, v0, a_1, b_1, ..., a_N, b_N,
    bias..., φ...]`` with ``n_bias`` gyro-bias components (0, 2 = (bx, by) or 3) and
    ``n_rot`` (0 or 3) components of a small IMU rotation: the body rate is
    C(φ) (ω - b), C the Cayley rotation of :mod:`camobs_jax._imu` (the gyro's
    frame refined about the one its readings were put in)."""

    ts: Float[Array, " T"]
    omega: Float[Array, "T 3"]
    pixels: Float[Array, "T N 2"]
    mask: Bool[Array, "T N"]
    ref: Int[Array, " N"]
    rates: Float[Array, "3 R I"]   # ω at the RK4 stage points, by axis (see _rates_soa)
    rotations0: Float[Array, "T 3 3"]
    n_bias: int = eqx.field(static=True)
    n_rot: int = eqx.field(static=True, default=0)

    @classmethod
    def from_tracks(cls, tracks: Recording, n_bias: int = 0, substeps: int = DEFAULT_SUBSTEPS, n_rot: int = 0):
        if tracks.ts.shape[0] < 2:
            raise CamobsInputError(f"need at least 2 gyro samples, got {tracks.ts.shape[0]}")
        rates = jnp.stack(_rates_soa(tracks.ts, tracks.omega, substeps))
        rot = _rotations_soa(rates, tracks.ts)
        return cls(tracks.ts, tracks.omega, tracks.pixels, tracks.mask, reference_frames(tracks.mask),
                   rates, rot, n_bias, n_rot)

    @property
    def n_points(self) -> int:
        return self.pixels.shape[1]

    @property
    def n_gyro(self) -> int:
        """Parameters of the gyro model after the bearings: bias and IMU rotation."""
        return self.n_bias + self.n_rot

    @property
    def n_params(self) -> int:
        return 4 + 2 * self.n_points + self.n_gyro

    def pack(self, k, bearings, bias=None, phi=None) -> Float[Array, " P"]:
        parts = [jnp.asarray(k, float), jnp.asarray(bearings, float).reshape(-1)]
        if self.n_bias:
            parts.append(jnp.zeros(self.n_bias) if bias is None else jnp.asarray(bias, float)[: self.n_bias])
        if self.n_rot:
            parts.append(jnp.zeros(3) if phi is None else jnp.asarray(phi, float))
        return jnp.concatenate(parts)

    def unpack(self, x: Float[ArrayLike, " P"]):
        """``(k (4,), bearings (N, 2), bias (3,))`` (bias components not estimated are 0)."""
        n = self.n_points
        k, bearings = x[:4], x[4 : 4 + 2 * n].reshape(n, 2)
        bias = jnp.zeros(3, x.dtype).at[: self.n_bias].set(x[4 + 2 * n : 4 + 2 * n + self.n_bias])
        return k, bearings, bias

    def imu_phi(self, x: Float[ArrayLike, " P"]) -> Float[Array, "3"]:
        """The IMU rotation's parameters φ (0 when not estimated)."""
        first = 4 + 2 * self.n_points + self.n_bias
        return x[first : first + 3] if self.n_rot else jnp.zeros(3, x.dtype)

    def rotations(self, bias: Float[ArrayLike, "3"], phi=None) -> Float[Array, "T 3 3"]:
        if self.n_gyro == 0:
            return self.rotations0
        # The gyro reads ω + b, so the body rate is the reading minus the bias (the
        # interpolant of a constant is the constant, so b comes off the rates).
        rates = self.rates - bias[:, None, None]
        if self.n_rot:
            rates = jnp.einsum("ab,bri->ari", cayley(phi), rates)
        return _rotations_soa(rates, self.ts)

    def predict(self, x: Float[ArrayLike, " P"]) -> Float[Array, "T N 2"]:
        """Pixels of every track at every frame (observed or not), eq 6."""
        k, bearings, bias = self.unpack(x)
        rot = self.rotations(bias, self.imu_phi(x))
        m0 = jnp.concatenate([bearings, jnp.ones_like(bearings[:, :1])], axis=1)
        # Direction at the reference frame back to frame 0, then forward to every frame.
        d0 = jnp.einsum("nji,nj->ni", rot[self.ref], m0)
        m = jnp.einsum("tij,nj->tni", rot, d0)
        u = k[0] * m[..., 0] / m[..., 2] + k[2]
        v = k[1] * m[..., 1] / m[..., 2] + k[3]
        return jnp.stack([u, v], axis=-1)

    def residuals(self, x: Float[ArrayLike, " P"]) -> Float[Array, " R"]:
        """Observed minus predicted pixels, 0 where a track is missing."""
        r = jnp.where(self.mask[..., None], self.pixels - self.predict(x), 0.0)
        return r.reshape(-1)

    def jacobian(self, x: Float[ArrayLike, " P"]) -> Float[Array, "R P"]:
        return jax.jacfwd(self.residuals)(x)

    @property
    def n_observations(self) -> Int[Array, ""]:
        return 2 * jnp.sum(self.mask)


def initial_bearings(k: Float[ArrayLike, "4"], model: ReprojectionModel | GyroReprojectionModel,
                     camera: CameraModel | None = None) -> Float[Array, "N 2"]:
    """Normalised image coordinates of each track's first observation (undistorted
    by ``camera`` when given: its rays, divided by their depth)."""
    first = model.pixels[model.ref, jnp.arange(model.n_points)]
    if camera is not None:
        ray = camera.unproject(first)
        return ray[:, :2] / ray[:, 2:]
    return jnp.stack([(first[:, 0] - k[2]) / k[0], (first[:, 1] - k[3]) / k[1]], axis=-1)


def rotation_guess(model: ReprojectionModel | GyroReprojectionModel, image_size) -> Float[Array, "4"]:
    """Closed-form start: (u0, v0) = image centre, and fx, fy from the first-order
    motion of eq 11, Δu ≈ fx ρy, Δv ≈ -fy ρx (ρ: the rotation vector of each track's
    relative rotation since its first frame), fitted by least squares over all
    observations. Falls back to f = image width where a rate is not excited."""
    w, h = float(image_size[0]), float(image_size[1])
    rot = model.rotations0
    # Component-wise, frames minor (see _soa_blocks): rel_ik = (Q_t Q_refᵀ)_ik, (N, T).
    rt, g0 = jnp.moveaxis(rot, 0, -1), rot[model.ref]

    def rel(i, k):
        return sum(rt[i, j][None, :] * g0[:, k, j : j + 1] for j in range(3))

    rho_x = 0.5 * (rel(2, 1) - rel(1, 2))
    rho_y = 0.5 * (rel(0, 2) - rel(2, 0))
    first = model.pixels[model.ref, jnp.arange(model.n_points)]
    m = model.mask.T.astype(float)
    px = jnp.transpose(model.pixels, (2, 1, 0))
    du, dv = m * (px[0] - first[:, :1]), m * (px[1] - first[:, 1:])
    sy, sx = jnp.sum(m * rho_y**2), jnp.sum(m * rho_x**2)
    fx = jnp.sum(du * rho_y) / jnp.where(sy > 0, sy, 1.0)
    fy = -jnp.sum(dv * rho_x) / jnp.where(sx > 0, sx, 1.0)
    # A rotation of under ~1e-4 rad rms carries no usable scale.
    n_obs = jnp.maximum(jnp.sum(m), 1.0)
    ok_x = (sy / n_obs > 1e-8) & jnp.isfinite(fx) & (fx > 0)
    ok_y = (sx / n_obs > 1e-8) & jnp.isfinite(fy) & (fy > 0)
    fx = jnp.where(ok_x, fx, jnp.where(ok_y, fy, w))
    fy = jnp.where(ok_y, fy, fx)
    return jnp.stack([fx, fy, jnp.asarray(w / 2), jnp.asarray(h / 2)])


# ---------------------------------------------------------------------------------
# The fit


class BatchResult(eqx.Module):
    """Result of :func:`calibrate_batch`.

    ``intrinsics`` [fx, fy, u0, v0]; ``covariance`` (4, 4) its block of σ̂² (JᵀJ)⁻¹
    (Gauss-Newton information at the solution, σ̂² = SSR / (2·observed - P));
    ``std`` its root diagonal; ``bearings`` (N, 2); ``gyro_bias`` (3,) (zeros when
    not estimated); ``full_covariance`` (P, P) over all parameters; ``residuals``
    (T, N, 2) observed - predicted (0 where missing); ``residual_rms`` and
    ``noise_std`` (the pixel σ used: σ̂, or the given ``pixel_std``) in px;
    ``num_steps``; ``result`` (:class:`~camobs_jax._results.RESULTS`: the solver's code,
    ``non_finite`` when an intrinsic or its std is not finite); ``initial_intrinsics``
    the start used;
    ``gyro_bias_std`` (3,) (0 where not estimated); ``time_offset`` δ (s) and
    ``time_offset_std`` (0 when not estimated); ``gyro_std`` the gyro noise σ_g used
    (rad/s per sample, given or estimated; 0 when the gyro is taken as exact);
    ``gyro_rates`` (G, 3) the body rates at the gyro samples (estimated when the gyro
    noise is modelled, else the readings minus the bias); ``weights`` (T, N) the final
    robust (IRLS) weight of each observation (1 where observed under the linear loss,
    0 where missing or the track is rejected); ``rejected_tracks`` (N,) the tracks the
    outlier test rejected (masked out of the final fit; none under the linear loss);
    ``track_residual`` (N,) each track's median normalised residual |e|/σ̂, the
    statistic of that test; ``imu_rotation`` (3, 3) R_ci, with ω_camera = R_ci
    ω_imu (the ``imu_rotation`` given, refined when ``estimate_imu_rotation``), and
    ``imu_rotation_std`` (3,) the std (rad) of its refinement about each camera axis
    (NaN when not estimated). ``gyro_bias`` is in the gyro's own axes.
    ``distortion_model`` the lens (``none``, ``kb4``, ``radtan``: :mod:`camobs_jax._camera`),
    ``distortion`` (D,) its coefficients and ``distortion_std`` (D,); ``readout`` the
    rolling shutter's readout time ρ (s; 0 for a global shutter) and ``readout_std``
    (0 when not estimated).

    Parameters the data do not inform (the bearings of a rejected or never observed
    track) have NaN rows and columns in ``full_covariance``, on every solver path.

    With a time offset, ``full_covariance`` is over [intrinsics, bearings, bias, δ];
    with gyro noise it is the marginal over these, the gyro readings eliminated."""

    intrinsics: Float[Array, "4"]
    covariance: Float[Array, "4 4"]
    std: Float[Array, "4"]
    bearings: Float[Array, "N 2"]
    gyro_bias: Float[Array, "3"]
    full_covariance: Float[Array, "P P"]
    residuals: Float[Array, "T N 2"]
    residual_rms: Float[Array, ""]
    noise_std: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: RESULTS
    initial_intrinsics: Float[Array, "4"]
    gyro_bias_std: Float[Array, "3"] | None = None
    time_offset: Float[Array, ""] | None = None
    time_offset_std: Float[Array, ""] | None = None
    gyro_std: Float[Array, ""] | None = None
    gyro_rates: Float[Array, "G 3"] | None = None
    weights: Float[Array, "T N"] | None = None
    rejected_tracks: Bool[Array, " N"] | None = None
    track_residual: Float[Array, " N"] | None = None
    imu_rotation: Float[Array, "3 3"] | None = None
    imu_rotation_std: Float[Array, "3"] | None = None
    distortion: Float[Array, " D"] | None = None
    distortion_std: Float[Array, " D"] | None = None
    readout: Float[Array, ""] | None = None
    readout_std: Float[Array, ""] | None = None
    distortion_model: str = eqx.field(static=True, default="none")

    @property
    def successful(self) -> Bool[Array, "*batch"]:
        return self.result == RESULTS.successful


def gauss_newton_covariance(jac: Float[ArrayLike, "M P"], sigma2) -> Float[Array, "P P"]:
    """σ² (JᵀJ)⁻¹, inverted in Jacobi-scaled form (raw cond is ~1e10)."""
    d = jnp.sqrt(jnp.sum(jac**2, axis=0))
    d = jnp.where(d > 0, d, 1.0)
    js = jac / d[None, :]
    info = js.T @ js
    chol = jax.scipy.linalg.cho_factor(info)
    inv = jax.scipy.linalg.cho_solve(chol, jnp.eye(info.shape[0], dtype=info.dtype))
    return sigma2 * inv / (d[:, None] * d[None, :])


@eqx.filter_jit
def _build_model(tracks: Recording, n_bias: int, substeps: int, n_rot: int = 0) -> ReprojectionModel:
    # Jitted: op by op, the rate interpolation and rotation chain cost ~0.15 s a call.
    return ReprojectionModel.from_tracks(tracks, n_bias, substeps, n_rot)


def _bias_std(cov, first: int, n_bias: int):
    d = jnp.sqrt(jnp.diag(cov))
    return jnp.zeros(3, cov.dtype).at[:n_bias].set(d[first : first + n_bias])


def _rot_std(cov, first: int, n_rot: int):
    """The std of the IMU rotation's φ (rad; NaN where not estimated)."""
    d = jnp.sqrt(jnp.diag(cov))
    return jnp.full(3, jnp.nan, cov.dtype) if n_rot == 0 else d[first : first + 3]


# ---------------------------------------------------------------------------------
# Robust losses (IRLS) and the per-track outlier test

LOSSES = ("linear", "huber", "cauchy")
# ``calibrate_batch(solver=...)``: the structured Levenberg-Marquardt (default), or
# optimistix's, the reference to compare against (frame-rate model, linear loss).
SOLVERS = ("structured", "optimistix")
# Tuning constants in units of the robust scale σ̂, for ρ on the 2-D residual norm
# |e_tn|/σ̂: each gives 98 % efficiency under Gaussian pixel noise (for the radial
# loss in 2-D; 95 % would be 1.50 and 2.55), so that on clean data the robust fit
# stays within ~0.15 std of the ML fit.
LOSS_C = {"huber": 1.94, "cauchy": 3.64}
# The median of |e|/σ for a 2-D Gaussian residual of std σ per coordinate (Rayleigh):
# σ̂ = median |e| / RAYLEIGH_MEDIAN is consistent for σ (1.4826·MAD is for 1-D data).
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
# A track is an outlier when the median of its normalised residuals |e|/σ̂ exceeds
# this: 3.0 is the 98.9 % point of an inlier's, so an inlier track of n frames is
# rejected only if half its frames lie in that 1.1 % tail (~1e-4 at n = 5).
REJECT_MEDIAN = 3.0
DEFAULT_ROBUST_ROUNDS = 4
# Relative tolerance of the fits whose result only seeds the next IRLS round (the
# weights move more than this between rounds); the last round uses ``rtol``.
ROUND_RTOL = 1e-6


def robust_weights(r: Float[ArrayLike, "..."], loss: str, c: float) -> Float[Array, "..."]:
    """IRLS weight w = ψ(r)/r of normalised residual norms r = |e|/σ̂: Huber
    min(1, c/r), Cauchy 1/(1 + (r/c)²), linear 1."""
    r = jnp.asarray(r)
    if loss == "huber":
        return jnp.minimum(1.0, c / jnp.maximum(r, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (r / c) ** 2)
    return jnp.ones_like(r)


def _slope(r, loss: str, c: float):
    """Isotropic mean slope of the influence w(r)·e per coordinate, w + w'(r)·r/2:
    the sandwich's bread (Huber c/(2r) beyond c, Cauchy w²)."""
    if loss == "huber":
        return jnp.where(r <= c, 1.0, c / (2.0 * jnp.maximum(r, 1e-300)))
    if loss == "cauchy":
        return robust_weights(r, loss, c) ** 2
    return jnp.ones_like(r)


def masked_median(v: Float[ArrayLike, "T N"], mask: Bool[ArrayLike, "T N"], axis: int | None = None):
    """The lower median of ``v`` over the finite ``mask`` entries (over all, or along
    ``axis``; NaN where there are none; NaN and ±inf entries are ignored): the smallest entry with at least half of them
    at or below it, by bisection on the count (40 halvings, to 1e-12 of the range,
    then the largest entry below the bound).
    Under vmap on the CPU this is several times faster than a sort (``nanmedian``)."""
    v = jnp.asarray(v)
    mask = jnp.asarray(mask) & jnp.isfinite(v)
    big = jnp.finfo(v.dtype).max
    lo = jnp.min(jnp.where(mask, v, big), axis=axis)
    hi = jnp.max(jnp.where(mask, v, -big), axis=axis)
    need = jnp.ceil(jnp.sum(mask, axis=axis) / 2.0)
    expand = (lambda a: a) if axis is None else (lambda a: jnp.expand_dims(a, axis))

    def halve(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        ok = jnp.sum(mask & (v <= expand(mid)), axis=axis) >= need
        return jnp.where(ok, lo, mid), jnp.where(ok, mid, hi)

    lo, hi = jax.lax.fori_loop(0, 40, halve, (lo, hi))
    med = jnp.max(jnp.where(mask & (v <= expand(hi)), v, -big), axis=axis)
    return jnp.where(need > 0, med, jnp.nan)


class _Robust(NamedTuple):
    weights: Array    # (T, N) IRLS weights, 0 where missing or rejected
    rejected: Array   # (N,) bool
    scale: Array      # σ̂ (px)
    track_stat: Array  # (N,) median |e|/σ̂ per track (0 for a track never observed)
    norm: Array       # (T, N) |e|/σ̂


def _robust_state(e, mask, rejected, loss: str, c: float, reject: float, pixel_std, n_fixed: int,
                  statistic: bool = True):
    """Scale, weights and outlier test from residuals ``e`` (T, N, 2). σ̂ is the
    median residual norm over the observations of the tracks not in ``rejected``
    (/RAYLEIGH_MEDIAN, times √(m/(m - P)) for the fitted parameters), or
    ``pixel_std``; the test uses it on every track, the weights exclude the
    rejected ones. Without ``statistic`` the per-track medians are not computed
    (``track_stat`` is 0): the test "median > threshold" is decided by counting
    (fewer than half the frames at or below the threshold), which is the same."""
    norm = jnp.sqrt(jnp.sum(e**2, axis=-1))
    active = mask & ~rejected[None, :]
    if pixel_std is None:
        med = masked_median(norm, active)
        m = 2.0 * jnp.sum(active)
        p = n_fixed + 2.0 * jnp.sum(jnp.any(active, axis=0))
        s = med / RAYLEIGH_MEDIAN * jnp.sqrt(m / jnp.maximum(m - p, 1.0))
        # Noise-free data: keep the weights defined (residuals at round-off).
        s = jnp.maximum(jnp.where(jnp.isfinite(s), s, 1.0), 1e-12)
    else:
        s = jnp.asarray(pixel_std, norm.dtype)
    r = norm / s
    rt, mt = r.T, mask.T   # frames minor: reduced along the fast axis
    if statistic:
        stat = masked_median(rt, mt, axis=1)
        stat = jnp.where(jnp.isfinite(stat), stat, 0.0)
    else:
        stat = jnp.zeros(r.shape[1], r.dtype)
    n_obs = jnp.sum(mt, axis=1)
    above = (jnp.sum(mt & (rt <= reject), axis=1) < jnp.ceil(n_obs / 2.0)) & (n_obs > 0)
    new_rejected = above if loss != "linear" else jnp.zeros_like(rejected)
    w = jnp.where(mask & ~new_rejected[None, :], robust_weights(r, loss, c), 0.0)
    return _Robust(w, new_rejected, s, stat, r)


def _irls(x, fit, resid, refit, mask, loss: str, c: float, rounds: int, reject: float, pixel_std, n_fixed: int,
          rejected0=None):
    """Plain ML from ``x`` (over the tracks not in ``rejected0``, the consensus
    start's outliers, when given), then (robust losses) ``rounds`` rounds of: weights, scale
    and outlier test from the residuals, a weighted fit warm-started at the last
    one, and the bearings of rejected tracks refitted alone (so that the test of the
    next round sees them at their own best fit, and a track can come back).
    ``fit(x, w, rejected, final) -> (x, steps, code)`` (an :func:`_lm_code`; ``final``
    false: a fit whose result only seeds the next round, to a looser tolerance),
    ``resid(x) -> e (T, N, 2)``,
    ``refit(x, rejected) -> x``, or None where ``fit`` refits the rejected tracks'
    bearings itself (:func:`_frame_lm`). Returns ``(x, robust state at x with the rejected
    set the last fit used, steps, the last fit's code)``."""
    n = mask.shape[1]
    none = jnp.zeros(n, bool) if rejected0 is None else rejected0
    x, steps, conv = fit(x, (mask & ~none[None, :]).astype(x.dtype), none, jnp.asarray(loss == "linear"))
    if loss == "linear":
        return x, _robust_state(resid(x), mask, none, loss, c, reject, pixel_std, n_fixed), steps, conv

    def body(carry, i):
        x, rejected, steps, _ = carry
        rob = _robust_state(resid(x), mask, rejected, loss, c, reject, pixel_std, n_fixed, statistic=False)
        x, st, cv = fit(x, rob.weights, rob.rejected, i == rounds - 1)
        x = x if refit is None else refit(x, rob.rejected)
        return (x, rob.rejected, steps + st, cv), None

    (x, rejected, steps, conv), _ = jax.lax.scan(body, (x, none, steps, conv), jnp.arange(rounds))
    rob = _robust_state(resid(x), mask, rejected, loss, c, reject, pixel_std, n_fixed)
    # Report the rejected set the last fit used; the test at x differs only if the
    # rounds had not settled: then the fit is not converged (LM_UNSETTLED).
    w = jnp.where(rejected[None, :], 0.0, jnp.where(mask, robust_weights(rob.norm, loss, c), 0.0))
    conv = jnp.where((conv == LM_CONVERGED) & jnp.any(rob.rejected != rejected), LM_UNSETTLED, conv)
    return x, rob._replace(weights=w, rejected=rejected), steps, conv


def _refit_bearings(x, rejected, parts, n: int, iterations: int = 2):
    """Gauss-Newton on the bearings of the ``rejected`` tracks alone (intrinsics and
    every other track held): each is a 2-unknown problem of its own. ``parts(x) ->
    (h (N, 2, 2), g (N, 2))``, each track's Gauss-Newton matrix and right-hand side
    in its bearing (unit weights)."""

    def one(x, _):
        h, g = parts(x)
        dg = jnp.diagonal(h, axis1=1, axis2=2)
        h = h + jnp.eye(2, dtype=h.dtype)[None] * jnp.where(dg > 0, 1e-12 * dg, 1.0)[:, None, :]
        det = h[:, 0, 0] * h[:, 1, 1] - h[:, 0, 1] * h[:, 1, 0]
        d = jnp.stack([h[:, 1, 1] * g[:, 0] - h[:, 0, 1] * g[:, 1],
                       h[:, 0, 0] * g[:, 1] - h[:, 1, 0] * g[:, 0]], axis=-1) / det[:, None]
        d = jnp.where(rejected[:, None] & jnp.isfinite(d), d, 0.0)
        return x.at[4 : 4 + 2 * n].add(d.reshape(-1)), None

    return jax.lax.scan(one, x, None, length=iterations)[0]


def _with_unit_diagonal(h):
    """1 on the diagonal of parameters with no information (a rejected or never
    observed track's bearing), so that the solve and the inverse exist; their
    rows and columns are 0 otherwise, so the rest is unchanged."""
    dg = jnp.diag(h)
    return h + jnp.diag(jnp.where(dg > 0, 0.0, 1.0))


def _blank_uninformed(cov, info):
    """NaN in the rows and columns of ``cov`` whose parameter has no information
    (``info``'s diagonal 0: a rejected or never observed track's bearing), so that
    ``full_covariance`` says "not estimated" the same way on every path."""
    none = ~(jnp.diag(info) > 0)
    return jnp.where(none[:, None] | none[None, :], jnp.nan, cov)


def _info_inverse(info):
    """``info``⁻¹ (Jacobi-scaled Cholesky) over the informed parameters, NaN rows
    and columns for the others (:func:`_blank_uninformed`)."""
    return _blank_uninformed(_jacobi_inverse(_with_unit_diagonal(info)), info)


def _sandwich(bread, meat, dof_factor):
    """A⁻¹ B A⁻¹ (Huber's sandwich), the bread inverted in Jacobi scaling."""
    inv = _jacobi_inverse(_with_unit_diagonal(bread))
    cov = dof_factor * inv @ meat @ inv
    return _blank_uninformed(0.5 * (cov + cov.T), bread)


def _robust_covariance(loc_or_jac, e, rob: _Robust, loss: str, c: float, n_params, assemble):
    """Covariance of the M-estimate at its solution: A⁻¹ B A⁻¹ with A = Σ a_i JᵢᵀJᵢ
    (a_i = w + w'r/2, the influence's mean slope), B = Σ b_i JᵢᵀJᵢ (b_i = w²|e|²/2,
    the per-coordinate variance of the weighted residual) over the inlier
    observations, times m/(m - P). It does not assume the weights are right."""
    live = rob.weights > 0
    a = jnp.where(live, _slope(rob.norm, loss, c), 0.0)
    b = jnp.where(live, 0.5 * rob.weights**2 * jnp.sum(e**2, axis=-1), 0.0)
    m = 2.0 * jnp.sum(live)
    return _sandwich(assemble(loc_or_jac, a), assemble(loc_or_jac, b), m / jnp.maximum(m - n_params, 1.0))


# ---------------------------------------------------------------------------------
# The robust start: a consensus over random subsets of tracks

# Subsets drawn (plus the fit of every track), and tracks in each. With a third of
# the tracks on a moving object, 5 tracks are all static with probability
# 0.67^5 = 0.13, and 128 draws miss every such subset with probability 2e-8 (at half
# the tracks, 0.017). Below CONSENSUS_MIN_TRACKS there is nothing to vote with.
CONSENSUS_SUBSETS, CONSENSUS_SIZE, CONSENSUS_MIN_TRACKS = 128, 5, 10
CONSENSUS_STEPS = 30
CONSENSUS_BATCH = 8


def _subset_model(rotations, pixels, mask, ref, ts) -> ReprojectionModel:
    """A frame-rate model of some tracks with the rotations given (no gyro parameters)."""
    return ReprojectionModel(ts, jnp.zeros((ts.shape[0], 3), ts.dtype), pixels, mask, ref,
                             jnp.zeros((3, 1, 1), ts.dtype), rotations, 0)


def consensus_start(rotations: Float[Array, "T 3 3"], model, image_size, k_all: Float[Array, "4"]):
    """A start for the robust fit that does not trust every track (least median of
    squares over tracks). Each of ``CONSENSUS_SUBSETS`` random subsets of
    ``CONSENSUS_SIZE`` tracks (drawn in proportion to their observations, with a
    fixed key: the start is reproducible) is fitted from its own closed-form start
    (``CONSENSUS_STEPS`` Levenberg-Marquardt steps, the gyro as given at the start's
    rotations); its intrinsics are scored on every track, each track's bearing
    refitted, by the median over tracks of each track's median residual norm; the
    fit of all tracks from ``k_all`` is a candidate too. Returns the best
    intrinsics and the tracks whose median residual exceeds ``REJECT_MEDIAN`` times
    the best score's scale (the robust rounds start without them, and can take them
    back). With fewer than ``CONSENSUS_MIN_TRACKS`` tracks: ``k_all`` and none."""
    n = model.pixels.shape[1]
    if n < CONSENSUS_MIN_TRACKS:
        return k_all, jnp.zeros(n, bool)
    ts, pixels, mask, ref = model.ts, model.pixels, model.mask, model.ref
    full = _subset_model(rotations, pixels, mask, ref, ts)
    unit = mask.astype(pixels.dtype)

    def parts(xx):
        e, loc = frame_parts(full, xx)
        jb = loc[..., 4:6]
        return jnp.einsum("tnci,tncj->nij", jb, jb), jnp.einsum("tnci,tnc->ni", jb, e)

    def score(k):
        x = full.pack(k, initial_bearings(k, full))
        x = _refit_bearings(x, jnp.ones(n, bool), parts, n, iterations=3)
        e = full.residuals(x).reshape(pixels.shape)
        per_track = masked_median(jnp.sqrt(jnp.sum(e**2, axis=-1)).T, mask.T, axis=1)
        per_track = jnp.where(jnp.isfinite(per_track), per_track, jnp.inf)
        total = masked_median(per_track[None, :], jnp.any(mask, axis=0)[None, :])
        return jnp.where(jnp.isfinite(total) & jnp.all(jnp.isfinite(k)) & (k[0] > 0) & (k[1] > 0), total,
                         jnp.inf), per_track

    def subset_fit(ids):
        sub = _subset_model(rotations, pixels[:, ids], mask[:, ids], ref[ids], ts)
        k0 = rotation_guess(sub, image_size)
        x0 = sub.pack(k0, initial_bearings(k0, sub))
        x, _, _ = _frame_lm(sub, x0, sub.mask.astype(x0.dtype), CONSENSUS_STEPS, 1e-6, 1e-9)
        return x[:4]

    x0 = full.pack(k_all, initial_bearings(k_all, full))
    k_full = _frame_lm(full, x0, unit, CONSENSUS_STEPS, 1e-6, 1e-9)[0][:4]
    obs = jnp.sum(mask, axis=0).astype(pixels.dtype)
    keys = jax.random.split(jax.random.PRNGKey(0), CONSENSUS_SUBSETS)
    ids = jax.vmap(lambda kk: jax.random.choice(kk, n, (CONSENSUS_SIZE,), replace=False, p=obs / jnp.sum(obs)))(keys)
    # In batches of CONSENSUS_BATCH: vmapped whole, the scoring holds a (T, N, 2, 6)
    # local Jacobian per candidate (1.5 GB at 400 tracks x 301 frames).
    ks = jnp.concatenate([k_full[None], jax.lax.map(subset_fit, ids, batch_size=CONSENSUS_BATCH)])
    totals, per_track = jax.lax.map(score, ks, batch_size=CONSENSUS_BATCH)
    best = jnp.argmin(totals)
    scale = totals[best] / RAYLEIGH_MEDIAN
    rejected = per_track[best] > REJECT_MEDIAN * jnp.maximum(scale, 1e-12)
    # Keep at least half the tracks in: the rounds decide about the rest.
    return ks[best], rejected & (jnp.sum(rejected) <= n // 2)


# ---------------------------------------------------------------------------------
# The frame-rate fit: Levenberg-Marquardt on structured normal equations


def frame_parts(model: ReprojectionModel, x: Float[ArrayLike, " P"]):
    """Residuals e (T, N, 2) (observed - predicted, 0 where missing) and each track's
    local Jacobian ∂pred/∂[fx, fy, u0, v0, a_n, b_n, bias...] (T, N, 2, 6 + n_bias)
    at ``x``: analytic in the intrinsics and bearings (the rotations held: no
    re-integration), through the rotation chain for the bias columns only."""
    k, ab, bias = model.unpack(x)
    n = model.n_points
    rot = model.rotations(bias, model.imu_phi(x))
    g0 = rot[model.ref]
    d = jnp.einsum("nji,nj->ni", g0, jnp.concatenate([ab, jnp.ones_like(ab[:, :1])], axis=1))
    m = jnp.einsum("tij,nj->tni", rot, d)
    iz = 1.0 / m[..., 2]
    xn, yn = m[..., 0] * iz, m[..., 1] * iz
    pred = jnp.stack([k[0] * xn + k[2], k[1] * yn + k[3]], axis=-1)
    e = jnp.where(model.mask[..., None], model.pixels - pred, 0.0)
    # ∂m/∂(a, b) = Q_t Q_refᵀ[:, :2]; then the projection's derivative.
    gt = jnp.einsum("tij,nkj->tnik", rot, g0[:, :2, :])
    du = k[0] * iz[..., None] * (gt[..., 0, :] - xn[..., None] * gt[..., 2, :])
    dv = k[1] * iz[..., None] * (gt[..., 1, :] - yn[..., None] * gt[..., 2, :])
    one, zero = jnp.ones_like(xn), jnp.zeros_like(xn)
    loc = jnp.stack([jnp.concatenate([jnp.stack([xn, zero, one, zero], axis=-1), du], axis=-1),
                     jnp.concatenate([jnp.stack([zero, yn, zero, one], axis=-1), dv], axis=-1)], axis=2)
    if model.n_gyro:
        first = 4 + 2 * n
        jb = jax.jacfwd(lambda b: model.predict(jnp.concatenate([x[:first], b])))(x[first:])
        loc = jnp.concatenate([loc, jb], axis=-1)
    return e, jnp.where(model.mask[..., None, None], loc, 0.0)


def _soa_blocks(rel, px, mask_w, x, n: int):
    """Cost ½ Σ w|e|², the per-track blocks of Σ w JᵀJ (N, 6, 6) and of Σ w Jᵀe
    (N, 6), and the residuals (e_u, e_v) (N, T) of the frame-rate model without a
    gyro bias, in structure-of-arrays form: every per-observation quantity is an
    (N, T) array with the frames minor, so that XLA vectorises along T (under vmap,
    (B, T, N, 2, 6)-shaped intermediates with minor dimensions of 2-6, and einsums
    over them, are several times slower). ``rel`` (3, 3, N, T): rel[c, i] the i-th
    component of Q_t Q_refᵀ e_c, so that the direction of track n at frame t is
    m = a·rel[0] + b·rel[1] + rel[2] and ∂m/∂a = rel[0], ∂m/∂b = rel[1] (fixed: the
    rotations do not depend on x); ``px`` (2, N, T) the pixels, ``mask_w`` (N, T)
    the weights (0 where missing)."""
    k, ab = x[:4], x[4 : 4 + 2 * n].reshape(n, 2)
    a, b = ab[:, :1], ab[:, 1:]
    ga, gb = rel[0], rel[1]
    m = [a * ga[i] + b * gb[i] + rel[2, i] for i in range(3)]
    iz = 1.0 / m[2]
    xn, yn = m[0] * iz, m[1] * iz
    w = mask_w
    eu = jnp.where(w > 0, px[0] - (k[0] * xn + k[2]), 0.0)
    ev = jnp.where(w > 0, px[1] - (k[1] * yn + k[3]), 0.0)
    fu, fv = k[0] * iz, k[1] * iz
    ua, ub = fu * (ga[0] - xn * ga[2]), fu * (gb[0] - xn * gb[2])
    va, vb = fv * (ga[1] - yn * ga[2]), fv * (gb[1] - yn * gb[2])

    # Per-track 6×6 blocks over [fx, fy, u0, v0, a_n, b_n] from the local rows
    # u = [xn, 0, 1, 0, ua, ub], v = [0, yn, 0, 1, va, vb]: one reduction over the
    # frames per distinct entry. (Stacking the products, or the rows for a batched
    # matrix product, is ~5× slower under vmap on the CPU: concatenations and small
    # batched dots.)
    def s(a):
        return jnp.sum(w * a, axis=-1)

    wu, wv = w * eu, w * ev
    cost = 0.5 * jnp.sum(wu * eu + wv * ev)
    zero = jnp.zeros((n,), x.dtype)
    sw, sx, sy = jnp.sum(w, axis=-1), s(xn), s(yn)
    hka = [s(xn * ua), s(yn * va), s(ua), s(va)]
    hkb = [s(xn * ub), s(yn * vb), s(ub), s(vb)]
    hab = s(ua * ub + va * vb)
    rows = [
        [s(xn * xn), zero, sx, zero, hka[0], hkb[0]],
        [zero, s(yn * yn), zero, sy, hka[1], hkb[1]],
        [sx, zero, sw, zero, hka[2], hkb[2]],
        [zero, sy, zero, sw, hka[3], hkb[3]],
        [hka[0], hka[1], hka[2], hka[3], s(ua * ua + va * va), hab],
        [hkb[0], hkb[1], hkb[2], hkb[3], hab, s(ub * ub + vb * vb)],
    ]
    blocks = jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)             # (N, 6, 6)
    gl = jnp.stack([jnp.sum(wu * xn, -1), jnp.sum(wv * yn, -1), jnp.sum(wu, -1), jnp.sum(wv, -1),
                    jnp.sum(wu * ua + wv * va, -1), jnp.sum(wu * ub + wv * vb, -1)], axis=-1)
    return cost, blocks, gl, (eu, ev)


def _frame_kernel(model: ReprojectionModel):
    """``f(x, w (N, T)) -> (cost, blocks (N, L, L), rhs (N, L), e (T, N, 2))`` for the
    frame-rate model: :func:`_soa_blocks` with the rotations, pixels and mask laid
    out once (frames minor) when there is no gyro bias; the general local
    Jacobian (:func:`frame_parts`) with one."""
    n = model.n_points
    if model.n_gyro == 0:
        rt = jnp.moveaxis(model.rotations0, 0, -1)
        g0 = model.rotations0[model.ref]
        # rel[c, i] = (Q_t Q_refᵀ)_ic, once per fit.
        rel = jnp.stack([jnp.stack([sum(rt[i, j][None, :] * g0[:, c, j : j + 1] for j in range(3))
                                    for i in range(3)]) for c in range(3)])
        px = jnp.transpose(model.pixels, (2, 1, 0))

        def soa(x, w):
            cost, blocks, gl, (eu, ev) = _soa_blocks(rel, px, w, x, n)
            return cost, blocks, gl, jnp.transpose(jnp.stack([eu, ev], axis=-1), (1, 0, 2))

        return soa

    def general(x, w):
        e, loc = frame_parts(model, x)
        lw = loc * w.T[..., None, None]
        return (0.5 * jnp.sum(w.T * jnp.sum(e**2, axis=-1)), jnp.einsum("tnci,tncj->nij", lw, loc),
                jnp.einsum("tnci,tnc->ni", lw, e), e)

    return general


class _FrameLMState(eqx.Module):
    x: Array
    lam: Array
    cost: Array
    hess: Array
    grad: Array
    steps: Array
    converged: Array
    failed: Array


# How a Levenberg-Marquardt run ended (an int code, carried through scans/vmaps):
LM_CONVERGED, LM_MAX_STEPS, LM_DIVERGED = 0, 1, 2
# The IRLS rounds did not settle: the outlier test at the final fit rejects other
# tracks than the set that fit used (RESULTS.outliers_unsettled).
LM_UNSETTLED = 3


def _lm_code(converged, failed):
    """``LM_CONVERGED`` if ``converged``, ``LM_DIVERGED`` if ``failed`` (λ overflowed
    or the step is not finite), else ``LM_MAX_STEPS`` (still running at the cap)."""
    return jnp.where(converged, LM_CONVERGED, jnp.where(failed, LM_DIVERGED, LM_MAX_STEPS)).astype(jnp.int32)


def _lm_result(code) -> RESULTS:
    """The solver part of the result: successful only for a converged run;
    ``nonlinear_divergence`` when λ overflowed or a step was not finite,
    ``nonlinear_max_steps_reached`` when it ran out of steps, ``outliers_unsettled``
    when the IRLS rounds did not settle (``LM_UNSETTLED``)."""
    return RESULTS.where(code == LM_CONVERGED, RESULTS.successful,
                         RESULTS.where(code == LM_DIVERGED, RESULTS.nonlinear_divergence,
                                       RESULTS.where(code == LM_UNSETTLED, RESULTS.outliers_unsettled,
                                                     RESULTS.nonlinear_max_steps_reached)))


def _frame_lm(model: ReprojectionModel, x, wt, max_steps: int, rtol, atol: float, lam0: float = 1e-5,
              rejected=None):
    """Levenberg-Marquardt on ½ Σ wt·|e|² of the frame-rate model: normal equations
    assembled per track (:func:`_frame_kernel`), damping λ·diag(H), a Jacobi-scaled
    Cholesky solve (P = 4 + 2N unknowns), and one model evaluation per step (residual
    and Jacobian at the trial point together, kept if the step is taken). It stops
    when the Gauss-Newton step's predicted decrease is below ``rtol``·cost (+ the
    cost of a 1e-9 px rms misfit: the round-off level of noise-free data), or an
    accepted step's components (times 1 + λ) are all below ``atol + rtol·|x|`` (converged), or
    when λ overflows 1e14 or a step is not finite (failed: a run that never
    converged is not reported as one). The predicted decrease is that of the damped
    step times (1 + λ), so that a large λ (which shrinks the step and its predicted
    decrease without any convergence) does not pass for a minimum. Under vmap the loop
    runs until every member stops; finished members keep their state. λ starts at
    1e-5 (in units of diag H): from the closed-form start the Gauss-Newton step is
    good, and 1e-3 took 7 steps where this takes 4 on the paper problem.

    ``rejected`` (N,) (IRLS): those tracks (weight 0 in ``wt``) have their bearings
    fitted alongside, each on its own (unit weights, decoupled from the intrinsics
    and bias, outside the cost), so that the next outlier test sees them at their
    own best fit; the step on them does not count towards the predicted decrease."""
    nb, n = model.n_gyro, model.n_points
    floor = 0.5 * 1e-18 * jnp.sum(wt)
    kernel = _frame_kernel(model)
    rejected = jnp.zeros(n, bool) if rejected is None else rejected
    w_nt = jnp.where(rejected[:, None], model.mask.T.astype(wt.dtype), wt.T)
    idx = jnp.arange(6 + nb)
    own = (idx >= 4) & (idx < 6)
    keep_h = ~rejected[:, None, None] | (own[None, :, None] & own[None, None, :])
    keep_g = ~rejected[:, None] | own[None, :]
    live = jnp.concatenate([jnp.ones(4, bool), jnp.repeat(~rejected, 2), jnp.ones(nb, bool)])

    def lin(xx):
        _, blocks, gl, e = kernel(xx, w_nt)
        cost = 0.5 * jnp.sum(wt[..., None] * e**2)
        return cost, jnp.where(keep_h, blocks, 0.0), jnp.where(keep_g, gl, 0.0)

    def step(st: _FrameLMState):
        # ``hess``, ``grad``: the per-track blocks of the normal equations (arrow_solve).
        dx = arrow_solve(st.hess, st.grad, st.lam, nb)
        grad = jnp.concatenate([st.grad[:, :4].sum(0), st.grad[:, 4:6].reshape(-1), st.grad[:, 6:].sum(0)])
        predicted = jnp.where(live, dx, 0.0) @ grad
        xn = st.x + dx
        cn, hn, gn = lin(xn)
        ok = jnp.isfinite(cn) & (cn <= st.cost)
        # Only an accepted step counts as tiny, and scaled by (1 + λ) as the
        # predicted decrease: a large λ shrinks the steps without convergence.
        tiny = ok & jnp.all((1.0 + st.lam) * jnp.abs(dx) <= atol + rtol * jnp.abs(st.x))
        converged = ((1.0 + st.lam) * predicted <= rtol * st.cost + floor) | tiny
        failed = ~converged & ((st.lam > 1e14) | ~jnp.all(jnp.isfinite(dx)))
        keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
        return _FrameLMState(keep(xn, st.x), jnp.where(ok, jnp.maximum(st.lam / 5, 1e-12), st.lam * 8),
                             keep(cn, st.cost), keep(hn, st.hess), keep(gn, st.grad), st.steps + 1,
                             converged, failed)

    c0, h0, g0 = lin(x)
    false = jnp.asarray(False)
    st = _FrameLMState(x, jnp.asarray(lam0, x.dtype), c0, h0, g0, jnp.asarray(0), false, false)
    st = jax.lax.while_loop(lambda s: ~(s.converged | s.failed) & (s.steps < max_steps), step, st)
    return st.x, st.steps, _lm_code(st.converged, st.failed)


@eqx.filter_jit
def _fit(model: ReprojectionModel, k0, image_size, max_steps: int, rtol: float, atol: float, pixel_std=None,
         loss: str = "linear", c: float = 1.0, rounds: int = DEFAULT_ROBUST_ROUNDS, reject: float = REJECT_MEDIAN):
    k_start = rotation_guess(model, image_size) if k0 is None else k0
    nb = model.n_gyro
    rejected0 = None
    if loss != "linear":
        k_start, rejected0 = consensus_start(model.rotations0, model, image_size, k_start)
    x0 = model.pack(k_start, initial_bearings(k_start, model))

    kernel = _frame_kernel(model)
    unit = model.mask.T.astype(x0.dtype)

    x, rob, steps, conv = _irls(
        x0, lambda xx, wt, rej, final: _frame_lm(model, xx, wt, max_steps, jnp.where(final, rtol, ROUND_RTOL), atol,
                                                 rejected=rej),
        lambda xx: kernel(xx, unit)[3], None,
        model.mask, loss, c, rounds, reject, pixel_std, 4 + nb, rejected0)
    return _frame_result(model, x, k_start, rob, loss, c, pixel_std, steps, _lm_result(conv))


def _frame_result(model: ReprojectionModel, x, k_start, rob, loss: str, c: float, pixel_std, steps, code):
    """The frame-rate fit's :class:`BatchResult` at ``x`` (either solver): σ̂ and the
    covariance (Gauss-Newton for the linear loss, the sandwich over the inliers for a
    robust one), ``code`` the solver's result before :func:`judge`."""
    n, nb = model.n_points, model.n_gyro
    kernel = _frame_kernel(model)

    def normal_matrix(w):
        return place_blocks(kernel(x, w.T)[1], None, n, nb)

    e = kernel(x, model.mask.T.astype(x.dtype))[3]
    inlier = model.mask & ~rob.rejected[None, :]
    m = 2 * jnp.sum(inlier)
    ssr = jnp.sum(jnp.where(inlier[..., None], e, 0.0) ** 2)
    if loss == "linear":
        dof = jnp.maximum(m - model.n_params, 1)
        sigma2 = ssr / dof if pixel_std is None else jnp.asarray(pixel_std, float) ** 2
        cov = sigma2 * _info_inverse(normal_matrix(model.mask.astype(x.dtype)))
    else:
        sigma2 = rob.scale**2
        n_params = 4 + nb + 2 * jnp.sum(jnp.any(inlier, axis=0))
        cov = _robust_covariance(None, e, rob, loss, c, n_params, lambda _, w: normal_matrix(w))
    k, bearings, bias = model.unpack(x)
    phi = model.imu_phi(x)
    zero = jnp.zeros((), x.dtype)
    std = jnp.sqrt(jnp.diag(cov)[:4])
    return BatchResult(
        intrinsics=k, covariance=cov[:4, :4], std=std, bearings=bearings,
        gyro_bias=bias, full_covariance=cov, residuals=e,
        residual_rms=jnp.sqrt(ssr / jnp.maximum(m, 1)), noise_std=jnp.sqrt(sigma2),
        num_steps=steps, result=judge(code, k, std), initial_intrinsics=k_start,
        gyro_bias_std=_bias_std(cov, 4 + 2 * n, model.n_bias), time_offset=zero,
        time_offset_std=zero, gyro_std=zero, gyro_rates=(model.omega - bias[None, :]) @ cayley(phi).T,
        imu_rotation=cayley(phi), imu_rotation_std=_rot_std(cov, 4 + 2 * n + model.n_bias, model.n_rot),
        weights=rob.weights, rejected_tracks=rob.rejected, track_residual=rob.track_stat,
    )


def _residual_fn(z, args):
    model, x0, scale = args
    return model.residuals(x0 + scale * z)


@eqx.filter_jit
def _fit_optimistix(model: ReprojectionModel, k0, image_size, max_steps: int, rtol: float, atol: float,
                    pixel_std=None):
    """The reference solver (``solver="optimistix"``, linear loss, frame-rate model):
    ``optx.LevenbergMarquardt`` on ``model.residuals`` in Jacobi-scaled variables
    (unit Jacobian columns at the start, so that its isotropic damping treats fx,
    bearings and bias alike), dense Jacobian; the covariance as :func:`_fit`'s."""
    import optimistix as optx

    k_start = rotation_guess(model, image_size) if k0 is None else k0
    x0 = model.pack(k_start, initial_bearings(k_start, model))
    col = jnp.sqrt(jnp.sum(model.jacobian(x0) ** 2, axis=0))
    scale = 1.0 / jnp.where(col > 0, col, 1.0)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    sol = optx.least_squares(_residual_fn, solver, jnp.zeros_like(x0), args=(model, x0, scale),
                             max_steps=max_steps, throw=False)
    x = x0 + scale * sol.value
    e = _frame_kernel(model)(x, model.mask.T.astype(x.dtype))[3]
    rob = _robust_state(e, model.mask, jnp.zeros(model.n_points, bool), "linear", 1.0, REJECT_MEDIAN, pixel_std,
                        4 + model.n_bias)
    return _frame_result(model, x, k_start, rob, "linear", 1.0, pixel_std, sol.stats["num_steps"], sol.result)


# ---------------------------------------------------------------------------------
# The fit with a gyro stream of its own: time offset, raw gyro, gyro noise


def _jacobi_inverse(a):
    d = jnp.sqrt(jnp.abs(jnp.diag(a)))
    d = jnp.where(d > 0, d, 1.0)
    chol = jax.scipy.linalg.cho_factor(a / (d[:, None] * d[None, :]))
    inv = jax.scipy.linalg.cho_solve(chol, jnp.eye(a.shape[0], dtype=a.dtype))
    return inv / (d[:, None] * d[None, :])


def _jacobi_solve(a, b):
    d = jnp.sqrt(jnp.abs(jnp.diag(a)))
    d = jnp.where(d > 0, d, 1.0)
    chol = jax.scipy.linalg.cho_factor(a / (d[:, None] * d[None, :]))
    return jax.scipy.linalg.cho_solve(chol, b / d) / d


class _LMState(eqx.Module):
    x: Array
    u: Array
    lam: Array
    cost: Array
    steps: Array
    converged: Array
    failed: Array
    schur: Array
    y_theta: Array
    chol: Array


def _lm(model, x, u, w, wg, noisy: bool, max_steps: int, tol=1e-12, lam0: float = 1e-4, obs_w=None):
    """Levenberg-Marquardt on -log L (:mod:`camobs_jax._gyro`). Without gyro noise
    over θ alone (u = the readings), damping λ·diag(H). With it over (θ, u): each step
    eliminates u exactly (Schur complement, Woodbury form) and damps the reduced
    system, S + λ·diag(S) (u is then solved given the θ step; its block is strongly
    convex through the gyro term). It stops when the predicted decrease of the damped
    Gauss-Newton model, times (1 + λ), is below ``tol``·cost (a minimum to that
    accuracy: converged), and fails when λ overflows 1e14 or a step is not finite
    (``converged``/``failed``; :func:`_lm_code`). The state
    keeps the last reduced system (S, Y_θ, K's factor) for the covariance.
    ``obs_w`` (T, N) weights each observation's pixel rows (robust IRLS; 0 drops it)."""
    u_meas = model.measured_u()
    p = x.shape[0]
    floor = 0.5 * w * 1e-18 * model.n_observations
    sw = None if obs_w is None else jnp.repeat(jnp.sqrt(obs_w).reshape(-1), 2)

    def weighted(r):
        return r if sw is None else r * sw

    def cost_of(xx, uu):
        r = weighted(model.residuals(xx, uu))
        c = 0.5 * w * jnp.sum(r**2)
        return c + 0.5 * wg * jnp.sum((u_meas - uu) ** 2) if noisy else c

    def step(st: _LMState):
        if noisy:
            lin = model.linearize(st.x, st.u, structured=True)
            if obs_w is not None:
                q = jnp.sqrt(obs_w)[..., None]
                lin = lin._replace(e=lin.e * q, jac=lin.jac * q[..., None], a=lin.a * q[..., None])
            el = eliminate(lin, u_meas - st.u, w, wg, cc=cct(lin, u.size, model.band), band=model.band)
            # A rejected or never observed track's bearing has all-zero rows and
            # columns in S (weight 0): unit diagonal there, so the solve exists
            # (its step is 0); the raw S is kept for the covariance.
            sch = el.schur
            su = _with_unit_diagonal(sch)
            dx = _jacobi_solve(su + st.lam * jnp.diag(jnp.diag(su)), el.rhs)
            du = (el.y[:, p] - el.y[:, :p] @ dx).reshape(st.u.shape)
            predicted = dx @ el.grad + du.reshape(-1) @ el.grad_u
            keep = (sch, el.y[:, :p], el.chol)
        else:
            loc = model.local_jacobian(st.x, st.u)
            e = model.residuals(st.x, st.u).reshape(model.pixels.shape)
            if obs_w is not None:
                q = jnp.sqrt(obs_w)[..., None]
                loc, e = loc * q[..., None], e * q
            blocks, gl = w * jnp.einsum("tnci,tncj->nij", loc, loc), w * jnp.einsum("tnci,tnc->ni", loc, e)
            dx = arrow_solve(blocks, gl, st.lam, model.n_rest)
            g = jnp.concatenate([gl[:, :4].sum(0), gl[:, 4:6].reshape(-1), gl[:, 6:].sum(0)])
            du = jnp.zeros_like(st.u)
            predicted = dx @ g
            keep = (st.schur, st.y_theta, st.chol)
        xn, un = st.x + dx, st.u + du
        cn = cost_of(xn, un)
        ok = jnp.isfinite(cn) & (cn <= st.cost)
        # A step rejected by rounding at the minimum ends the loop here instead of
        # raising λ without end; ``floor`` is the cost of a 1e-9 px rms misfit (the
        # round-off level of noise-free data).
        # λ overflowing (or a non-finite step) is a failure, not a minimum.
        converged = (1.0 + st.lam) * predicted <= tol * st.cost + floor
        failed = ~converged & ((st.lam > 1e14) | ~jnp.all(jnp.isfinite(dx)) | ~jnp.all(jnp.isfinite(du)))
        return _LMState(jnp.where(ok, xn, st.x), jnp.where(ok, un, st.u),
                        jnp.where(ok, jnp.maximum(st.lam / 5, 1e-12), st.lam * 8), jnp.where(ok, cn, st.cost),
                        st.steps + 1, converged, failed, *keep)

    n_k = 3 * (model.ts.shape[0] - 1) if noisy else 1
    st = _LMState(x, u, jnp.asarray(lam0), cost_of(x, u), jnp.asarray(0), jnp.asarray(False), jnp.asarray(False),
                  jnp.zeros((p, p), x.dtype), jnp.zeros((u.size if noisy else 1, p), x.dtype),
                  jnp.zeros((n_k, n_k), x.dtype))
    return jax.lax.while_loop(lambda s: ~(s.converged | s.failed) & (s.steps < max_steps), step, st)


def _covariance_pieces(st: _LMState, wg):
    """From the last reduced system of an LM run: Cov_θθ = S⁻¹ and the gyro
    redundancy r_g = wg·tr(Cov_uu), tr(Cov_uu) = tr(H_uu⁻¹) + tr(S⁻¹ Y_θᵀ Y_θ) (the
    share of the gyro readings the fit has used). Parameters without information
    (S's diagonal 0) get NaN rows and columns (:func:`_info_inverse`; they do not
    enter r_g: their columns of Y_θ are 0)."""
    cov = _jacobi_inverse(_with_unit_diagonal(st.schur))
    n_k = st.chol.shape[0]
    linv = jax.scipy.linalg.solve_triangular(st.chol, jnp.eye(n_k, dtype=st.chol.dtype), lower=True)
    tr_huu_inv = (st.u.size - n_k + jnp.sum(linv**2)) / wg
    tr_cov_uu = tr_huu_inv + jnp.sum(cov * (st.y_theta.T @ st.y_theta))
    return _blank_uninformed(cov, st.schur), wg * tr_cov_uu


@eqx.filter_jit
def _fit_general(model, k0, image_size, max_steps: int, pixel_std, gyro_std, noisy: bool,
                 estimate_gyro_std: bool, outer_steps: int, loss: str = "linear", c: float = 1.0,
                 rounds: int = DEFAULT_ROBUST_ROUNDS, reject: float = REJECT_MEDIAN, dist0=None, readout0=0.0):
    k_start = rotation_guess(model, image_size) if k0 is None else k0
    rejected0 = None
    if loss != "linear":
        k_start, rejected0 = consensus_start(model.rotations0, model, image_size, k_start)
    dist0 = jnp.zeros(model.n_dist) if dist0 is None else jnp.asarray(dist0, float)
    x = model.pack(k_start, initial_bearings(k_start, model, model.lens(k_start, dist0)), dist=dist0,
                   readout=readout0)
    m_obs = model.n_observations
    u = model.measured_u()
    n = model.n_points
    shape = model.pixels.shape
    robust = loss != "linear"

    def fit(xx, wt, _rejected, final):
        # θ with the gyro as exact: the whole fit without gyro noise, the start with it.
        st = _lm(model, xx, u, 1.0, 1.0, False, max_steps, jnp.where(final, 1e-14, ROUND_RTOL), 1e-3,
                 obs_w=wt if robust else None)
        return st.x, st.steps, _lm_code(st.converged, st.failed)

    def bearing_parts(xx):
        jb = model.local_jacobian(xx)[..., 4:6]   # (T, N, 2, 2): track n's own columns
        e = model.residuals(xx).reshape(shape)
        return jnp.einsum("tnci,tncj->nij", jb, jb), jnp.einsum("tnci,tnc->ni", jb, e)

    x, rob, steps, conv = _irls(
        x, fit, lambda xx: model.residuals(xx).reshape(shape),
        lambda xx, rej: _refit_bearings(xx, rej, bearing_parts, n),
        model.mask, loss, c, rounds, reject, pixel_std, model.n_params - 2 * n, rejected0)
    inlier = (model.mask & ~rob.rejected[None, :]) if robust else model.mask
    n_params = model.n_params - 2 * jnp.sum(~jnp.any(inlier, axis=0))
    m_in = 2 * jnp.sum(inlier)
    r = model.residuals(x)
    if robust:
        sigma2 = rob.scale**2
    else:
        sigma2 = (jnp.sum(r**2) / jnp.maximum(m_obs - model.n_params, 1) if pixel_std is None
                  else jnp.asarray(pixel_std, float) ** 2)
    if not noisy:
        loc = model.local_jacobian(x)

        def normal(j, w):
            return place_blocks(jnp.einsum("tnci,tn,tncj->nij", j, w, j), None, n, model.n_rest)

        if robust:
            cov = _robust_covariance(loc, r.reshape(shape), rob, loss, c, n_params, normal)
        else:
            cov = sigma2 * _info_inverse(normal(loc, model.mask.astype(loc.dtype)))
        sg2 = jnp.zeros((), x.dtype)
    else:
        sg2 = jnp.asarray(gyro_std, float) ** 2
        n_u, n_p = u.size, x.shape[0]
        # Variance components (Helmert / Förstner): fit at (σ², σ_g²), then set each to
        # SSR/(m - r) of its group (r its redundancy share), ``outer_steps`` times; the
        # result is that of the last fit, its covariance at the weights it used. With a
        # robust loss the pixel weights are the final IRLS weights (held) over σ̂², σ̂
        # the robust scale (not re-estimated: weighted residuals understate it).
        wt = rob.weights if robust else None
        n_outer = outer_steps if ((pixel_std is None and not robust) or estimate_gyro_std) else 1

        def outer(carry, _):
            x, u, sigma2, sg2, steps, _, _, _ = carry
            st = _lm(model, x, u, 1.0 / sigma2, 1.0 / sg2, True, max_steps, obs_w=wt)
            cov, r_g = _covariance_pieces(st, 1.0 / sg2)
            ssr_p = jnp.sum(model.residuals(st.x, st.u) ** 2)
            ssr_g = jnp.sum((model.measured_u() - st.u) ** 2)
            s2 = ssr_p / jnp.maximum(m_obs - (n_p + n_u - r_g), 1.0) if (pixel_std is None and not robust) \
                else sigma2
            g2 = ssr_g / jnp.maximum(n_u - r_g, 1.0) if estimate_gyro_std else sg2
            return (st.x, st.u, s2, g2, steps + st.steps, _lm_code(st.converged, st.failed), cov,
                    (sigma2, sg2)), None

        p = model.n_params
        carry = (x, u, sigma2, sg2, steps, conv, jnp.zeros((p, p), x.dtype), (sigma2, sg2))
        carry, _ = jax.lax.scan(outer, carry, None, length=n_outer)
        irls_code = conv
        x, u, _, _, steps, conv, cov, (sigma2, sg2) = carry
        conv = jnp.where((irls_code == LM_UNSETTLED) & (conv == LM_CONVERGED), LM_UNSETTLED, conv)
        r = model.residuals(x, u)
        if robust:   # the weights at the final θ, u (the rejected set held)
            held = rob.rejected
            rob = _robust_state(r.reshape(shape), model.mask, held, loss, c, reject, pixel_std, model.n_params - 2 * n)
            w = jnp.where(held[None, :] | ~model.mask, 0.0, robust_weights(rob.norm, loss, c))
            rob = rob._replace(weights=w, rejected=held)
    ssr = jnp.sum(jnp.where(inlier[..., None], r.reshape(shape), 0.0) ** 2)
    k, ab, bias, offset = model.unpack(x)
    phi = model.imu_phi(x)
    std = jnp.sqrt(jnp.diag(cov)[:4])
    result = judge(_lm_result(conv), k, std)
    zero = jnp.zeros((), x.dtype)
    var = jnp.diag(cov)
    i_dist = model.index("dist")
    return BatchResult(
        intrinsics=k, covariance=cov[:4, :4], std=std,
        bearings=model.bearings_at_reference(x, u), gyro_bias=bias, full_covariance=cov,
        residuals=r.reshape(shape), residual_rms=jnp.sqrt(ssr / jnp.maximum(m_in, 1)),
        noise_std=jnp.sqrt(sigma2), num_steps=steps, result=result, initial_intrinsics=k_start,
        gyro_bias_std=_bias_std(cov, 4 + 2 * n, model.n_bias), time_offset=offset,
        time_offset_std=jnp.sqrt(var[model.index("offset")]) if model.estimate_offset else zero,
        gyro_std=jnp.sqrt(sg2),
        gyro_rates=model.body_rates(u, bias, phi), weights=rob.weights, rejected_tracks=rob.rejected,
        track_residual=rob.track_stat, imu_rotation=cayley(phi),
        imu_rotation_std=_rot_std(cov, 4 + 2 * n + model.n_bias, model.n_rot),
        distortion=model.distortion(x), distortion_std=jnp.sqrt(var[i_dist : i_dist + model.n_dist]),
        readout=model.readout(x),
        readout_std=jnp.sqrt(var[model.index("readout")]) if model.estimate_readout else zero,
        distortion_model=model.lens.name,
    )


@eqx.filter_jit
def _build_general(tracks: Recording, stream, n_bias: int, estimate_offset: bool, substeps, offset0, n_rot=0,
                   lens=Pinhole, estimate_readout: bool = False):
    return GyroReprojectionModel.build(tracks.ts, tracks.pixels, tracks.mask, stream, n_bias=n_bias,
                                       estimate_offset=estimate_offset, substeps=substeps, offset0=offset0,
                                       n_rot=n_rot, lens=lens, estimate_readout=estimate_readout,
                                       height=float(tracks.image_size[1]))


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
    loss: str = "linear",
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
    throw: bool = True,
) -> BatchResult:
    r"""Maximum-likelihood intrinsics from tracks and gyro by Levenberg-Marquardt on
    the reprojection error (module docstring, and :mod:`camobs_jax._gyro` for the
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
      98 % efficiency at Gaussian noise). The result names the rejected tracks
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

    Solvers: without these options (``gyro_std``, ``estimate_time_offset``,
    ``initial_time_offset``, ``gyro_t``), a Levenberg-Marquardt on the frame-rate
    model whose normal equations are assembled track by track from an analytic
    Jacobian (the rotations integrated once), solved by a Jacobi-scaled Cholesky; it
    stops when the Gauss-Newton step's predicted decrease is below ``rtol``·cost or
    every step component is below ``atol + rtol·|x|``. With any of them, the
    Levenberg-Marquardt of :mod:`camobs_jax._gyro`'s model, stopped when the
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
    if not isinstance(loss, str) or loss not in LOSSES:
        raise CamobsInputError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    if not isinstance(robust_rounds, int) or isinstance(robust_rounds, bool) or robust_rounds < 1:
        raise CamobsInputError(f"robust_rounds must be an integer >= 1, got {robust_rounds!r}")
    _check_number("loss_c", loss_c)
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
    c = float(LOSS_C.get(loss, 1.0) if loss_c is None else loss_c)
    robust = dict(loss=loss, c=c, rounds=robust_rounds, reject=float(reject_threshold))
    noisy = estimate_gyro_std or not (gyro_std is None or (not is_traced(gyro_std) and float(gyro_std) == 0.0))
    offset_given = is_traced(initial_time_offset) or float(initial_time_offset) != 0.0
    if estimate_readout and noisy:
        raise CamobsInputError("estimate_readout (a rolling shutter) is fitted with the gyro taken as exact: "
                               "leave gyro_std unset (None or 0)")
    lensed = distortion != "none" or estimate_readout
    frame_rate = not (noisy or estimate_time_offset or gyro_t is not None or offset_given or lensed)
    if solver == "optimistix" and (loss != "linear" or not frame_rate or n_rot):
        raise CamobsInputError(
            'solver="optimistix" (the reference solver) takes the frame-rate model with loss="linear" only: '
            "no robust loss, gyro_std, estimate_time_offset, initial_time_offset or raw gyro stream "
            f"(got loss={loss!r}{'' if frame_rate else ' and a gyro-stream option'})")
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
    stream = stream_from_tracks(tracks) if gyro_t is None else gyro_stream(gyro_t, gyro, tracks.ts)
    n_bias = stream.n_axes if estimate_gyro_bias else 0
    model = _build_general(tracks, stream, n_bias, estimate_time_offset, substeps, initial_time_offset, n_rot,
                           lens, estimate_readout)
    sg0 = 1e-3 if estimate_gyro_std else (gyro_std if noisy else 0.0)
    res = _fit_general(model, k0, tracks.image_size, max_steps, pixel_std, sg0, noisy,
                       estimate_gyro_std, variance_steps, **robust, dist0=initial_distortion,
                       readout0=initial_readout)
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

