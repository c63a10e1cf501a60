"""The Cramér-Rao bound: Jacobian against finite differences, the Fisher identity,
and the properties a bound must have."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax._batch import ReprojectionModel
from camobs_jax._crlb import crlb

from .helpers import PAPER_K, PAPER_POINTS
from .test_io import PAPER5

SIGMA = 0.316


def _paper(points=PAPER_POINTS):
    return cj.paper_scenario(points, n_points=len(points), duration=5.0)


def _model_and_truth(points=PAPER_POINTS, n_bias=0):
    truth = cj.simulate_truth(_paper(points))
    model = ReprojectionModel.from_tracks(truth.recording(), n_bias)
    pts = np.asarray(points)
    x = model.pack(PAPER_K, pts[:, :2] / pts[:, 2:], jnp.zeros(3))
    return model, x


def test_jacobian_matches_finite_differences():
    model, x = _model_and_truth(n_bias=2)
    jac = np.asarray(model.jacobian(x))
    steps = np.concatenate([np.full(4, 1e-3), np.full(8, 1e-6), np.full(2, 1e-6)])
    for j in range(x.shape[0]):
        e = jnp.zeros_like(x).at[j].set(steps[j])
        fd = (np.asarray(model.residuals(x + e)) - np.asarray(model.residuals(x - e))) / (2 * steps[j])
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))


def test_fisher_identity():
    """F = JᵀJ/σ² is both the expected Hessian of the negative log-likelihood (exact
    at zero residual) and the covariance of the score."""
    model, x = _model_and_truth()
    bound = crlb(_paper(), SIGMA)
    fisher = np.asarray(bound.fisher)

    def nll(x, pixels):
        m = eqx.tree_at(lambda mm: mm.pixels, model, pixels)
        return 0.5 * jnp.sum(m.residuals(x) ** 2) / SIGMA**2

    hess = np.asarray(jax.hessian(nll)(x, model.pixels))
    np.testing.assert_allclose(hess, fisher, rtol=1e-8, atol=1e-8 * np.max(np.abs(fisher)))

    noise = SIGMA * jax.random.normal(jax.random.PRNGKey(0), (2000,) + model.pixels.shape)
    scores = jax.vmap(lambda n: -jax.grad(nll)(x, model.pixels + n))(noise)
    emp = np.asarray(jnp.einsum("si,sj->ij", scores, scores) / scores.shape[0])
    # 2000 draws: each diagonal entry to ~3 % (1σ).
    np.testing.assert_allclose(np.diag(emp) / np.diag(fisher), 1.0, atol=0.12)


def test_scenario_and_tracks_paths_agree():
    sc = _paper()
    a = crlb(sc, SIGMA)
    b = crlb((cj.simulate_truth(sc)).recording(), SIGMA, intrinsics=PAPER_K)
    np.testing.assert_allclose(np.asarray(a.covariance), np.asarray(b.covariance), rtol=1e-8)
    assert a.covariance.shape == (4, 4) and a.fisher.shape == (12, 12)


def test_bound_properties():
    sc = _paper()
    base = np.asarray(crlb(sc, SIGMA).std)
    # Linear in the pixel noise.
    np.testing.assert_allclose(np.asarray(crlb(sc, 1.0).std) * SIGMA, base, rtol=1e-10)
    # An unknown gyro bias (a nuisance) can only raise the bound.
    with_bias = np.asarray(crlb(sc, SIGMA, estimate_gyro_bias=True).std)
    assert np.all(with_bias >= base * (1 - 1e-9)) and np.any(with_bias > 1.01 * base)
    # One more track (with its own bearing) can only lower it.
    five = np.asarray(crlb(_paper(PAPER5), SIGMA).std)
    assert np.all(five <= base * (1 + 1e-9)) and np.any(five < 0.99 * base)
    # A shorter run carries less information.
    short = cj.paper_scenario(PAPER_POINTS, duration=2.5)
    assert np.all(np.asarray(crlb(short, SIGMA).std) > base)


def test_vmap_over_scenes():
    sc = _paper()
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    pts, ok = eqx.filter_vmap(lambda k: cj.random_scene(k, sc, 4))(keys)
    assert bool(jnp.all(ok))
    scenes = eqx.filter_vmap(lambda p: eqx.tree_at(lambda s: s.points, sc, p))(pts)
    stds = eqx.filter_vmap(lambda s: crlb(s, SIGMA).std)(scenes)
    for i in range(2):
        one = crlb(eqx.tree_at(lambda s: s.points, sc, pts[i]), SIGMA).std
        np.testing.assert_allclose(np.asarray(stds[i]), np.asarray(one), rtol=1e-8)
