"""The gyro-stream reprojection model (time offset, raw gyro, gyro noise) against
independent constructions: the frame-rate model of the batch fit, exact rotations at
shifted times, and dense Jacobians and normal equations from ``jax.jacfwd``."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._batch import (
    GyroReprojectionModel,
    ReprojectionModel,
    apply_c,
    cct,
    eliminate,
    gyro_stream,
    huu_inverse_trace,
    marginal_bound,
    stream_from_tracks,
)
from camobs_jax._errors import CamobsInputError
from camobs_jax._simulate import frame_rotations

from .helpers import PAPER_K, PAPER_POINTS

PTS = np.asarray(PAPER_POINTS)
_build = eqx.filter_jit(GyroReprojectionModel.build, )


@pytest.fixture(scope="module")
def tracks():
    return (cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=1.0))).recording()


def _raw_stream(t0=-0.1, t1=1.1, rate=200.0, bias=(0.0, 0.0)):
    gt = jnp.arange(t0, t1, 1 / rate)
    return gt, jax.vmap(cj.PaperAngularVelocity())(gt)[:, :2] + jnp.asarray(bias)[None, :]


def test_frame_rate_stream_equals_batch_model(tracks):
    model = _build(tracks.ts, tracks.pixels, tracks.mask, stream_from_tracks(tracks))
    old = ReprojectionModel.from_tracks(tracks)
    x = model.pack(PAPER_K, PTS[:, :2] / PTS[:, 2:])
    new = eqx.filter_jit(lambda m, x: m.predict(x))(model, x)
    ref = eqx.filter_jit(lambda m, x: m.predict(x))(old, old.pack(PAPER_K, PTS[:, :2] / PTS[:, 2:]))
    np.testing.assert_allclose(np.asarray(new), np.asarray(ref), atol=1e-9)


def test_time_offset_and_bias_against_exact_rotations(tracks):
    """Frames at t_k + δ on the gyro clock, a 200 Hz gyro with a bias: the model's
    pixels equal the projection of exactly integrated rotations at the shifted times."""
    delta, bias = 0.015, np.array([0.01, -0.004])
    gt, g = _raw_stream(bias=bias)
    model = _build(tracks.ts, tracks.pixels, tracks.mask, gyro_stream(gt, g, tracks.ts),
                                        n_bias=2, estimate_offset=True)
    rot = frame_rotations(cj.PaperAngularVelocity(), tracks.ts + delta, substeps=16)
    # World directions of the model's chart equal to the true ones at t_0 + δ.
    d = PTS / np.linalg.norm(PTS, axis=1, keepdims=True)
    m_ref = jnp.einsum("nij,nj->ni", model.chart, d)
    x = model.pack(PAPER_K, m_ref[:, :2] / m_ref[:, 2:], bias, delta)
    m = jnp.einsum("tij,nj->tni", rot, d)
    truth = np.stack([PAPER_K[0] * m[..., 0] / m[..., 2] + PAPER_K[2], PAPER_K[1] * m[..., 1] / m[..., 2] + PAPER_K[3]], -1)
    pred, jac = eqx.filter_jit(lambda m, x: (m.predict(x), jax.jacfwd(m.predict)(x)[..., -1]))(model, x)
    np.testing.assert_allclose(np.asarray(pred), truth, atol=1e-7)
    # ... and its offset derivative is that of the exact pixels (central differences).
    h = 1e-5
    fd = []
    for s in (h, -h):
        r = frame_rotations(cj.PaperAngularVelocity(), tracks.ts + delta + s, substeps=16)
        mm = jnp.einsum("tij,nj->tni", r, d)
        fd.append(np.stack([PAPER_K[0] * mm[..., 0] / mm[..., 2], PAPER_K[1] * mm[..., 1] / mm[..., 2]], -1))
    fd = (fd[0] - fd[1]) / (2 * h)
    np.testing.assert_allclose(np.asarray(jac), fd, atol=1e-4 * np.max(np.abs(fd)))


@pytest.mark.parametrize("raw", [False, pytest.param(True, marks=pytest.mark.slow)])  # True: ~13 s more
def test_structured_elimination_equals_dense(tracks, raw):
    """∂p/∂u = A_k C_k, C Cᵀ, and the Schur complement of the Woodbury form against
    dense ``jax.jacfwd`` Jacobians and a dense solve, at a point with residuals."""
    if raw:
        gt, g = _raw_stream(bias=(0.01, 0.0))
        stream = gyro_stream(gt, g, tracks.ts)
    else:
        stream = stream_from_tracks(tracks)
    px = tracks.pixels + 0.3 * jax.random.normal(jax.random.PRNGKey(0), tracks.pixels.shape)
    model = _build(tracks.ts, px, tracks.mask, stream, n_bias=2, estimate_offset=True)
    ab = jnp.einsum("nij,nj->ni", model.chart, PTS)
    x = model.pack(PAPER_K, ab[:, :2] / ab[:, 2:], jnp.array([0.003, -0.002]), 0.004)
    u = model.measured_u() * 1.01
    w, wg = 1 / 0.3**2, 1 / 0.002**2

    @eqx.filter_jit
    def structured(model, x, u):
        lin = model.linearize(x, u)
        n_u = u.size
        cx = apply_c(lin, jnp.eye(n_u))
        js = jnp.concatenate([jnp.zeros((1,) + lin.a.shape[1:3] + (n_u,)), jnp.einsum("tnca,tau->tncu", lin.a[1:], cx)])
        el = eliminate(lin, model.measured_u() - u, w, wg, band=model.band)
        return lin, js, cx.reshape(-1, n_u), cct(lin, n_u, model.band), el, huu_inverse_trace(el)

    @eqx.filter_jit
    def dense(model, x, u, lin):
        ju = jax.jacfwd(lambda uu: model.predict(x, uu.reshape(u.shape)))(u.reshape(-1))
        ju = jnp.where(model.mask[..., None, None], ju, 0.0)
        jt, jud = lin.jac.reshape(-1, x.size), ju.reshape(-1, u.size)
        jall = jnp.concatenate([jt, jud], 1)
        hess = w * jall.T @ jall + jnp.diag(jnp.concatenate([jnp.zeros(x.size), wg * jnp.ones(u.size)]))
        gres = model.measured_u() - u
        g = jnp.concatenate([w * jt.T @ lin.e.reshape(-1), w * jud.T @ lin.e.reshape(-1) + wg * gres.reshape(-1)])
        return ju, hess, g

    lin, js, cst, cc, el, tr = structured(model, x, u)
    ju, hess, g = dense(model, x, u, lin)
    np.testing.assert_allclose(np.asarray(js), np.asarray(ju), atol=1e-12 * float(jnp.max(jnp.abs(ju))))
    np.testing.assert_allclose(np.asarray(cc), np.asarray(cst @ cst.T), atol=1e-14)
    p = x.size
    huu_inv = jnp.linalg.inv(hess[p:, p:])
    schur = hess[:p, :p] - hess[:p, p:] @ huu_inv @ hess[p:, :p]
    rhs = g[:p] - hess[:p, p:] @ huu_inv @ g[p:]
    np.testing.assert_allclose(np.asarray(el.schur), np.asarray(schur), rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(schur))))
    np.testing.assert_allclose(np.asarray(el.rhs), np.asarray(rhs), rtol=1e-8, atol=1e-9 * float(jnp.max(jnp.abs(rhs))))
    np.testing.assert_allclose(float(tr), float(jnp.trace(huu_inv)), rtol=1e-9)
    # The full Gauss-Newton step from the reduced system equals the dense one.
    step = jnp.linalg.solve(hess, g)
    dx = jnp.linalg.solve(el.schur, el.rhs)
    du = el.y[:, p] - el.y[:, :p] @ dx
    np.testing.assert_allclose(np.asarray(jnp.concatenate([dx, du])), np.asarray(step), rtol=1e-7,
                               atol=1e-9 * float(jnp.max(jnp.abs(step))))


def test_marginal_bound_on_singular_information():
    """A parameter with no information and one tied to a null direction get ∞; the
    rest get the inverse of the identifiable block, as if the others were absent."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(30, 3))
    f3 = a.T @ a
    full = np.zeros((6, 6))
    full[np.ix_([0, 1, 4], [0, 1, 4])] = f3  # 2, 3 no information; 5 no information
    zero = np.array([False, False, True, True, False, True])
    cov, std, ident, _ = marginal_bound(jnp.asarray(full), jnp.asarray(zero))
    ref = np.linalg.inv(f3)
    np.testing.assert_allclose(np.asarray(std[:2]), np.sqrt(np.diag(ref)[:2]), rtol=1e-10)
    assert np.all(np.isinf(np.asarray(std[2:]))) and np.asarray(ident).tolist() == [True, True, False, False]
    # A null direction that involves parameter 0 (not flagged as structural).
    b = np.concatenate([a, (a[:, 0] + a[:, 1])[:, None]], 1)  # column 3 = col0 + col1 → rank 3
    f4 = b.T @ b
    _, std, ident, _ = marginal_bound(jnp.asarray(f4), jnp.zeros(4, bool))
    std = np.asarray(std)
    assert np.all(np.isinf(std[[0, 1, 3]])) and np.isfinite(std[2])


def test_gyro_stream_errors(tracks):
    gt, g = _raw_stream()
    with pytest.raises(CamobsInputError, match="strictly increasing"):
        gyro_stream(np.asarray(gt)[::-1], g, tracks.ts)
    with pytest.raises(CamobsInputError, match="does not cover"):
        gyro_stream(gt[gt > 0.5], g[gt > 0.5], tracks.ts)
    with pytest.raises(CamobsInputError, match="shape"):
        gyro_stream(gt, g[:, :1], tracks.ts)
    with pytest.raises(CamobsInputError, match="not finite"):
        gyro_stream(gt, np.asarray(g).copy() * np.where(np.arange(len(gt)) == 3, np.nan, 1.0)[:, None], tracks.ts)
    with pytest.raises(CamobsInputError, match="too few"):
        gyro_stream(gt[:3], g[:3])
