"""The Cramér-Rao bound: Jacobian against finite differences, the Fisher identity,
and the properties a bound must have."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._batch import (
    GyroReprojectionModel,
    ReprojectionModel,
    gyro_stream,
    interpolate_rates,
    rotations_from_rates,
)
from camobs_jax._crlb import crlb, crlb_curve
from camobs_jax._errors import CamobsInputError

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


# ---------------------------------------------------------------------------------
# The differenced model, gyro noise, time offset, the bound against time

SHORT = 2.0


@pytest.fixture(scope="module")
def short_scene():
    sc = cj.paper_scenario(PAPER_POINTS, duration=SHORT)
    return sc, cj.simulate_truth(sc)


def _fd_jacobian(fn, x, steps):
    cols = []
    for j in range(x.shape[0]):
        e = np.zeros(x.shape[0])
        e[j] = steps[j]
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2 * steps[j]))
    return np.stack(cols, axis=-1)


def test_differences_against_finite_difference_fisher(short_scene):
    """The bound of y_i = p_i - p_1 with noise σ² D Dᵀ: its Fisher matrix from central
    differences of the batch model's pixels; F_full = F_diff + F_centroid; an unknown
    image translation per frame gives the same information; u0, v0 get ∞."""
    sc, truth = short_scene
    model = ReprojectionModel.from_tracks(truth.recording())
    pts = np.asarray(PAPER_POINTS)
    x = np.asarray(model.pack(PAPER_K, pts[:, :2] / pts[:, 2:]))
    predict = eqx.filter_jit(lambda m, z: m.predict(z))
    steps = np.concatenate([np.full(4, 1e-3), np.full(8, 1e-6)])
    jp = _fd_jacobian(lambda z: predict(model, jnp.asarray(z)), x, steps)  # (T, N, 2, P)
    n = pts.shape[0]
    dmat = np.concatenate([-np.ones((n - 1, 1)), np.eye(n - 1)], axis=1)
    wdiff = np.linalg.inv(SIGMA**2 * dmat @ dmat.T)
    jy = np.einsum("in,tncp->ticp", dmat, jp)
    f_fd = np.einsum("ticp,ij,tjcq->pq", jy, wdiff, jy)
    bound = crlb(sc, SIGMA, model="differences")
    fisher = np.asarray(bound.fisher)
    np.testing.assert_allclose(fisher, f_fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(f_fd)))
    std = np.asarray(bound.std)
    assert np.asarray(bound.identifiable).tolist() == [True, True, False, False]
    assert np.all(np.isinf(std[2:])) and np.all(np.isfinite(std[:2]))
    # The bound on (fx, fy) is that of the information with u0, v0 removed.
    keep = [0, 1] + list(range(4, 12))
    ref = np.sqrt(np.diag(np.linalg.inv(f_fd[np.ix_(keep, keep)]))[:2])
    np.testing.assert_allclose(std[:2], ref, rtol=1e-5)
    full = crlb(sc, SIGMA)
    assert np.all(std[:2] > 10 * np.asarray(full.std[:2]))
    # F_full = F_diff + F_centroid (centroid noise σ²/N per coordinate).
    jc = jp.mean(axis=1)
    f_c = n / SIGMA**2 * np.einsum("tcp,tcq->pq", jc, jc)
    np.testing.assert_allclose(np.asarray(full.fisher), f_fd + f_c, rtol=1e-6,
                               atol=1e-7 * np.max(np.abs(f_c)))
    # An unknown translation per frame (2 per frame, marginalised) instead of differences.
    n_t = jp.shape[0]
    jt = np.zeros((n_t, n, 2, 2 * n_t))
    for t in range(n_t):
        jt[t, :, 0, 2 * t] = jt[t, :, 1, 2 * t + 1] = 1.0
    jall = np.concatenate([jp, jt], axis=-1).reshape(-1, 12 + 2 * n_t)
    h = jall.T @ jall / SIGMA**2
    schur = h[:12, :12] - h[:12, 12:] @ np.linalg.solve(h[12:, 12:], h[12:, :12])
    np.testing.assert_allclose(schur, f_fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(f_fd)))


def _dense_gyro_noise_bound(truth, sigma, sigma_g, with_bias):
    """Independent dense construction: the true gyro samples (T, 2) as nuisance
    parameters with information I/σ_g², rotations by the batch model's interpolation
    and RK4 (``_batch``), bearings at frame 0, Fisher by ``jax.jacfwd``, inverted."""
    tracks = truth.recording()
    n_t = tracks.ts.shape[0]
    pts = jnp.asarray(PAPER_POINTS)
    nb = 2 if with_bias else 0

    def pred(z):
        k, ab, b, w = z[:4], z[4:12].reshape(4, 2), z[12 : 12 + nb], z[12 + nb :].reshape(n_t, 2)
        rates = w - (b[None, :] if with_bias else 0.0)
        om = jnp.concatenate([rates, jnp.zeros((n_t, 1))], 1)
        rot = rotations_from_rates(interpolate_rates(tracks.ts, om, 2), tracks.ts)
        m = jnp.einsum("tij,nj->tni", rot, jnp.concatenate([ab, jnp.ones((4, 1))], 1))
        return jnp.stack([k[0] * m[..., 0] / m[..., 2] + k[2], k[1] * m[..., 1] / m[..., 2] + k[3]], -1).reshape(-1)

    z = jnp.concatenate([jnp.asarray(PAPER_K), (pts[:, :2] / pts[:, 2:]).reshape(-1), jnp.zeros(nb),
                         tracks.omega[:, :2].reshape(-1)])
    jac = jax.jit(jax.jacfwd(pred))(z)
    f = jac.T @ jac / sigma**2
    f = f.at[12 + nb :, 12 + nb :].add(jnp.eye(2 * n_t) / sigma_g**2)
    return np.sqrt(np.diag(np.linalg.inv(np.asarray(f)))[:4])


@pytest.mark.slow
@pytest.mark.parametrize("with_bias", [False, True])
def test_gyro_noise_bound_against_dense_construction(short_scene, with_bias):
    sc, truth = short_scene
    sigma_g = 0.002
    bound = crlb(sc, SIGMA, gyro_std=sigma_g, estimate_gyro_bias=with_bias)
    ref = _dense_gyro_noise_bound(truth, SIGMA, sigma_g, with_bias)
    np.testing.assert_allclose(np.asarray(bound.std), ref, rtol=1e-6)
    exact = np.asarray(crlb(sc, SIGMA, estimate_gyro_bias=with_bias).std)
    assert np.all(np.asarray(bound.std) > exact) and np.asarray(bound.std)[1] > 2 * exact[1]


def test_reduces_to_the_exact_gyro_bound(short_scene):
    sc, _ = short_scene
    old = np.asarray(crlb(sc, SIGMA).std)
    # The general path (here through times=) with gyro_std = 0 is the old bound ...
    zero = crlb(sc, SIGMA, gyro_std=0.0, times=[SHORT])
    np.testing.assert_allclose(np.asarray(zero.std), old, rtol=1e-8)
    # ... and the gyro-noise bound tends to it continuously.
    tiny = np.asarray(crlb(sc, SIGMA, gyro_std=1e-7).std)
    np.testing.assert_allclose(tiny, old, rtol=1e-4)
    assert np.all(tiny >= old * (1 - 1e-9))


@pytest.mark.parametrize("options", [{}, {"model": "differences"}, {"gyro_std": 0.002, "estimate_gyro_bias": True}])
def test_curve_is_monotone_and_ends_at_the_bound(short_scene, options):
    sc, _ = short_scene
    times = np.linspace(0.4, SHORT, 9)
    res = crlb(sc, SIGMA, times=times, **options)
    std = np.asarray(res.curve.std)
    assert std.shape == (9, 4) and np.asarray(res.curve.covariance).shape == (9, 4, 4)
    fin = np.isfinite(std)
    assert np.all(fin[:, :2]) and (np.all(fin) or options.get("model") == "differences")
    with np.errstate(invalid="ignore"):
        assert np.all(np.where(fin[1:], std[1:] <= std[:-1] * (1 + 1e-9), True))
    assert np.all(std[0, :2] > 2 * std[-1, :2])
    np.testing.assert_allclose(std[-1], np.asarray(res.std), rtol=1e-10)
    if not options:
        # The bound for the data up to t is that of a run that ends at t (up to the
        # gyro interpolation at the end of the shorter record).
        short = np.asarray(crlb(cj.paper_scenario(PAPER_POINTS, duration=1.0), SIGMA).std)
        np.testing.assert_allclose(np.asarray(crlb_curve(sc, SIGMA, [1.0]).std)[0], short, rtol=1e-6)


@pytest.mark.slow
def test_time_offset_and_bias_with_a_raw_gyro_stream(short_scene):
    """Tracks with a 200 Hz gyro: the bound with bias, offset and gyro noise as
    nuisances equals the dense inverse of the model's Fisher matrix over (x, u), and
    each nuisance raises the bound."""
    sc, truth = short_scene
    tracks = truth.recording()
    gt = jnp.arange(-0.05, SHORT + 0.05, 1 / 200)
    g = jax.vmap(sc.omega)(gt)[:, :2]
    sigma_g = 0.004
    opts = dict(intrinsics=PAPER_K, gyro_t=gt, gyro=g)
    plain = np.asarray(crlb(tracks, SIGMA, **opts).std)
    off = crlb(tracks, SIGMA, estimate_time_offset=True, **opts)
    noisy = crlb(tracks, SIGMA, estimate_time_offset=True, estimate_gyro_bias=True, gyro_std=sigma_g, **opts)
    assert np.all(np.asarray(off.std) >= plain * (1 - 1e-9)) and np.any(np.asarray(off.std) > 1.001 * plain)
    assert np.all(np.asarray(noisy.std) > np.asarray(off.std))
    # The raw stream at the frame clock gives the frame-rate bound's neighbourhood.
    frame = np.asarray(crlb(sc, SIGMA).std)
    np.testing.assert_allclose(plain, frame, rtol=0.02)

    model = eqx.filter_jit(lambda *a: GyroReprojectionModel.build(*a, n_bias=2, estimate_offset=True))(
        tracks.ts, tracks.pixels, tracks.mask, gyro_stream(gt, g, tracks.ts))
    x = jnp.asarray(noisy.parameters)
    u = model.measured_u()

    @eqx.filter_jit
    def dense(model, x, u):
        fn = lambda z: jnp.where(model.mask[..., None], model.predict(z[: x.size], z[x.size :].reshape(u.shape)), 0.0)
        jac = jax.jacfwd(fn)(jnp.concatenate([x, u.reshape(-1)])).reshape(-1, x.size + u.size)
        f = jac.T @ jac / SIGMA**2
        return f.at[x.size :, x.size :].add(jnp.eye(u.size) / sigma_g**2)

    f = np.asarray(dense(model, x, u))
    ref = np.sqrt(np.diag(np.linalg.inv(f))[:4])
    np.testing.assert_allclose(np.asarray(noisy.std), ref, rtol=1e-6)


def test_crlb_bad_options(short_scene):
    sc, truth = short_scene
    with pytest.raises(CamobsInputError, match="model must be"):
        crlb(sc, SIGMA, model="diff")
    with pytest.raises(CamobsInputError, match="gyro_std"):
        crlb(sc, SIGMA, gyro_std=-1.0)
    with pytest.raises(CamobsInputError, match="pixel_std"):
        crlb(sc, 0.0)
    with pytest.raises(CamobsInputError, match="times"):
        crlb(sc, SIGMA, times=[[1.0]])
    with pytest.raises(CamobsInputError, match="gyro_t and gyro"):
        crlb(truth.recording(), SIGMA, intrinsics=PAPER_K, gyro_t=truth.ts)
    with pytest.raises(CamobsInputError, match="intrinsics"):
        crlb(truth.recording(), SIGMA, intrinsics=[1.0, 2.0])


@pytest.mark.slow
def test_notes_numbers_for_the_paper_scene():
    """The prototype's numbers in the notes (paper scene, σ = 0.316 px, 30 fps)."""
    sc = cj.paper_scenario(PAPER_POINTS, duration=10.0)
    times = [1.0, 2.0, 5.0, 10.0]
    full = np.asarray(crlb(sc, SIGMA, times=times).curve.std)
    diff = np.asarray(crlb(sc, SIGMA, times=times, model="differences").curve.std)
    gyro = np.asarray(crlb(sc, SIGMA, times=[2.0, 10.0], gyro_std=0.002).curve.std)
    np.testing.assert_allclose(full, [[1.22, 3.65, 5.93, 10.4], [0.466, 0.958, 1.96, 2.98],
                                      [0.267, 0.289, 0.912, 0.918], [0.190, 0.215, 0.652, 0.684]], rtol=0.01)
    np.testing.assert_allclose(diff[:, :2], [[133, 525], [39.1, 70.5], [23.6, 20.9], [15.8, 14.5]], rtol=0.01)
    assert np.all(np.isinf(diff[:, 2:]))
    np.testing.assert_allclose(gyro, [[2.25, 3.88, 2.0, 3.0], [1.0, 1.58, 0.75, 0.79]], rtol=0.01)
