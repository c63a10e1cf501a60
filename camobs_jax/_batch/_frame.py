"""The frame-rate reprojection model: rotations integrated once from the gyro at
the frame times, the closed-form start, and the structure-of-arrays kernels of its
Levenberg-Marquardt (the model of :mod:`camobs_jax._batch`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._camera import CameraModel, project, project_components
from .._errors import CamobsInputError
from .._imu import cayley
from .._interp import frame_stage_rates
from .._kinematics import chain_rotations, quaternion_increments
from .._recording import Recording
from ._gyro_model import GyroReprojectionModel
from ._lm import levenberg_marquardt
from ._normal import arrow_step

DEFAULT_SUBSTEPS = 2


# ---------------------------------------------------------------------------------
# Rotations from sampled rates (interpolated by :mod:`camobs_jax._interp`,
# integrated by :mod:`camobs_jax._kinematics`)


def interpolate_rates(
    ts: Float[ArrayLike, " T"], omega: Float[ArrayLike, "T 3"], substeps: int
) -> Float[Array, "T-1 R 3"]:
    """ω at the RK4 stage times t_k + j h_k / (2S), j = 0..2S, of every interval,
    by the quintic through the ``STENCIL`` = 6 samples nearest the interval
    (one-sided at the ends)."""
    n = ts.shape[0]
    if n < 2:
        raise CamobsInputError(f"need at least 2 gyro samples, got {n}")
    return jnp.transpose(jnp.stack(frame_stage_rates(ts, omega, substeps)), (2, 1, 0))


def rotations_from_rates(rates: Float[ArrayLike, "I R 3"], ts: Float[ArrayLike, " T"]) -> Float[Array, "T 3 3"]:
    """Q(t_k) from the rates at the RK4 stage times (see :func:`interpolate_rates`)."""
    return _rotations_soa(jnp.moveaxis(rates, -1, 0).swapaxes(1, 2), ts)


def _rotations_soa(rates: Float[ArrayLike, "3 R I"], ts: Float[ArrayLike, " T"]) -> Float[Array, "T 3 3"]:
    """:func:`rotations_from_rates` on the rates of :func:`~camobs_jax._interp.frame_stage_rates`
    (stacked): the increments in structure-of-arrays form (intervals minor: under
    vmap, per-interval 4-vectors would leave XLA a minor dimension of 4), then
    chained."""
    substeps = (rates.shape[1] - 1) // 2
    return chain_rotations(quaternion_increments(rates, (ts[1:] - ts[:-1]) / substeps).T)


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
    rates: Float[Array, "3 R I"]   # ω at the RK4 stage points, by axis (see frame_stage_rates)
    rotations0: Float[Array, "T 3 3"]
    n_bias: int = eqx.field(static=True)
    n_rot: int = eqx.field(static=True, default=0)

    @classmethod
    def from_tracks(cls, tracks: Recording, n_bias: int = 0, substeps: int = DEFAULT_SUBSTEPS, n_rot: int = 0):
        if tracks.ts.shape[0] < 2:
            raise CamobsInputError(f"need at least 2 gyro samples, got {tracks.ts.shape[0]}")
        rates = jnp.stack(frame_stage_rates(tracks.ts, tracks.omega, substeps))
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
        return project(k, jnp.einsum("tij,nj->tni", rot, d0))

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
    (pu, pv), (xn, yn), (fu, fv) = project_components(k, (m[..., 0], m[..., 1], m[..., 2]))
    e = jnp.where(model.mask[..., None], model.pixels - jnp.stack([pu, pv], axis=-1), 0.0)
    # ∂m/∂(a, b) = Q_t Q_refᵀ[:, :2]; then the projection's derivative.
    gt = jnp.einsum("tij,nkj->tnik", rot, g0[:, :2, :])
    du = fu[..., None] * (gt[..., 0, :] - xn[..., None] * gt[..., 2, :])
    dv = fv[..., None] * (gt[..., 1, :] - yn[..., None] * gt[..., 2, :])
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
    (pu, pv), (xn, yn), (fu, fv) = project_components(k, m)
    w = mask_w
    eu = jnp.where(w > 0, px[0] - pu, 0.0)
    ev = jnp.where(w > 0, px[1] - pv, 0.0)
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


def _frame_lm(model: ReprojectionModel, x, wt, max_steps: int, rtol, atol: float, lam0: float = 1e-5,
              rejected=None):
    """Levenberg-Marquardt (:func:`~._lm.levenberg_marquardt`) on ½ Σ wt·|e|² of the
    frame-rate model: normal equations assembled per track (:func:`_frame_kernel`),
    solved by :func:`~._normal.arrow_solve` (P = 4 + 2N unknowns), the residual and
    Jacobian at the trial point together. It stops when the Gauss-Newton step's
    predicted decrease is below ``rtol``·cost (+ the cost of a 1e-9 px rms misfit:
    the round-off level of noise-free data), or an accepted step's components are
    all below ``atol + rtol·|x|`` (both times 1 + λ). λ starts at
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
        return cost, (jnp.where(keep_h, blocks, 0.0), jnp.where(keep_g, gl, 0.0))

    # The system: the per-track blocks of the normal equations (arrow_solve).
    st = levenberg_marquardt(lin, arrow_step(nb, live), x, max_steps=max_steps, rtol=rtol, floor=floor, lam0=lam0,
                             xtol=(atol, rtol))
    return st.z, st.steps, st.code
