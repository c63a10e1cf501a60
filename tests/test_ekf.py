"""The pixel EKF (beyond the paper): a plain NumPy reference of its equations, the
two drivers with discrete updates, late and lost tracks, convergence, the gyro-noise
density, options."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._scan_driver import scan_states

from ._numpy_rk4 import rk4_frames, sample
from .helpers import PAPER_GUESS, PAPER_K, PAPER_POINTS, tree_allclose

SIGMA = 0.316


@pytest.fixture(scope="module")
def truth():
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=2.0))


@pytest.fixture(scope="module")
def truth5():
    """The paper scene plus a fifth point (Assumption 1 must hold at frame 0 without it)."""
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS + [[0.25, 0.15, 3.2]], duration=2.0))


@pytest.fixture(scope="module")
def guess():
    return jnp.asarray(PAPER_GUESS)


# ---------------------------------------------------------------------------------
# NumPy reference, written from the equations (normalised-coordinate form of eq 9
# with v = 0, Jacobians by hand, Joseph update on the observed rows only)


def _np_rates(p, k, w):
    """ṗ and ∂ṗ/∂p (2x2), ∂ṗ/∂k (2x4), ∂ṗ/∂ω (2x3) for one point."""
    fx, fy, u0, v0 = k
    wx, wy, wz = w
    dx, dy = p[0] - u0, p[1] - v0
    x, y = dx / fx, dy / fy
    # normalised image motion of a rotating camera: ẋ = xy ωx - (1+x²) ωy + y ωz, ...
    rate = np.array([fx * (x * y * wx - (1 + x * x) * wy + y * wz),
                     fy * ((1 + y * y) * wx - x * y * wy - x * wz)])
    jp = np.array([[dy * wx / fy - 2 * dx * wy / fx, dx * wx / fy + fx * wz / fy],
                   [-dy * wy / fx - fy * wz / fx, 2 * dy * wx / fy - dx * wy / fx]])
    dfx = np.array([-(1 - dx * dx / fx**2) * wy + dy * wz / fy, dx * dy * wy / fx**2 + fy * dx * wz / fx**2])
    dfy = np.array([-dx * dy * wx / fy**2 - fx * dy * wz / fy**2, (1 - dy * dy / fy**2) * wx - dx * wz / fx])
    jk = np.stack([dfx, dfy, -jp[:, 0], -jp[:, 1]], axis=1)
    jw = np.array([[dx * dy / fy, -(fx + dx * dx / fx), fx * dy / fy],
                   [fy + dy * dy / fy, -dx * dy / fx, -fy * dx / fx]])
    return rate, jp, jk, jw


def _np_ekf(ts, pixels, omega, mask, k0, opts, substeps=10):
    """Mean and covariance at every frame, and the active flags."""
    n = pixels.shape[1]
    bias = opts["estimate_bias"]
    m = 2 * n + (7 if bias else 4)
    sp2 = np.broadcast_to(np.asarray(opts["pixel_std"], float) ** 2, (n, 2)).ravel()   # per row
    off2 = opts.get("start_offset", 0.0) ** 2
    n_axes = omega.shape[1]
    q_w = opts["gyro_std"] ** 2 * opts["sample_period"] * np.array([1, 1, 1 if n_axes == 3 else 0])
    q_rw = np.concatenate([np.asarray(opts["intrinsics_walk"]) ** 2] + ([np.asarray(opts["bias_walk"]) ** 2]
                                                                         if bias else []))
    active = mask[0].copy()
    x = np.concatenate([np.where(mask[0][:, None], pixels[0], k0[2:]).ravel(), k0] + ([np.zeros(3)] if bias else []))
    var = np.concatenate([sp2 + off2, np.asarray(opts["intrinsics_prior_std"]) ** 2]
                         + ([np.asarray(opts["bias_prior_std"]) ** 2] if bias else []))
    cov = np.diag(var)

    def f(t, z):
        mean, p = z[:m], z[m:].reshape(m, m)
        w = sample(ts, omega, t)
        w = np.concatenate([w, [0.0]]) if w.shape[0] == 2 else w
        k = mean[2 * n : 2 * n + 4]
        if bias:
            w = w - mean[2 * n + 4 :]
        F = np.zeros((m, m))
        G = np.zeros((m, 3))
        dmean = np.zeros(m)
        for i in range(n):
            if not active[i]:
                continue
            rate, jp, jk, jw = _np_rates(mean[2 * i : 2 * i + 2], k, w)
            r = slice(2 * i, 2 * i + 2)
            dmean[r] = rate
            F[r, r] = jp
            F[r, 2 * n : 2 * n + 4] = jk
            if bias:
                F[r, 2 * n + 4 :] = -jw
            G[r] = jw
        dp = F @ p + p @ F.T + G @ np.diag(q_w) @ G.T
        dp[2 * n + 4 :, 2 * n + 4 :] += np.diag(q_rw[4:])
        return np.concatenate([dmean, dp.ravel()])

    means, covs, acts = [x], [cov], [active.copy()]
    for j in range(len(ts) - 1):
        z = rk4_frames(ts[j : j + 2], f, np.concatenate([x, cov.ravel()]), substeps)[-1]
        x, cov = z[:m], z[m:].reshape(m, m)
        B = np.zeros((m, 4))          # the intrinsics' walk over the interval moves the pixels: p_i = K m_i
        B[2 * n : 2 * n + 4] = np.eye(4)
        k = x[2 * n : 2 * n + 4]
        for i in np.nonzero(active)[0]:
            B[2 * i : 2 * i + 2] = [[(x[2 * i] - k[2]) / k[0], 0, 1, 0], [0, (x[2 * i + 1] - k[3]) / k[1], 0, 1]]
        cov = cov + opts["sample_period"] * B @ np.diag(q_rw[:4]) @ B.T
        obs = np.nonzero(mask[j + 1] & active)[0]
        rows = np.concatenate([[2 * i, 2 * i + 1] for i in obs]).astype(int) if len(obs) else np.zeros(0, int)
        if len(rows):
            H = np.eye(m)[rows]
            R = np.diag(sp2[rows])
            S = H @ cov @ H.T + R
            K = cov @ H.T @ np.linalg.inv(S)
            x = x + K @ (pixels[j + 1].ravel()[rows] - H @ x)
            A = np.eye(m) - K @ H
            cov = A @ cov @ A.T + K @ R @ K.T
        for i in np.nonzero(mask[j + 1] & ~active)[0]:
            r = [2 * i, 2 * i + 1]
            x[r] = pixels[j + 1, i]
            cov[r, :] = 0.0
            cov[:, r] = 0.0
            cov[r, r] = sp2[r]
            active[i] = True
        means.append(x.copy())
        covs.append(cov.copy())
        acts.append(active.copy())
    return np.array(means), np.array(covs), np.array(acts)


def _with_mask(meas, mask):
    mask = jnp.asarray(mask)
    pixels = jnp.where(mask[..., None], meas.pixels, jnp.nan)   # missing pixels must not matter
    return eqx.tree_at(lambda m: (m.mask, m.pixels), meas, (mask, pixels))


def _dropouts(meas, member):
    mask = np.array(meas.mask)
    if member == 0:
        mask[:12, 4] = False      # track 5 appears late (frame 12)
        mask[20:35, 0] = False    # point 1 lost for half a second
        mask[30:40, 3] = False    # overlapping loss of track 4
        mask[45, :] = False       # a frame with no track at all
    else:
        mask[:3, 4] = False       # track 5 appears at frame 3
        mask[40:50, 1] = False
    return _with_mask(meas, mask)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


SHARED = dict(sample_period=1 / 30, intrinsics_prior_std=(200.0, 150.0, 50.0, 40.0),
              intrinsics_walk=(0.5, 0.4, 0.3, 0.2), bias_prior_std=(0.01, 0.02, 0.005), bias_walk=(1e-3, 1e-3, 5e-4),
              estimate_bias=True)
MEMBERS = (dict(pixel_std=SIGMA, gyro_std=0.002), dict(pixel_std=0.5, gyro_std=0.001))


@pytest.fixture(scope="module")
def ref_run(truth5, guess):
    """Two runs, vmapped over the data and over the EKF's noise options (constructed
    under vmap, so the option checks see tracers), through both drivers; and the NumPy
    reference of each member."""
    meas = [_dropouts(cj.measure(truth5, jax.random.PRNGKey(4 + i), pixel_noise=cj.GaussianNoise(opt["pixel_std"]),
                                 gyro_std=opt["gyro_std"], gyro_bias=jnp.array([0.003, -0.002])), i)
            for i, opt in enumerate(MEMBERS)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *meas)
    ps, gs = (jnp.array([opt[k] for opt in MEMBERS]) for k in ("pixel_std", "gyro_std"))

    def solve(method):
        return eqx.filter_vmap(lambda p, g, m: cj.solve_observer(
            cj.PixelEKF(pixel_std=p, gyro_std=g, **SHARED), m, guess, method=method, save_state=True))(ps, gs, batch)

    sols = {m: solve(m) for m in ("scan", "diffrax")}
    refs = [_np_ekf(*(np.asarray(a) for a in (m.ts, m.pixels, m.omega, m.mask)), np.asarray(guess), {**SHARED, **opt})
            for m, opt in zip(meas, MEMBERS)]
    return meas, sols, refs


def test_matches_numpy_reference_both_drivers_under_vmap(ref_run):
    """Prediction ODE (RK4, 10 substeps) + Joseph update + late track joining, with a
    gyro bias in the state, gyro noise, random walks and dropouts (point 1 included)."""
    meas, sols, refs = ref_run
    for method, sol in sols.items():
        st = sol.estimator_state
        assert st.mean.shape == (2, 61, 17) and st.cov.shape == (2, 61, 17, 17)
        for i, (means, covs, acts) in enumerate(refs):
            assert np.all(np.isfinite(st.mean[i])) and np.all(np.isfinite(st.cov[i])), method
            np.testing.assert_array_equal(np.asarray(st.active[i]) > 0.5, acts)
            assert _rel(st.mean[i], means) < 1e-9, (method, i)
            assert _rel(st.cov[i], covs) < 1e-9, (method, i)
            np.testing.assert_allclose(sol.std[i], np.sqrt(np.diagonal(covs, axis1=1, axis2=2)[:, 10:14]), rtol=1e-8)
    # it moved far from the guess, the late tracks did join, and the members differ
    assert np.all(np.abs(np.asarray(sols["scan"].intrinsics[:, -1, 0]) - PAPER_GUESS[0]) > 150)
    assert not refs[0][2][11, 4] and refs[0][2][12, 4] and not refs[1][2][2, 4] and refs[1][2][3, 4]
    cov = np.asarray(sols["scan"].estimator_state.cov[:, -1])
    assert np.sqrt(cov[1, 0, 0] / cov[0, 0, 0]) > 1.2      # σ = 0.5 px against 0.316 px


def test_diffrax_equals_scan_with_updates(ref_run):
    _, sols, _ = ref_run
    a, b = sols["diffrax"], sols["scan"]
    assert _rel(a.estimator_state.mean, b.estimator_state.mean) < 1e-12
    assert _rel(a.estimator_state.cov, b.estimator_state.cov) < 1e-12
    assert _rel(a.state, b.state) < 1e-12 and _rel(a.std, b.std) < 1e-12
    assert np.all(np.asarray(a.num_steps) == 60 * 10) and np.all(np.asarray(b.num_steps) == 60 * 10)
    assert bool(jnp.all(a.successful)) and bool(jnp.all(b.successful))
    np.testing.assert_array_equal(np.isnan(a.output_error), np.isnan(b.output_error))


def test_late_and_lost_tracks(ref_run, truth5):
    """A late track joins at its first frame with its measured pixel, variance σ² and
    no cross-covariance; lost tracks (point 1 included) keep being predicted, to
    within a few of their own std of the truth."""
    meas, sols, _ = ref_run
    meas = meas[0]
    st = jax.tree_util.tree_map(lambda x: x[0], sols["scan"].estimator_state)
    cov12 = np.asarray(st.cov[12])
    np.testing.assert_array_equal(np.asarray(st.mean[12, 8:10]), np.asarray(meas.pixels[12, 4]))
    np.testing.assert_allclose(cov12[8:10, 8:10], SIGMA**2 * np.eye(2), rtol=1e-14)
    assert np.all(cov12[8:10, :8] == 0) and np.all(cov12[8:10, 10:] == 0)
    # before it appears the track is held and uncorrelated
    np.testing.assert_array_equal(np.asarray(st.mean[:12, 8:10]), np.broadcast_to(np.asarray(st.mean[0, 8:10]), (12, 2)))
    assert np.all(np.asarray(st.cov[11])[8:10, :8] == 0)
    # once in, it is correlated with the intrinsics (it informs them)
    assert np.all(np.asarray(st.cov[20])[8:10, 10:14] != 0)
    # lost: point 1 over frames 20..34, track 4 over 30..39, every track at 45
    sd_of = lambda frame, i: np.sqrt(np.diagonal(np.asarray(st.cov[frame]))[2 * i : 2 * i + 2])
    for before, last, i in ((19, 34, 0), (29, 39, 3), (44, 45, 1)):
        err = np.asarray(st.mean[last, 2 * i : 2 * i + 2] - truth5.pixels[last, i])
        sd = sd_of(last, i)
        assert np.all(sd > sd_of(before, i)), (last, i)          # uncertainty grew while lost
        assert np.all(sd_of(last + 1, i) < sd), (last, i)        # and fell when it came back
        assert np.all(np.abs(err) < 4 * sd) and np.all(np.abs(err) < 1.0), (last, i, err, sd)


# ---------------------------------------------------------------------------------
# Noise per track and axis, a start with an output error, the relinearised second pass


def test_per_track_noise_and_start_offset_match_numpy_reference(truth, guess):
    """σ per track and axis (experiment 1's pattern with 0.01 px on its noise-free
    coordinates) and a start with an output error (prior variance σ² + offset²)."""
    std = np.where(np.asarray(cj.PaperGlobalNoise.pattern(4)), SIGMA, 0.01)
    meas = cj.measure(truth, jax.random.PRNGKey(3), pixel_noise=cj.PaperGlobalNoise())
    meas = jax.tree_util.tree_map(lambda a: a[:31] if getattr(a, "ndim", 0) and a.shape[0] == 61 else a, meas)
    sign = np.where((np.arange(4)[:, None] + np.arange(2)) % 2 == 0, 1.0, -1.0)
    p0 = np.asarray(meas.pixels[0]) + 2.0 * sign
    ekf = cj.PixelEKF(pixel_std=jnp.asarray(std), start_offset=2.0, gate_probability=0.0)
    sol = cj.solve_observer(ekf, meas, guess, method="scan", substeps=2, save_state=True, initial_pixels=p0)
    pixels = np.asarray(meas.pixels).copy()
    pixels[0] = p0
    opts = dict(pixel_std=std, start_offset=2.0, gyro_std=0.0, sample_period=1 / 30,
                intrinsics_prior_std=(200.0, 200.0, 50.0, 50.0), intrinsics_walk=(0.0,) * 4, estimate_bias=False)
    means, covs, _ = _np_ekf(np.asarray(meas.ts), pixels, np.asarray(meas.omega), np.asarray(meas.mask),
                             np.asarray(guess), opts, substeps=2)
    st = sol.estimator_state
    np.testing.assert_allclose(np.diagonal(np.asarray(st.cov[0]))[:8], std.ravel() ** 2 + 4.0, rtol=1e-15)
    assert _rel(st.mean, means) < 1e-9 and _rel(st.cov, covs) < 1e-9
    # the exact coordinates dominate: well inside 1 % after one second of data
    assert np.all(np.abs(np.asarray(sol.intrinsics[-1]) - PAPER_K) / PAPER_K < 0.005)


def test_relinearised_second_pass(truth, guess):
    """Frames before t_r are the first pass, which is the plain filter; from t_r on, the
    filter linearised about the first pass's intrinsics at t_r; both drivers agree."""
    meas = cj.measure(truth, jax.random.PRNGKey(5), pixel_noise=cj.GaussianNoise(SIGMA))
    plain = cj.PixelEKF(pixel_std=SIGMA)
    two = cj.PixelEKF(pixel_std=SIGMA, relinearise_at=1.0)

    def run(ekf, method="scan"):   # one RK4 step per frame, as kind = "ekf" runs it (fewer compiles)
        return cj.solve_observer(ekf, meas, guess, method=method, substeps=1, interpolation="quadratic",
                                 save_state=method == "scan")

    a, b = run(plain), run(two)
    i = 30                                              # t = 1 s
    # two programs: equal to round-off (the order XLA sums in may differ between them)
    assert _rel(b.state[:i], a.state[:i]) < 1e-14 and _rel(b.std[:i], a.std[:i]) < 1e-14
    ref = run(plain.with_reference(a.intrinsics[i], meas.ts[i]))
    assert _rel(b.state[i:], ref.state[i:]) < 1e-12 and _rel(b.std[i:], ref.std[i:]) < 1e-12
    shift = np.abs(np.asarray(b.intrinsics[-1] - a.intrinsics[-1])) / np.asarray(b.std[-1])
    assert np.all(shift < 1.0) and np.max(shift) > 1e-3, shift     # a real change, within the noise
    # the first pass runs the frames up to t_r only (one RK4 step each), the second all
    assert int(b.num_steps) == int(a.num_steps) + i and bool(b.successful)
    c = run(two, "diffrax")
    assert _rel(c.state, b.state) < 1e-12 and _rel(c.std, b.std) < 1e-12 and int(c.num_steps) == int(b.num_steps)
    # linearised about the estimate itself, the prediction is the plain one, bit for bit
    st = jax.tree_util.tree_map(lambda x: x[10], a.estimator_state)
    at = plain.with_reference(plain.intrinsics(st), jnp.inf)
    args = (meas.ts[10], st, meas.pixels[10], meas.omega[10], meas.mask[10])
    d0, d1 = plain.vector_field(*args), at.vector_field(*args)
    np.testing.assert_array_equal(np.asarray(d1.mean), np.asarray(d0.mean))
    np.testing.assert_array_equal(np.asarray(d1.cov), np.asarray(d0.cov))


def test_relinearised_prediction_against_numpy(truth, guess):
    """Before ``reference_until`` the prediction is the first-order expansion about
    k_r ≠ k̂: ṗ = f(p, k_r) + ∂f/∂k(p, k_r)(k̂ - k_r), with F and G at (p, k_r); after
    it, the plain prediction at k̂."""
    meas = cj.measure(truth)
    ekf = cj.PixelEKF(pixel_std=0.3)
    y = ekf.init(meas.pixels[0], meas.mask[0], guess)
    y = eqx.tree_at(lambda s: s.cov, y, jnp.eye(12))                  # Ṗ = F + Fᵀ (no noise)
    k_r = np.array([690.0, 720.0, 385.0, 296.0])
    w = np.array([0.05, -0.08, 0.0])
    at = ekf.with_reference(k_r, 1.0)
    for t, k_lin in ((0.5, k_r), (1.5, np.asarray(guess))):
        d = at.vector_field(jnp.asarray(t), y, meas.pixels[0], jnp.asarray(w[:2]), meas.mask[0])
        F, rates = np.zeros((12, 12)), []
        for i in range(4):
            r, jp, jk, _ = _np_rates(np.asarray(meas.pixels[0, i]), k_lin, w)
            rates.append(r + jk @ (np.asarray(guess) - k_lin))
            F[2 * i : 2 * i + 2, 2 * i : 2 * i + 2], F[2 * i : 2 * i + 2, 8:] = jp, jk
        np.testing.assert_allclose(d.mean[:8], np.ravel(rates), rtol=1e-12)
        np.testing.assert_allclose(d.cov, F + F.T, rtol=1e-10, atol=1e-12 * np.max(np.abs(F)))


def test_walk_term_is_formed_only_where_the_walk_can_be_nonzero(truth, guess):
    """A concrete zero walk drops the h B diag(q) Bᵀ term (it is exactly zero); a traced
    walk keeps it; the two give the same update; the walk is not in Ṗ but added once per
    frame interval by the update; a walk put in later by tree_at behind the flag's back
    makes the estimator invalid rather than silently wrong."""
    assert not cj.PixelEKF(pixel_std=0.3).walk_term
    assert cj.PixelEKF(pixel_std=0.3, intrinsics_walk=(0.0, 0.0, 0.1, 0.0)).walk_term
    meas = cj.measure(truth)
    y = cj.PixelEKF(pixel_std=0.3, gyro_std=0.002).init(meas.pixels[0], meas.mask[0], guess)
    none = jnp.zeros_like(meas.mask[9])   # no track observed: the update is the walk alone

    def step(walk):
        ekf = cj.PixelEKF(pixel_std=0.3, gyro_std=0.002, intrinsics_walk=walk)
        field = ekf.vector_field(jnp.asarray(0.3), y, meas.pixels[9], meas.omega[9], meas.mask[9]).cov
        return ekf.walk_term, field, ekf.update(jnp.asarray(0.3), y, meas.pixels[9], none).cov

    skipped, f0, u0 = step(jnp.zeros(4))
    formed, f1, u1 = eqx.filter_vmap(step)(jnp.zeros((1, 4)))
    assert not skipped and formed
    np.testing.assert_array_equal(np.asarray(u1[0]), np.asarray(u0))
    np.testing.assert_array_equal(np.asarray(u0), np.asarray(y.cov))
    _, f2, u2 = step(jnp.full(4, 0.5))
    np.testing.assert_array_equal(np.asarray(f2), np.asarray(f0))   # Ṗ has no walk term
    assert np.any(np.asarray(f0) != 0)
    # h q on the k rows (P there is 200² px²: the difference keeps ~1e-12 px²)
    np.testing.assert_allclose(np.diagonal(np.asarray(u2 - u0))[8:12], 0.25 / 30, rtol=0, atol=1e-10)
    stale = eqx.tree_at(lambda e: e.intrinsics_walk, cj.PixelEKF(pixel_std=0.3), jnp.full(4, 0.5))
    assert not bool(stale.valid()) and bool(cj.PixelEKF(pixel_std=0.3).valid())


def test_gyro_term_is_formed_only_where_the_gyro_noise_can_be_nonzero(truth, guess):
    """A concrete zero gyro_std drops G Q_ω Gᵀ from Ṗ (exactly zero there); a traced one
    keeps it (vmap), with the same Ṗ at zero and G Q_ω Gᵀ on the pixel block otherwise;
    a gyro noise put in by tree_at behind the flag's back makes the estimator invalid."""
    assert not cj.PixelEKF(pixel_std=0.3).gyro_term
    assert cj.PixelEKF(pixel_std=0.3, gyro_std=0.002).gyro_term
    meas = cj.measure(truth)
    y = cj.PixelEKF(pixel_std=0.3).init(meas.pixels[0], meas.mask[0], guess)
    args = (jnp.asarray(0.3), y, meas.pixels[9], meas.omega[9], meas.mask[9])

    def field(gyro):
        ekf = cj.PixelEKF(pixel_std=0.3, gyro_std=gyro)
        return ekf.gyro_term, ekf.vector_field(*args).cov

    skipped, d0 = field(0.0)
    formed, d1 = eqx.filter_vmap(field)(jnp.zeros(1))
    assert not skipped and formed
    np.testing.assert_array_equal(np.asarray(d1[0]), np.asarray(d0))
    _, d2 = field(0.01)
    ekf = cj.PixelEKF(pixel_std=0.3)
    from camobs_jax._estimators._ekf import omega3

    w = meas.omega[9]
    jw = ekf._point_jacobians(0.3, y.mean, omega3(w), 4)[3].reshape(8, 3)[:, : w.shape[-1]]
    gqg = 0.01**2 * ekf.sample_period * np.asarray(jw @ jw.T)    # noise on the measured axes
    np.testing.assert_allclose(np.asarray(d2 - d0)[:8, :8], gqg, rtol=1e-9, atol=1e-12 * np.max(np.abs(gqg)))
    np.testing.assert_array_equal(np.asarray(d2 - d0)[8:], 0.0)
    stale = eqx.tree_at(lambda e: e.gyro_std, cj.PixelEKF(pixel_std=0.3), jnp.asarray(0.01))
    assert not bool(stale.valid()) and bool(cj.PixelEKF(pixel_std=0.3).valid())


def test_written_out_jacobians_are_forward_mode_of_eq_11():
    """The prediction's F and G blocks (``rotational_pixel_jacobians``) against ``jax.jacfwd``
    of eq 9's rotational pixel velocity in (p, k, ω), at random pixels and rates."""
    from camobs_jax._estimators._ekf import rotational_pixel_jacobians, rotational_pixel_velocity

    rng = np.random.default_rng(3)
    k = jnp.asarray([820.0, 790.0, 400.0, 280.0])
    for p, w in zip(rng.uniform([20.0, 20.0], [760.0, 560.0], (20, 2)), rng.normal(0.0, 0.6, (20, 3))):
        z = jnp.concatenate([jnp.asarray(p), k, jnp.asarray(w)])
        want = np.asarray(jax.jacfwd(lambda z: rotational_pixel_velocity(z[2:6], z[:2], z[6:9]))(z))
        rate, jp, jk, jw = rotational_pixel_jacobians(k, jnp.asarray(p), jnp.asarray(w))
        got = np.concatenate([np.asarray(jp), np.asarray(jk), np.asarray(jw)], axis=1)
        assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))
        np.testing.assert_allclose(rate, rotational_pixel_velocity(k, jnp.asarray(p), jnp.asarray(w)), rtol=1e-14)


def test_per_track_noise_and_experiment_keys_reach_the_filter():
    """``pixel_std_per_track`` and ``start_offset`` reach ``PixelEKF``; the per-track σ
    replaces ``pixel_std`` (not both), is tunable and written back under its own key;
    the figures tell the EKF experiment 1's noise pattern and experiment 3's walk."""
    from camobs_jax._claims import NOISE_FREE_FLOOR, RAMP_WALK, ekf_model_keys, experiment_doc
    from camobs_jax._run import run_config

    per = [[0.3, 0.01], [0.01, 0.3], [0.3, 0.01], [0.01, 0.3]]
    cfg = _config({"kind": "ekf", "pixel_std_per_track": per, "start_offset": 2.0})
    assert "pixel_std" in cfg.observer.inactive()
    meas = run_config(cfg).measurements
    ekf = cfg.observer.design(meas)
    np.testing.assert_array_equal(np.asarray(ekf.pixel_std), per)
    assert float(ekf.start_offset) == 2.0 and ekf.relinearise_at == 1.0
    params = cfg.observer.tunable(meas)
    assert params["log_pixel_std"].shape == (4, 2)
    back = cfg.observer.with_tunable({**params, "log_pixel_std": params["log_pixel_std"] + 1.0})
    np.testing.assert_allclose(np.asarray(back.pixel_std_per_track), np.e * np.asarray(per), rtol=1e-14)
    with pytest.raises(cj.CamobsInputError, match=r"\[observer\] pixel_std_per_track: replaces pixel_std"):
        _config({"kind": "ekf", "pixel_std": 0.3, "pixel_std_per_track": per})
    keys1 = ekf_model_keys(experiment_doc(1))
    np.testing.assert_allclose(keys1["pixel_std_per_track"], [[np.sqrt(0.1), NOISE_FREE_FLOOR],
                                                              [NOISE_FREE_FLOOR, np.sqrt(0.1)]] * 2)
    assert "intrinsics_walk" not in keys1 and ekf_model_keys(experiment_doc(2)) == {}
    assert ekf_model_keys(experiment_doc(3)) == {"intrinsics_walk": [RAMP_WALK] * 4}


# ---------------------------------------------------------------------------------
# Convergence, fixed point, interpolation bias


def _solve1(ekf, meas, k0, interpolation="quadratic"):
    """The single-run configuration the tests below share (one compilation)."""
    return cj.solve_observer(ekf, meas, k0, method="scan", interpolation=interpolation, save_state=True)


def _band_time(sol, truth):
    within = jnp.all(cj.relative_error(sol.intrinsics, truth.intrinsics) <= 0.01, -1)
    return float(cj.settle_time(truth.ts, within))


def test_noise_free_converges_and_truth_is_a_fixed_point(truth, guess):
    meas = cj.measure(truth)
    ekf = cj.PixelEKF(pixel_std=0.05)
    sol = _solve1(ekf, meas, guess)
    err = np.abs(np.asarray(sol.intrinsics[-1]) - PAPER_K)
    assert np.all(err < 0.02), err                       # from 210 px off
    assert _band_time(sol, truth) < 0.5
    # its reported std is the Cramér-Rao bound (a different code: batch model, quintic gyro)
    bound = np.asarray(cj.crlb(cj.paper_scenario(PAPER_POINTS, duration=2.0), 0.05).std)
    np.testing.assert_allclose(np.asarray(sol.std[-1]), bound, rtol=0.1)
    # started at the truth it stays there: only the gyro interpolation error moves it,
    # by a tiny fraction of its own std (most on the first, linear, interval)
    at = _solve1(ekf, meas, jnp.asarray(PAPER_K))
    drift = np.abs(np.asarray(at.intrinsics) - PAPER_K)
    assert np.max(drift / np.asarray(at.std)) < 0.05, np.max(drift / np.asarray(at.std))
    assert np.max(drift[-1]) < 0.005, drift[-1]
    px_err = np.max(np.abs(np.asarray(at.state[:, :6]) - np.asarray(jax.vmap(cj.output_from_pixels)(truth.pixels))))
    assert px_err < 1e-3, px_err


@pytest.mark.slow
def test_linear_gyro_interpolation_biases_fx_quadratic_does_not(truth, guess):
    """Linear interpolation of 30 Hz samples of ωy = 0.12 sin 1.6t lowers the mean
    rate over every interval by the factor 1 - b²h²/12 (the chord lies inside the
    arc), so fx settles high by fx·b²h²/12 = 0.17 px; the causal parabola removes it."""
    meas = cj.measure(truth)
    ekf = cj.PixelEKF(pixel_std=0.05)
    lin = _solve1(ekf, meas, guess, "linear")
    quad = _solve1(ekf, meas, guess)
    d_lin = float(lin.intrinsics[-1, 0]) - PAPER_K[0]
    d_quad = float(quad.intrinsics[-1, 0]) - PAPER_K[0]
    expected = PAPER_K[0] * (1.6 / 30) ** 2 / 12
    assert abs(d_lin - expected) < 0.3 * expected, (d_lin, expected)
    assert abs(d_quad) < 0.1 * expected, d_quad


# ---------------------------------------------------------------------------------
# Three-axis gyro


@pytest.mark.slow
def test_three_axis_gyro_with_roll(guess):
    """ωz ≠ 0 (eq 9 with v = 0, not eq 11): the EKF given (ωx, ωy, ωz) converges
    from the paper's guess. (Measured once: fed the same data with ωz dropped, it ends
    13 / 11 / 162 / 352 px off.)"""
    omega = cj.MultisineAngularVelocity(jnp.array([[0.07], [0.12], [0.1]]), jnp.array([[0.13], [0.25], [0.2]]),
                                        jnp.zeros((3, 1)))
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(PAPER_K)), omega, jnp.asarray(PAPER_POINTS),
                     (780, 582), 30.0, 2.0)
    tr = cj.simulate_truth(sc)
    ekf = cj.PixelEKF(pixel_std=0.05)
    m3 = tr.recording(has_omega_z=True)
    k, sd = scan_states(ekf, m3, ekf.init(m3.pixels[0], m3.mask[0], guess), interpolation="quadratic",
                        save=lambda s: (ekf.intrinsics(s), ekf.intrinsics_std(s)))
    err = np.abs(np.asarray(k[-1]) - PAPER_K)
    assert np.all(err < 0.2) and np.all(err < 3 * np.asarray(sd[-1])), (err, sd[-1])


def test_every_estimator_accepts_two_or_three_gyro_axes(truth, guess):
    meas = cj.measure(truth)
    p, m = meas.pixels[5], meas.mask[5]
    w3 = meas.omega[5]          # a pan-tilt recording: ωz = 0
    w2 = w3[:2]
    fang = cj.Fang2011Observer.diagonal(jnp.full(6, 20.0), jnp.array([2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]))
    fls = cj.FilteredLeastSquares(jnp.asarray(2.0), 1e-6 * jnp.eye(6), jnp.asarray(0.0))
    vf = eqx.filter_jit(lambda est, y, w: est.vector_field(0.1, y, p, w, m))
    for est in (fang, fls, cj.PixelEKF(pixel_std=0.3)):
        y = est.init(meas.pixels[0], meas.mask[0], guess)
        call = vf if isinstance(est, cj.PixelEKF) else (lambda e, y, w: e.vector_field(0.1, y, p, w, m))
        a, b = call(est, y, w2), call(est, y, w3)
        assert tree_allclose(a, b, rtol=1e-14, atol=1e-14)   # two programs (w of 2 and 3): round-off apart
        assert any(np.any(np.asarray(u) != 0) for u in jax.tree_util.tree_leaves(a))
    # its pixel motion is eq 9's rotational columns, and eq 11 for ωz = 0
    from camobs_jax._estimators._ekf import rotational_pixel_velocity

    for q in np.asarray(meas.pixels[0]):
        wz = jnp.array([0.05, -0.08, 0.11])
        np.testing.assert_allclose(rotational_pixel_velocity(guess, jnp.asarray(q), wz),
                                   cj.image_jacobian(guess, jnp.asarray(q), 3.0)[:, 3:] @ wz, rtol=1e-13)
    ekf = cj.PixelEKF(pixel_std=0.3)
    y = ekf.init(meas.pixels[0], meas.mask[0], guess)
    rate = vf(ekf, y, w2).mean[:8].reshape(4, 2)
    eq11 = jax.vmap(lambda q: cj.pan_tilt_pixel_velocity(guess, q, w2))(meas.pixels[0])
    np.testing.assert_allclose(rate, eq11, rtol=1e-13)
    # with ωz ≠ 0 (eq 9, v = 0): mean rate, F and G against the NumPy Jacobians by hand
    w = jnp.array([0.05, -0.08, 0.11])
    y_eye = eqx.tree_at(lambda s: s.cov, y, jnp.eye(12))             # Ṗ = F + Fᵀ + G Q Gᵀ
    ekf_q = cj.PixelEKF(pixel_std=0.3, gyro_std=0.01, intrinsics_walk=(0.1, 0.2, 0.3, 0.4))
    d = vf(ekf_q, y_eye, w)
    F = np.zeros((12, 12))
    G = np.zeros((12, 3))
    B = np.vstack([np.zeros((8, 4)), np.eye(4)])      # the walk moves the pixels: p = K m
    fx, fy, u0, v0 = PAPER_GUESS
    rates = []
    for i in range(4):
        q = np.asarray(meas.pixels[0, i])
        r, jp, jk, jw = _np_rates(q, np.asarray(guess), np.asarray(w))
        rates.append(r)
        F[2 * i : 2 * i + 2, 2 * i : 2 * i + 2], F[2 * i : 2 * i + 2, 8:], G[2 * i : 2 * i + 2] = jp, jk, jw
        B[2 * i : 2 * i + 2] = [[(q[0] - u0) / fx, 0, 1, 0], [0, (q[1] - v0) / fy, 0, 1]]
    dp = F + F.T + 0.01**2 / 30 * G @ G.T           # the walk is not in Ṗ: once per interval, below
    np.testing.assert_allclose(d.mean[:8], np.ravel(rates), rtol=1e-12)
    np.testing.assert_allclose(d.cov, dp, rtol=1e-10, atol=1e-12 * np.max(np.abs(dp)))
    walked = B @ np.diag([0.01, 0.04, 0.09, 0.16]) @ B.T / 30       # h B diag(q) Bᵀ, h = 1/30 s
    np.testing.assert_allclose(ekf_q._walk_noise(y_eye) - np.eye(12), walked, rtol=1e-12, atol=1e-15)
    # the continuous observers report no std, the EKF its prior
    np.testing.assert_array_equal(np.isnan(fang.intrinsics_std(None)), True)
    np.testing.assert_allclose(ekf.intrinsics_std(y), [200.0, 200.0, 50.0, 50.0])


# ---------------------------------------------------------------------------------
# Gyro noise: the density conversion Q = σ² h


def test_gyro_noise_density_matches_monte_carlo(truth, guess):
    """Prediction only (no track observed after frame 0): the filter's pixel
    covariance after 2 s against the spread of its predicted pixels over 300 gyro
    noise draws. Q = σ_g² h; without the factor h it would be 30x too large."""
    sg = 0.002
    mask = np.zeros(np.shape(truth.mask), bool)
    mask[0] = True
    ekf = cj.PixelEKF(pixel_std=1e-4, gyro_std=sg, intrinsics_prior_std=(1e-6,) * 4, measures_omega_z=False)

    def run(key):
        meas = _with_mask(cj.measure(truth, key, gyro_std=sg), mask)
        y0 = ekf.init(meas.pixels[0], meas.mask[0], jnp.asarray(PAPER_K))
        # one RK4 step per frame: the EKF's ODE is smooth (10 substeps move its result
        # by < 2e-5 of its std, measured)
        ys = scan_states(ekf, meas, y0, substeps=1, interpolation="quadratic",
                         save=lambda s: (s.mean[:8], s.cov[:8, :8]))
        return jax.tree_util.tree_map(lambda a: a[-1], ys)

    # lax.map, not vmap: the unbatched body compiles faster, and 300 runs are quick
    ends, covs = jax.jit(lambda keys: jax.lax.map(run, keys))(jax.random.split(jax.random.PRNGKey(11), 300))
    spread = np.cov(np.asarray(ends).T)
    predicted = np.asarray(covs[0])
    ratio = np.trace(spread) / np.trace(predicted)
    assert np.trace(predicted) > 0.01                   # px²: the noise matters
    assert 0.8 < ratio < 1.25, ratio
    # and the shape of the covariance, not only its size
    np.testing.assert_allclose(spread, predicted, atol=0.2 * np.max(np.abs(predicted)))


# ---------------------------------------------------------------------------------
# Options


def test_bad_options_fail_clearly(truth, guess):
    for kw, match in [(dict(pixel_std=0.0), "pixel_std must be > 0"),
                      (dict(pixel_std=-1.0), "pixel_std must be > 0"),
                      (dict(pixel_std=float("nan")), "pixel_std must be finite"),
                      (dict(pixel_std=0.3, gyro_std=-0.1), "gyro_std must be >= 0"),
                      (dict(pixel_std=0.3, sample_period=0.0), "sample_period must be > 0"),
                      (dict(pixel_std=0.3, intrinsics_prior_std=(200.0, 0.0, 50.0, 50.0)), "intrinsics_prior_std"),
                      (dict(pixel_std=0.3, intrinsics_walk=(0.0, -1.0, 0.0, 0.0)), "intrinsics_walk must be >= 0"),
                      (dict(pixel_std=0.3, bias_prior_std=(0.01, float("inf"), 0.01)), "bias_prior_std must be finite"),
                      (dict(pixel_std=0.3, bias_walk=(-1.0, 0.0, 0.0)), "bias_walk must be >= 0"),
                      (dict(pixel_std=0.3, start_offset=-1.0), "start_offset must be >= 0"),
                      (dict(pixel_std=0.3, relinearise_at=-1.0), "relinearise_at must be >= 0 s")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            cj.PixelEKF(**kw)
    meas = cj.measure(truth)
    for kw, match in [(dict(pixel_std=jnp.array([0.3, 0.3])), "pixel_std must be a number"),
                      (dict(pixel_std=jnp.full((3, 2), 0.3)), r"pixel_std must be a number or 4 x 2 values \(N = 4\)"),
                      (dict(pixel_std=0.3, intrinsics_prior_std=(200.0, 200.0, 50.0)), "intrinsics_prior_std must be 4"),
                      (dict(pixel_std=0.3, bias_walk=(0.0, 0.0)), "bias_walk must be a number or 3 values")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            cj.solve_observer(cj.PixelEKF(**kw), meas, guess, method="scan")


# ---------------------------------------------------------------------------------
# Gradients (slow: four more compilations)


@pytest.mark.slow
def test_gradients_through_both_drivers(truth, guess):
    """d(final fx)/d(log pixel_std): reverse and forward mode through the scan, forward
    mode through the diffrax driver (``ForwardMode``), against central differences."""
    import diffrax

    meas = cj.measure(truth, jax.random.PRNGKey(9), pixel_noise=cj.GaussianNoise(SIGMA))

    def final_fx(log_s, method):
        kw = dict(adjoint=diffrax.ForwardMode()) if method == "diffrax" else {}
        ekf = cj.PixelEKF(pixel_std=jnp.exp(log_s), gyro_std=0.002)
        return cj.solve_observer(ekf, meas, guess, method=method, interpolation="quadratic", **kw).intrinsics[-1, 0]

    x = jnp.log(0.3)
    h = 1e-4
    fd = (final_fx(x + h, "scan") - final_fx(x - h, "scan")) / (2 * h)
    g_rev = jax.grad(final_fx)(x, "scan")
    g_fwd = jax.jacfwd(final_fx)(x, "scan")
    g_dfx = jax.jacfwd(final_fx)(x, "diffrax")
    assert abs(float(fd)) > 1e-3
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-10)
    np.testing.assert_allclose(g_dfx, g_fwd, rtol=1e-9)
    np.testing.assert_allclose(g_rev, fd, rtol=1e-5)


@pytest.mark.slow
def test_gradient_through_the_two_passes(truth, guess):
    """Reverse mode through the relinearised solve (its first pass stops at t_r by a
    ``lax.cond``) against forward mode and central differences."""
    meas = cj.measure(truth, jax.random.PRNGKey(9), pixel_noise=cj.GaussianNoise(SIGMA))

    def final_fx(log_s):
        ekf = cj.PixelEKF(pixel_std=jnp.exp(log_s), relinearise_at=1.0)
        return cj.solve_observer(ekf, meas, guess, method="scan", substeps=1,
                                 interpolation="quadratic").intrinsics[-1, 0]

    x, h = jnp.log(0.3), 1e-4
    fd = (final_fx(x + h) - final_fx(x - h)) / (2 * h)
    g_rev, g_fwd = jax.grad(final_fx)(x), jax.jacfwd(final_fx)(x)
    assert abs(float(fd)) > 1e-3
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-10)
    np.testing.assert_allclose(g_rev, fd, rtol=1e-5)

    def walk_fx(log_w):   # a traced walk: its term behind a lax.cond
        ekf = cj.PixelEKF(pixel_std=SIGMA, intrinsics_walk=jnp.exp(log_w) * jnp.ones(4), relinearise_at=1.0)
        return cj.solve_observer(ekf, meas, guess, method="scan", substeps=1,
                                 interpolation="quadratic").intrinsics[-1, 0]

    x = jnp.log(0.5)
    fd = (walk_fx(x + h) - walk_fx(x - h)) / (2 * h)
    g_rev = jax.grad(walk_fx)(x)
    assert abs(float(fd)) > 1e-4
    np.testing.assert_allclose(g_rev, fd, rtol=1e-5)


# ---------------------------------------------------------------------------------
# Selection by config and by `estimate`


def _config(observer, noise=None):
    from camobs_jax._config import parse_config

    return parse_config({"camera": dict(fx=710.0, fy=700.0, u0=390.0, v0=290.0, width=780, height=582),
                         "motion": {"profile": "paper", "duration": 3.0},
                         "scene": {"points": PAPER_POINTS},
                         "noise": noise or {"kind": "gaussian", "std": SIGMA},
                         "observer": observer})


def test_kind_ekf_in_config_is_validated_and_runs():
    from camobs_jax._run import run_config

    for bad, match in [({"pixel_std": 0.0}, r"\[observer\] pixel_std"),
                       ({"gyro_std": -1.0}, r"\[observer\] gyro_std"),
                       ({"intrinsics_prior_std": [1.0, 2.0]}, r"\[observer\] intrinsics_prior_std"),
                       ({"pixel_std_per_track": [[0.3, 0.3]] * 3}, r"\[observer\] pixel_std_per_track: must be 4 x 2 values"),
                       ({"pixel_std_per_track": [[0.3, 0.0]] * 4}, r"\[observer\] pixel_std_per_track"),
                       ({"relinearise_at": -1.0}, r"\[observer\] relinearise_at"),
                       ({"k": 20.0}, r"\[observer\] k")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            _config({"kind": "ekf", **bad})
    cfg = _config({"kind": "ekf", "pixel_std": SIGMA})
    assert isinstance(cfg.observer, cj.EKFOptions) and cfg.observer.interpolation == "quadratic"
    sol = run_config(cfg).solution
    assert cj.result_name(sol.result) == "successful"
    err = np.asarray(sol.intrinsics[-1]) - PAPER_K
    std = np.asarray(sol.std[-1])
    assert np.all(np.abs(err) < 4 * std) and np.all(std < [1.0, 1.0, 3.0, 3.0]), (err, std)
    # ωz is not measured by the paper's pan-tilt gyro: no gyro noise on it
    assert cfg.observer.design(run_config(cfg).measurements).measures_omega_z is False


def test_estimate_ekf_writes_history_and_estimates_the_noise(tmp_path):
    from camobs_jax._run import run_config
    from camobs_jax._tracks import save_tracks
    from camobs_jax.cli import main

    rec = run_config(_config({"kind": "fang2011"})).measurements
    save_tracks(tmp_path / "t.npz", rec)
    out = tmp_path / "r.json"
    assert main(["estimate", str(tmp_path / "t.npz"), "--method", "ekf", "--out", str(out)]) == 0
    import json

    res = json.loads(out.read_text())
    assert res["status"] == "successful" and res["kind"] == "ekf"
    assert res["pixel_std_source"].startswith("estimated") and 0.2 < res["pixel_std"] < 0.45
    h = res["history"]
    assert len(h["t"]) == rec.n_frames and all(len(h[k]) == rec.n_frames for k in ("fx", "std_fx", "std_v0"))
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    s = np.array([res[f"{n}_std"] for n in ("fx", "fy", "u0", "v0")])
    assert np.all(np.abs(k - PAPER_K) < 4 * s)
    assert h["fx"][-1] == res["fx"]
    # its innovation gate is on by default and drops none of these consistent tracks
    assert res["gate_probability"] == 0.999 and res["tracks_dropped"] == [] and res["tracks_dropped_at"] == []
    # a given σ is used as given, and noise options are refused where they do nothing
    assert main(["estimate", str(tmp_path / "t.npz"), "--method", "observer", "--pixel-std", "0.5",
                 "--gyro-std", "0.001", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["pixel_std"] == 0.5 and res["gyro_std"] == 0.001 and res["pixel_std_source"] == "given"
    with pytest.raises(cj.CamobsInputError, match="pixel_std= has no effect with the 'fang2011'"):
        cj.estimate(rec, "fang2011", pixel_std=0.3)
    with pytest.raises(cj.CamobsInputError, match="pixel_std= must be a finite number > 0"):
        cj.estimate(rec, "ekf", pixel_std=-1.0)
    with pytest.raises(cj.CamobsInputError, match="pixel_std= sets the noise of method='batch' or an online"):
        cj.estimate(rec, "linear", pixel_std=0.3)
    with pytest.raises(cj.CamobsInputError, match="pixel_std= must be a finite number > 0"):
        cj.estimate(rec, "batch", pixel_std=0.0)
    with pytest.raises(cj.CamobsInputError, match="gyro_std= .*not linear"):
        cj.estimate(rec, "linear", gyro_std=0.01)   # the batch fit models gyro noise (test_batch_gyro)


def test_a_filter_told_too_small_a_noise_is_a_model_mismatch(truth, guess):
    """The innovation check (``PixelEKF.explains``): on σ = 0.316 px tracks, told σ_p =
    0.316 or 1.0 px (right, or conservative) the result is successful; told 0.2 or 0.1
    px (1.6x, 3.2x too small) it is model_mismatch, and the mean capped d² says why."""
    from camobs_jax._estimators._ekf import NIS_EXPECTED

    meas = cj.measure(truth, jax.random.PRNGKey(3), pixel_noise=cj.GaussianNoise(SIGMA))
    out = {}
    for told in (0.316, 1.0, 0.2, 0.1):
        sol = cj.solve_observer(cj.PixelEKF(pixel_std=jnp.asarray(told), relinearise_at=1.0), meas, guess,
                                method="scan", substeps=1, interpolation="quadratic", save_state=True, throw=False)
        nis = np.asarray(sol.estimator_state.nis[-1])
        out[told] = (cj.result_name(sol.result), nis[0] / nis[1] / NIS_EXPECTED)
    assert out[0.316][0] == "successful" and 0.8 < out[0.316][1] < 1.2, out
    assert out[1.0][0] == "successful" and out[1.0][1] < 0.2, out
    assert out[0.2][0] == "model_mismatch" and out[0.2][1] > 2.0, out
    assert out[0.1][0] == "model_mismatch" and out[0.1][1] > 4.0, out
    with pytest.raises(cj.EstimationError, match="model_mismatch"):
        cj.solve_observer(cj.PixelEKF(pixel_std=0.1), meas, guess, method="scan", substeps=1,
                          interpolation="quadratic")
