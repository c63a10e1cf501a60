r"""Reprojection with a gyro stream of its own: time offset, bias and gyro noise.

This is the measurement model of :mod:`camobs_jax._batch` generalised in three ways,
shared by the batch fit (:func:`calibrate_batch`) and the bound (:func:`crlb`).

**Gyro stream.** Samples :math:`\tilde\omega_j` at times :math:`s_j` (j = 0..G-1) on
the gyro clock, at any rate (the frame times themselves, or e.g. 200 Hz). Only the
measured axes (c = 2: ωx, ωy of a pan-tilt unit, ωz ≡ 0; or c = 3) carry noise and bias.

**Time offset.** Frame k was exposed at :math:`t_k + \delta` on the gyro clock. Its
camera rotation is :math:`Q_k = Q(t_k + \delta)`, with :math:`Q' = -[\omega]_\times Q`
and :math:`Q_0 = I` (the world frame is the camera at the first frame). Over each
frame interval it is integrated by RK4 (``substeps`` steps) on rates interpolated at
the stage times :math:`\tau = t_k + \delta + j h_k / (2S)` by the Lagrange polynomial
through the ``STENCIL`` = 6 samples around τ (three on each side; one-sided at the
ends; a τ beyond the stream, when |δ| pushes a frame past it, takes the end sample's
rate: polynomial extrapolation would amplify the gyro's noise a thousandfold). Interval k then
reads only the samples of a window :math:`[w_k, w_k + W)`.

**Bias and gyro noise.** The gyro reads :math:`\tilde\omega_j = u_j + n_j`,
:math:`n_j \sim N(0, \sigma_g^2 I_c)` white, where :math:`u_j = \omega(s_j) + b` is the
noise-free reading and b a constant bias. The rotations are built from the body rates
:math:`u_j - b`. With the gyro taken as exact (σ_g = 0) :math:`u = \tilde\omega`; with
gyro noise the :math:`u_j` are nuisance parameters, tied to the samples by the
residuals :math:`(\tilde\omega_j - u_j)/\sigma_g`.

**Pixels (eq 6).** Each track n is a static world direction :math:`d_n`, charted by
its normalised coordinates at its first observed frame :math:`r_n` under fixed chart
rotations :math:`\bar Q` (those of the starting point):
:math:`d_n = \bar Q_{r_n}^\top [a_n, b_n, 1]^\top`, and
:math:`p_{kn} = \pi(A\, Q_k d_n)`, :math:`\pi(m) = (m_x/m_z, m_y/m_z)`. Any fixed chart
gives the same bound on the intrinsics.

**Likelihood.** With white pixel noise σ on every observed coordinate,

.. math:: -\log L = \tfrac{1}{2\sigma^2}\sum_{k,n\ \mathrm{observed}} \|p^{obs}_{kn} - p_{kn}(\theta, u)\|^2
          + \tfrac{1}{2\sigma_g^2}\sum_j \|\tilde\omega_j - u_j\|^2,

θ = (fx, fy, u0, v0, a_1, b_1, …, a_N, b_N, [b], [δ]).

**Structure.** A right perturbation :math:`\Phi_i \to \Phi_i(I + [\xi_i]_\times)` of the
rotation increment of interval i moves every later frame by
:math:`Q_k \to Q_k (I + [\psi_k]_\times)` with :math:`\psi_k = \sum_{i<k} Q_i^\top \xi_i`,
and :math:`\xi_i = L_i\,\delta u_{[w_i, w_i+W)}` depends on the window only. So
:math:`\partial p_k / \partial u = A_k C_k` with :math:`A_k = \partial p_k/\partial\psi_k`
(2N×3) and :math:`C_k = \sum_{i<k} M_i`, :math:`M_i = Q_i^\top L_i` (3 × cW, banded).
The Gauss-Newton matrix over u is :math:`H_{uu} = \sigma^{-2} C^\top B C + \sigma_g^{-2} I`,
:math:`B = \mathrm{blockdiag}(A_k^\top A_k)`, and it is never formed: by Woodbury,

.. math:: H_{uu}^{-1} = \sigma_g^2 \left[I - \rho\, C^\top B^{1/2} K^{-1} B^{1/2} C\right],
          \quad K = I + \rho\, B^{1/2} C C^\top B^{1/2},\quad \rho = \sigma_g^2/\sigma^2,

where :math:`CC^\top` (3(T-1) square) is the double cumulative sum of the banded
:math:`M_i M_j^\top`. The cost of a solve is that of one 3(T-1) Cholesky factorisation,
whatever the gyro rate, and the nuisance is eliminated exactly (Schur complement) onto
θ."""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._camera import CameraModel, Pinhole
from .._errors import CamobsInputError
from .._imu import cayley
from .._interp import STENCIL, rates_at, stage_weights
from .._kinematics import chain_rotations, quaternion_increments, quaternion_multiply, rotate_vectors
from .._recording import Recording, is_traced

# ---------------------------------------------------------------------------------
# The gyro stream


class GyroStream(eqx.Module):
    """Gyro samples ``omega`` (G, 3) rad/s at times ``t`` (G,) s on the gyro clock;
    ``n_axes`` = c, the measured axes (2: ωz ≡ 0 is known, not measured; or 3)."""

    t: Float[Array, " G"]
    omega: Float[Array, "G 3"]
    n_axes: int = eqx.field(static=True, default=2)

    @property
    def n_samples(self) -> int:
        return self.t.shape[-1]


def stream_from_tracks(tracks: Recording) -> GyroStream:
    """The gyro samples carried by the recording at the frame times (``omega``)."""
    return GyroStream(tracks.ts, tracks.omega, 3 if tracks.has_omega_z else 2)


# Gyro log kept beyond the frames' span (s, each side, plus the start's |offset|).
GYRO_MARGIN = 0.25


def gyro_stream(gyro_t, gyro, ts=None, margin: float | None = None) -> GyroStream:
    """A validated raw gyro stream: ``gyro_t`` (G,) strictly increasing s, ``gyro``
    (G, 2) (ωx, ωy; ωz ≡ 0) or (G, 3), finite; with ``ts`` the frame times, the stream
    must cover them, and with ``margin`` (s) it is cut to the frames' span ± margin
    (and ``STENCIL`` samples more each side: the interpolation inside is unchanged).
    Raises :class:`CamobsInputError` naming the problem."""
    if is_traced(gyro_t, gyro):
        gyro_t, gyro = jnp.asarray(gyro_t, float), jnp.asarray(gyro, float)
        n_axes = gyro.shape[-1]
        if n_axes == 2:
            gyro = jnp.concatenate([gyro, jnp.zeros_like(gyro[..., :1])], axis=-1)
        return GyroStream(gyro_t, gyro, n_axes)
    try:
        gt = np.asarray(gyro_t, float)
        g = np.asarray(gyro, float)
    except (TypeError, ValueError) as err:
        raise CamobsInputError(f"gyro_t and gyro must be numeric arrays ({err})") from err
    if gt.ndim != 1:
        raise CamobsInputError(f"gyro_t must be 1-D (G,), got shape {gt.shape}")
    if g.ndim != 2 or g.shape[0] != gt.shape[0] or g.shape[1] not in (2, 3):
        raise CamobsInputError(f"gyro must have shape (G={gt.shape[0]}, 2) or (G={gt.shape[0]}, 3), got {g.shape}")
    if gt.shape[0] < STENCIL:
        raise CamobsInputError(f"too few gyro samples: {gt.shape[0]}, need at least {STENCIL}")
    if not np.all(np.isfinite(gt)):
        raise CamobsInputError(f"gyro_t is not finite at sample {int(np.nonzero(~np.isfinite(gt))[0][0])}")
    if not np.all(np.isfinite(g)):
        raise CamobsInputError(f"gyro is not finite at sample {int(np.nonzero(~np.all(np.isfinite(g), 1))[0][0])}")
    dt = np.diff(gt)
    if np.any(dt <= 0):
        j = int(np.nonzero(dt <= 0)[0][0]) + 1
        raise CamobsInputError(
            f"gyro_t is not strictly increasing: gyro_t[{j}] = {gt[j]:g} s follows gyro_t[{j - 1}] = {gt[j - 1]:g} s")
    if ts is not None and not is_traced(ts):
        ts = np.asarray(ts, float)
        if gt[0] > ts[0] + 1e-9 or gt[-1] < ts[-1] - 1e-9:
            raise CamobsInputError(
                f"the gyro log (t = {gt[0]:g}..{gt[-1]:g} s) does not cover the frames (t = {ts[0]:g}..{ts[-1]:g} s)")
    if margin is not None and ts is not None and not is_traced(ts):
        lo = max(int(np.searchsorted(gt, ts[0] - margin, side="left")) - STENCIL, 0)
        hi = min(int(np.searchsorted(gt, ts[-1] + margin, side="right")) + STENCIL, gt.shape[0])
        gt, g = gt[lo:hi], g[lo:hi]
    n_axes = g.shape[1]
    if n_axes == 2:
        g = np.concatenate([g, np.zeros((g.shape[0], 1))], axis=1)
    return GyroStream(jnp.asarray(gt), jnp.asarray(g), n_axes)


def window_size(n_frames: int, n_samples: int) -> int:
    """Static width W of the sample window one frame interval reads (from shapes: the
    stencil plus twice the mean samples per interval, plus one)."""
    per = math.ceil(n_samples / max(n_frames - 1, 1))
    return min(n_samples, STENCIL + 2 * per + 1)


def band_width(n_frames: int, n_samples: int, window: int) -> int:
    """Static number D of later intervals whose windows can overlap an interval's."""
    return max(1, min(n_frames - 2, math.ceil(window * (n_frames - 1) / n_samples) + 3))


def default_substeps(n_frames: int, n_samples: int) -> int:
    """RK4 steps per frame interval: 2, or enough that the stage points are no
    sparser than the gyro samples."""
    return max(2, math.ceil(n_samples / max(n_frames - 1, 1) / 2))


# ---------------------------------------------------------------------------------
# The model


class Linearization(NamedTuple):
    """The model's pieces at a point (see the module docstring): ``e`` (T, N, 2)
    observed - predicted (0 where missing), ``jac`` (T, N, 2, P) ∂p/∂θ, ``a`` (T, N, 2, 3)
    ∂p_k/∂ψ_k, ``m`` (T-1, 3, W·c) M_i, ``col`` (T-1, W·c) the u index of each column of
    M_i (u flattened sample-major), ``rotations`` (T, 3, 3)."""

    e: Float[Array, "T N 2"]
    jac: Float[Array, "T N 2 P"]
    a: Float[Array, "T N 2 3"]
    m: Float[Array, "I 3 WC"]
    col: Int[Array, "I WC"]
    rotations: Float[Array, "T 3 3"]
    n_rest: int = -1   # >= 0: ``jac`` is the per-track local Jacobian with this many trailing columns


class GyroReprojectionModel(eqx.Module):
    """The measurement model of the module docstring. Parameters
    ``x = [fx, fy, u0, v0, a_1, b_1, ..., a_N, b_N, bias (n_bias), φ (n_rot), δ (if
    estimate_offset)]``; the noise-free gyro readings ``u`` (G, c) are separate. With
    ``n_rot`` = 3 (a 3-axis gyro only) the body rates are C(φ) (u - b), C the Cayley
    rotation of :mod:`camobs_jax._imu`: the gyro's frame refined."""

    # The observations.
    ts: Float[Array, " T"]
    """Frame times (s, the frames' top rows on the camera clock)."""
    pixels: Float[Array, "T N 2"]
    mask: Bool[Array, "T N"]
    """The tracks' pixels (px) and where each is observed."""
    ref: Int[Array, " N"]
    """Each track's first observed frame r_n."""
    # The gyro stream and its discretisation (RK4 steps per frame, the window of
    # samples an interval reads, the band of intervals whose windows overlap).
    gyro: GyroStream
    substeps: int = eqx.field(static=True)
    window: int = eqx.field(static=True)
    band: int = eqx.field(static=True)
    # The starting point: the chart of the bearings, its rotations and offset.
    chart: Float[Array, "N 3 3"]
    rotations0: Float[Array, "T 3 3"]
    offset0: Float[Array, ""]
    # What is estimated besides the intrinsics and bearings, and the lens.
    n_bias: int = eqx.field(static=True)
    estimate_offset: bool = eqx.field(static=True)
    n_rot: int = eqx.field(static=True, default=0)
    lens: type[CameraModel] = eqx.field(static=True, default=Pinhole)
    estimate_readout: bool = eqx.field(static=True, default=False)
    height: float = eqx.field(static=True, default=1.0)

    @classmethod
    def build(cls, ts, pixels, mask, gyro: GyroStream, *, n_bias: int = 0, estimate_offset: bool = False,
              substeps: int | None = None, offset0=0.0, bias0=None, n_rot: int = 0,
              lens: type[CameraModel] = Pinhole, estimate_readout: bool = False, height: float = 1.0):
        """Chart rotations (and ``rotations0``) at u = the gyro readings, bias
        ``bias0`` (default 0) and offset ``offset0``. ``lens`` the camera model (its
        distortion coefficients estimated), ``estimate_readout`` a rolling shutter's
        readout time ρ over the image's ``height`` rows (px)."""
        n_t, n_s = ts.shape[-1], gyro.t.shape[-1]
        window = window_size(n_t, n_s)
        band = band_width(n_t, n_s, window)
        s = default_substeps(n_t, n_s) if substeps is None else int(substeps)
        ref = jnp.argmax(mask, axis=0)
        offset0 = jnp.asarray(offset0, float)
        self = cls(ts=ts, pixels=pixels, mask=mask, ref=ref, gyro=gyro, substeps=s, window=window, band=band,
                   chart=jnp.zeros((pixels.shape[-2], 3, 3)), rotations0=jnp.zeros((n_t, 3, 3)), offset0=offset0,
                   n_bias=n_bias, estimate_offset=estimate_offset, n_rot=n_rot, lens=lens,
                   estimate_readout=estimate_readout, height=float(height))
        bias = jnp.zeros(3) if bias0 is None else jnp.zeros(3).at[:3].set(jnp.asarray(bias0, float)[:3])
        rot = self.rotations(self.measured_u(), bias, offset0)
        return eqx.tree_at(lambda mm: (mm.chart, mm.rotations0), self, (rot[ref], rot))

    # -- sizes and packing ---------------------------------------------------------
    @property
    def n_points(self) -> int:
        return self.pixels.shape[-2]

    @property
    def n_axes(self) -> int:
        return self.gyro.n_axes

    @property
    def n_dist(self) -> int:
        return self.lens.n_distortion()

    @property
    def n_params(self) -> int:
        return 4 + 2 * self.n_points + self.n_rest

    def index(self, name: str) -> int:
        """Position in x of the first of ``bias``, ``rot``, ``offset``, ``dist`` or
        ``readout`` (the order of the parameters after the bearings)."""
        first = 4 + 2 * self.n_points
        for part, size in (("bias", self.n_bias), ("rot", self.n_rot), ("offset", int(self.estimate_offset)),
                           ("dist", self.n_dist), ("readout", int(self.estimate_readout))):
            if part == name:
                return first
            first += size
        raise KeyError(name)

    @property
    def n_nuisance(self) -> int:
        return self.gyro.n_samples * self.n_axes

    @property
    def n_observations(self) -> Int[Array, ""]:
        return 2 * jnp.sum(self.mask)

    def pack(self, k, bearings, bias=None, offset=None, phi=None, dist=None, readout=None) -> Float[Array, " P"]:
        parts = [jnp.asarray(k, float), jnp.asarray(bearings, float).reshape(-1)]
        if self.n_bias:
            parts.append(jnp.zeros(self.n_bias) if bias is None else jnp.asarray(bias, float)[: self.n_bias])
        if self.n_rot:
            parts.append(jnp.zeros(3) if phi is None else jnp.asarray(phi, float))
        if self.estimate_offset:
            parts.append(jnp.reshape(self.offset0 if offset is None else jnp.asarray(offset, float), (1,)))
        if self.n_dist:
            parts.append(jnp.zeros(self.n_dist) if dist is None else jnp.asarray(dist, float).reshape(self.n_dist))
        if self.estimate_readout:
            parts.append(jnp.zeros(1) if readout is None else jnp.reshape(jnp.asarray(readout, float), (1,)))
        return jnp.concatenate(parts)

    def unpack(self, x):
        """``(k (4,), bearings (N, 2), bias (3,), offset ())``."""
        n = self.n_points
        k, ab = x[:4], x[4 : 4 + 2 * n].reshape(n, 2)
        bias = jnp.zeros(3, x.dtype).at[: self.n_bias].set(x[4 + 2 * n : 4 + 2 * n + self.n_bias])
        offset = x[self.index("offset")] if self.estimate_offset else self.offset0
        return k, ab, bias, offset

    def distortion(self, x) -> Float[Array, " D"]:
        i = self.index("dist")
        return x[i : i + self.n_dist]

    def readout(self, x) -> Float[Array, ""]:
        """The rolling shutter's readout time ρ (s; 0 for a global shutter)."""
        return x[self.index("readout")] if self.estimate_readout else jnp.zeros((), x.dtype)

    def camera(self, x) -> CameraModel:
        return self.lens(x[:4], self.distortion(x))

    def imu_phi(self, x) -> Float[Array, "3"]:
        """The IMU rotation's parameters φ (0 when not estimated)."""
        first = 4 + 2 * self.n_points + self.n_bias
        return x[first : first + 3] if self.n_rot else jnp.zeros(3, x.dtype)

    def measured_u(self) -> Float[Array, "G c"]:
        return self.gyro.omega[:, : self.n_axes]

    # -- the model -----------------------------------------------------------------
    def body_rates(self, u, bias, phi=None) -> Float[Array, "G 3"]:
        """ω at the samples: u - b on the measured axes, the stream's ωz otherwise,
        turned by C(φ) when the IMU rotation is estimated."""
        rates = u - bias[None, : self.n_axes]
        if self.n_axes == 2:
            rates = jnp.concatenate([rates, self.gyro.omega[:, 2:]], axis=-1)
        if self.n_rot and phi is not None:
            rates = rates @ cayley(phi).T
        return rates

    def stage(self, offset):
        return stage_weights(self.ts, self.gyro.t, offset, self.substeps, self.window)

    def increments(self, rates, offset):
        w0, wts = self.stage(offset)
        win = rates[w0[:, None] + jnp.arange(self.window)[None, :]]
        stage = jnp.einsum("kjw,kwa->kja", wts, win)
        h = (self.ts[1:] - self.ts[:-1]) / self.substeps
        return quaternion_increments(jnp.transpose(stage, (2, 1, 0)), h).T, stage, h, w0, wts

    def rotations(self, u, bias, offset, phi=None) -> Float[Array, "T 3 3"]:
        phis = self.increments(self.body_rates(u, bias, phi), offset)[0]
        return chain_rotations(phis)

    def directions(self, ab) -> Float[Array, "N 3"]:
        m0 = jnp.concatenate([ab, jnp.ones_like(ab[:, :1])], axis=1)
        return jnp.einsum("nji,nj->ni", self.chart, m0)

    def shutter(self, x, u) -> Float[Array, "T N 3"] | None:
        r"""The rolling shutter's rotation vector per observation, or None for a global
        shutter. Row v of frame k is exposed τ = ρ v/H after the frame's top row (v
        the observed row), when the camera has turned on by
        :math:`\exp(-[\omega\tau]_\times)`; ω is the body rate at the interval's
        midpoint t_k + δ + τ/2 (exact to O(τ³)), from the stream's stencil."""
        if not self.estimate_readout:
            return None
        _, _, bias, offset = self.unpack(x)
        tau = self.readout(x) * jnp.where(self.mask, self.pixels[..., 1], 0.0) / self.height
        rates = rates_at(self.gyro.t, self.body_rates(u, bias, self.imu_phi(x)), self.ts[:, None] + offset + 0.5 * tau)
        return -rates * tau[..., None]

    def rays(self, x, rot, u) -> Float[Array, "T N 3"]:
        """Camera-frame rays of every track at every frame (rolling shutter applied)."""
        _, ab, _, _ = self.unpack(x)
        m = jnp.einsum("tij,nj->tni", rot, self.directions(ab))
        turn = self.shutter(x, u)
        return m if turn is None else rotate_vectors(turn, m)

    def predict(self, x, u=None) -> Float[Array, "T N 2"]:
        """Pixels p = camera.project(m) (eq 6 for the pinhole)."""
        k, ab, bias, offset = self.unpack(x)
        u = self.measured_u() if u is None else u
        rot = self.rotations(u, bias, offset, self.imu_phi(x))
        return self.camera(x).project(self.rays(x, rot, u))

    def _pixels_at(self, x, rot, u):
        return self.camera(x).project(self.rays(x, rot, u))

    def _split(self, x):
        g = 4 + 2 * self.n_points
        return x[:g], x[g:]

    def _predict_parts(self, geom, rest, u):
        return self.predict(jnp.concatenate([geom, rest]), u)

    def jacobian(self, x, u=None, rotations=None) -> Float[Array, "T N 2 P"]:
        """∂p/∂x, 0 where missing: the geometric columns (k, bearings) with the
        rotations held, the bias and offset columns through the rotation chain (so
        that only those few tangents run through it)."""
        u = self.measured_u() if u is None else u
        geom, rest = self._split(x)
        k, ab, bias, offset = self.unpack(x)
        rot = self.rotations(u, bias, offset, self.imu_phi(x)) if rotations is None else rotations
        jg = jax.jacfwd(lambda gg: self._pixels_at(jnp.concatenate([gg, jax.lax.stop_gradient(rest)]), rot, u))(geom)
        parts = [jg]
        if rest.shape[0]:
            parts.append(jax.jacfwd(lambda rr: self._predict_parts(jax.lax.stop_gradient(geom), rr, u))(rest))
        jac = jnp.concatenate(parts, axis=-1)
        return jnp.where(self.mask[..., None, None], jac, 0.0)

    def local_jacobian(self, x, u=None, rotations=None) -> Float[Array, "T N 2 L"]:
        """∂p/∂x in the structure of the problem, 0 where missing: for each
        observation the columns [fx, fy, u0, v0, a_n, b_n, rest...] of its own track n
        (L = 6 + the bias, IMU-rotation and offset parameters). Each bearing meets
        only its own track, so this is :meth:`jacobian` without its zeros: the normal
        equations cost O(T·N·L²) instead of O(T·N·P²) (:func:`place_blocks`). The
        intrinsics and bearing columns are analytic (the rotations held), the rest
        through the rotation chain."""
        u = self.measured_u() if u is None else u
        geom, rest = self._split(x)
        k, ab, bias, offset = self.unpack(x)
        rot = self.rotations(u, bias, offset, self.imu_phi(x)) if rotations is None else rotations
        m0 = jnp.einsum("tij,nj->tni", rot, self.directions(ab))
        turn = self.shutter(x, u)
        m = m0 if turn is None else rotate_vectors(turn, m0)
        cam = self.camera(x)
        # ∂p/∂m and ∂p/∂(k) per observation (autodiff of the lens, tiny 3 -> 2 maps).
        jm = jax.vmap(jax.vmap(cam.ray_jacobian))(m)   # (T, N, 2, 3)
        jk = jax.vmap(jax.vmap(lambda mm: jax.jacfwd(lambda kk: self.lens(kk, cam.dist).project(mm))(cam.k)))(m)
        # ∂d/∂(a, b) = chartᵀ e_(0, 1); ∂m = R_shutter Q_t ∂d.
        gt = jnp.einsum("tij,nkj->tnik", rot, self.chart[:, :2, :])   # (T, N, 3, 2)
        if turn is not None:
            gt = jnp.stack([rotate_vectors(turn, gt[..., 0]), rotate_vectors(turn, gt[..., 1])], axis=-1)
        loc = jnp.concatenate([jk, jnp.einsum("tnci,tnij->tncj", jm, gt)], axis=-1)
        if rest.shape[0]:
            jr = jax.jacfwd(lambda rr: self._predict_parts(jax.lax.stop_gradient(geom), rr, u))(rest)
            loc = jnp.concatenate([loc, jr], axis=-1)
        return jnp.where(self.mask[..., None, None], loc, 0.0)

    @property
    def n_rest(self) -> int:
        """Parameters after the bearings: bias, IMU rotation, offset, distortion, readout."""
        return self.n_bias + self.n_rot + int(self.estimate_offset) + self.n_dist + int(self.estimate_readout)

    def residuals(self, x, u=None) -> Float[Array, " R"]:
        r = jnp.where(self.mask[..., None], self.pixels - self.predict(x, u), 0.0)
        return r.reshape(-1)

    def bearings_at_reference(self, x, u=None) -> Float[Array, "N 2"]:
        """Normalised coordinates of each track at its reference frame under the
        rotations at (x, u) (the convention of :class:`ReprojectionModel`)."""
        k, ab, bias, offset = self.unpack(x)
        rot = self.rotations(self.measured_u() if u is None else u, bias, offset, self.imu_phi(x))
        m = jnp.einsum("nij,nj->ni", rot[self.ref], self.directions(ab))
        return m[:, :2] / m[:, 2:]

    # -- the structured linearisation ----------------------------------------------
    def linearize(self, x, u=None, structured: bool = False) -> Linearization:
        """The pieces of the module docstring at (x, u); ``jac`` the dense ∂p/∂θ, or
        with ``structured`` the per-track :meth:`local_jacobian` (``n_rest`` set)."""
        if self.estimate_readout:
            raise CamobsInputError("a rolling-shutter readout is not modelled with gyro noise yet: fit it with the "
                                   "gyro taken as exact (gyro_std None)")
        u = self.measured_u() if u is None else u
        k, ab, bias, offset = self.unpack(x)
        c = self.n_axes
        phi = self.imu_phi(x)
        rates = self.body_rates(u, bias, phi)
        phis, stage, h, w0, wts = self.increments(rates, offset)
        rot = chain_rotations(phis)
        d = self.directions(ab)
        pred = self._pixels_at(x, rot, u)
        mask = self.mask[..., None]
        e = jnp.where(mask, self.pixels - pred, 0.0)
        jac = self.local_jacobian(x, u, rot) if structured else self.jacobian(x, u, rot)

        cam = self.camera(x)

        def proj_psi(psi, qk, dn):
            return cam.project(qk @ (dn + jnp.cross(psi, dn)))

        a = jax.vmap(lambda qk: jax.vmap(lambda dn: jax.jacfwd(proj_psi)(jnp.zeros(3), qk, dn))(d))(rot)
        a = jnp.where(mask[..., None], a, 0.0)

        def xi_jac(st, hh):
            # Φ(q + dq) = Φ(q) R(1, ξ/2) with q ⊗ (1, ξ/2) = q + dq: ξ = 2 vec(q* ⊗ dq).
            q = quaternion_increments(st.T, hh)
            dq = jax.jacfwd(lambda s: quaternion_increments(s.T, hh))(st)  # (4, 2S+1, 3)
            prod = quaternion_multiply(q * jnp.array([1.0, -1.0, -1.0, -1.0]), dq)  # (4, 2S+1, 3)
            return 2.0 * jnp.moveaxis(prod[1:], 0, -1)  # (2S+1, 3 rate axis, 3 ξ)

        xj = jax.vmap(xi_jac)(stage, h)  # (T-1, 2S+1, 3(rate axis), 3(ξ))
        lmat = jnp.einsum("kjax,kjw->kxwa", xj, wts)  # (T-1, 3, W, 3): ∂ξ/∂(body rate)
        if self.n_rot:   # ∂(body rate)/∂u = C(φ)
            lmat = jnp.einsum("kxwa,ab->kxwb", lmat, cayley(phi))
        lmat = lmat[..., :c]  # (T-1, 3, W, c)
        mmat = jnp.einsum("kxy,kxwa->kywa", rot[:-1], lmat)  # Q_iᵀ L_i
        mmat = mmat.reshape(mmat.shape[0], 3, self.window * c)
        col = ((w0[:, None] + jnp.arange(self.window)[None, :])[:, :, None] * c
               + jnp.arange(c)[None, None, :]).reshape(w0.shape[0], -1)
        return Linearization(e, jac, a, mmat, col, rot, self.n_rest if structured else -1)


def remove_translation(y, mask):
    """Per frame and coordinate, subtract the mean over the observed points (0 where
    missing): the projection onto what the differences p_i - p_ref can see."""
    m = mask.astype(y.dtype).reshape(mask.shape + (1,) * (y.ndim - mask.ndim))
    mean = jnp.sum(m * y, axis=1, keepdims=True) / jnp.maximum(jnp.sum(m, axis=1, keepdims=True), 1.0)
    return m * (y - mean)
