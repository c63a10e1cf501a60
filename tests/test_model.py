"""Each equation of the model against an independent derivation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._kinematics import quaternion_rate, rotation_from_quaternion

from .helpers import PAPER_K, PAPER_POINTS


def _random_setup(rng, n=5):
    k = jnp.asarray(PAPER_K + rng.normal(0, [20, 20, 10, 10]))
    pixels = jnp.asarray(rng.uniform([100, 80], [680, 500], size=(n, 2)))
    omega = jnp.asarray(rng.normal(0, 0.2, size=2))
    return k, pixels, omega


def test_projection_is_eq6(rng):
    k = jnp.asarray(PAPER_K)
    m = jnp.array([0.3, -0.2, 2.5])
    p = cj.project(k, m)
    np.testing.assert_allclose(p, [710 * 0.3 / 2.5 + 390, 700 * -0.2 / 2.5 + 290], rtol=1e-14)
    b = cj.back_project(k, p)
    np.testing.assert_allclose(b * 2.5, m, rtol=1e-13)


def test_eq9_is_jacobian_of_projection_after_kinematics(rng):
    """ṗ = ∂p/∂m · ṁ(v, ω) with ṁ from eq 4; eq 9 must equal that 2×6 matrix."""
    for _ in range(5):
        k = jnp.asarray(PAPER_K + rng.normal(0, 30, 4))
        m = jnp.asarray(rng.uniform([-1, -1, 1.5], [1, 1, 6]))

        def pdot(vw):
            return jax.jacfwd(lambda mm: cj.project(k, mm))(m) @ cj.point_velocity(m, vw[:3], vw[3:])

        expected = jax.jacfwd(pdot)(jnp.zeros(6))
        got = cj.image_jacobian(k, cj.project(k, m), m[2])
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)


def test_eq4_is_minus_v_minus_omega_cross_m(rng):
    m, v, w = (jnp.asarray(rng.normal(size=3)) for _ in range(3))
    np.testing.assert_allclose(cj.point_velocity(m, v, w), -v - jnp.cross(w, m), rtol=1e-14)


def test_eq11_is_eq9_with_pan_tilt_motion(rng):
    for _ in range(5):
        k, pixels, omega = _random_setup(rng, 1)
        p = pixels[0]
        j = cj.image_jacobian(k, p, jnp.asarray(rng.uniform(1, 5)))
        vw = jnp.array([0.0, 0.0, 0.0, omega[0], omega[1], 0.0])
        np.testing.assert_allclose(cj.pan_tilt_pixel_velocity(k, p, omega), j @ vw, rtol=1e-12)


def test_eq13_both_ways(rng):
    k, pixels, _ = _random_setup(rng, 6)
    x = cj.state_from_pixels(pixels, k)
    assert x.shape == (2 * 6 + 4,)
    # x_{2i-3} = p_ix - p_1x, x_{2i-2} = p_iy - p_1y, 1-based as in the paper
    for i in range(2, 7):
        assert x[2 * i - 3 - 1] == pixels[i - 1, 0] - pixels[0, 0]
        assert x[2 * i - 2 - 1] == pixels[i - 1, 1] - pixels[0, 1]
    fx, fy, u0, v0 = k
    np.testing.assert_allclose(x[-6:], [1 / fx, u0 / fx, v0 / fx, 1 / fy, u0 / fy, v0 / fy], rtol=1e-15)
    y, theta, k_back, alt = cj.split_state(x)
    np.testing.assert_allclose(k_back, k, rtol=1e-13)
    np.testing.assert_allclose(alt, k[2:], rtol=1e-13)


def test_eq15_is_time_derivative_of_eq13_under_eq11(rng):
    for _ in range(5):
        k, pixels, omega = _random_setup(rng, 5)
        pdot = jax.vmap(lambda p: cj.pan_tilt_pixel_velocity(k, p, omega))(pixels)
        _, ydot = jax.jvp(cj.output_from_pixels, (pixels,), (pdot,))
        w = cj.regressor(pixels, omega)
        np.testing.assert_allclose(w @ cj.theta_from_intrinsics(k), ydot, rtol=1e-10, atol=1e-9)
        # the printed T of eq 15, Ẋ = T ω, agrees with the regressor form and has zero θ rows
        x = cj.state_from_pixels(pixels, k)
        t = cj.transition_matrix(x, pixels)
        np.testing.assert_allclose(t @ omega, jnp.concatenate([ydot, jnp.zeros(6)]), rtol=1e-10, atol=1e-9)


def test_eq21_is_truth_minus_observer(rng):
    n = 4
    k, pixels, omega = _random_setup(rng, n)
    x = cj.state_from_pixels(pixels, k)
    xhat = x + jnp.asarray(rng.normal(0, 1, x.shape)) * jnp.concatenate([jnp.ones(6), 1e-4 * jnp.ones(6)])
    ko = jnp.asarray(rng.uniform(1, 30, 2 * n - 2))
    a = rng.normal(size=(6, 6))
    lam = jnp.asarray(a @ a.T + 6 * np.eye(6)) * 1e-6
    obs = cj.Fang2011Observer(ko, lam)
    truth_rate = cj.transition_matrix(x, pixels) @ omega  # eq 14
    obs_rate = obs.vector_field(0.0, xhat, pixels, omega, jnp.ones(n, bool))
    err = cj.error_dynamics(x - xhat, pixels, omega, ko, lam)
    np.testing.assert_allclose(err, truth_rate - obs_rate, rtol=1e-9, atol=1e-12)


def test_true_theta_is_fixed_point(rng):
    k, pixels, omega = _random_setup(rng, 4)
    x = cj.state_from_pixels(pixels, k)
    obs = cj.Fang2011Observer.diagonal(jnp.full(6, 20.0), jnp.array([2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]))
    rate = obs.vector_field(0.0, x, pixels, omega, jnp.ones(4, bool))
    np.testing.assert_array_equal(rate[-6:], 0.0)  # e = 0 exactly
    np.testing.assert_allclose(rate, cj.transition_matrix(x, pixels) @ omega, rtol=1e-12)


def test_quaternion_rotation_matches_rodrigues():
    """The simulator's rotation integrator against the closed form for constant ω."""
    w = jnp.array([0.07, -0.12, 0.03])
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(PAPER_K)),
                     cj.SampledAngularVelocity(jnp.array([0.0, 100.0]), jnp.stack([w, w])),
                     jnp.asarray(PAPER_POINTS), (780, 582), 30.0, 3.0)
    from camobs_jax._simulate import frame_rotations
    rots = frame_rotations(sc.omega, sc.frame_times())
    t = 3.0
    theta = float(jnp.linalg.norm(w)) * t
    kx = cj._kinematics.skew(-w / jnp.linalg.norm(w))
    r = jnp.eye(3) + jnp.sin(theta) * kx + (1 - jnp.cos(theta)) * kx @ kx  # exp(-[w]x t)
    np.testing.assert_allclose(rots[-1], r, atol=1e-13)
    q = jnp.array([1.0, 0.0, 0.0, 0.0])
    # quaternion rate convention: Q' = -[ω]× Q
    dq = quaternion_rate(q, w)
    dr = jax.jvp(rotation_from_quaternion, (q,), (dq,))[1]
    np.testing.assert_allclose(dr, -cj._kinematics.skew(w), atol=1e-14)


def test_simulated_truth_consistent_with_eq11():
    """Exact-rotation pixels, differentiated numerically, obey eq 11 with the true A."""
    sc = cj.paper_scenario(PAPER_POINTS, duration=2.0)
    sc = cj.Scenario(sc.intrinsics, sc.omega, sc.points, sc.image_size, 960.0, 2.0)
    tr = cj.simulate_truth(sc)
    h = 1 / 960.0
    p = np.asarray(tr.pixels)
    # 4th-order central difference: error ~ h^4 p^(5) / 30, far below 1e-6 px/s here
    pdot_fd = (-p[4:] + 8 * p[3:-1] - 8 * p[1:-3] + p[:-4]) / (12 * h)
    k = jnp.asarray(PAPER_K)
    pdot = jax.vmap(jax.vmap(lambda pp, w: cj.pan_tilt_pixel_velocity(k, pp, w), (0, None)))(
        tr.pixels[2:-2], tr.omega[2:-2, :2])
    assert np.max(np.abs(pdot)) > 10.0  # the check is not vacuous
    np.testing.assert_allclose(pdot_fd, pdot, atol=1e-6)


def test_ramp_matches_eq29():
    sched = cj.RampIntrinsics(jnp.asarray(PAPER_K), jnp.full(4, 6.0), 6.0, 10.0)
    for t in (0.0, 6.0, 7.5, 10.0, 12.0):
        expected = PAPER_K + 6.0 * np.clip(t - 6.0, 0.0, 4.0)
        np.testing.assert_allclose(sched(t), expected)


def test_paper_noise_hits_named_coordinates():
    tr = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS))
    meas = cj.measure(tr, jax.random.PRNGKey(3), pixel_noise=cj.PaperGlobalNoise(0.1))
    d = np.asarray(meas.pixels - tr.pixels)
    # x of points 1 and 3, y of points 2 and 4 (1-based); nothing else
    noisy = np.std(d, axis=0)
    np.testing.assert_allclose(noisy[[0, 2], 0], np.sqrt(0.1), rtol=0.15)
    np.testing.assert_allclose(noisy[[1, 3], 1], np.sqrt(0.1), rtol=0.15)
    assert np.all(noisy[[0, 2], 1] == 0) and np.all(noisy[[1, 3], 0] == 0)


def test_step_noise_hits_one_frame():
    tr = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS))
    meas = cj.measure(tr, jax.random.PRNGKey(3), pixel_noise=cj.StepNoise(6.0, 3.0))
    d = np.abs(np.asarray(meas.pixels - tr.pixels)).sum(axis=(1, 2))
    assert np.count_nonzero(d) == 1 and np.isclose(tr.ts[np.argmax(d)], 6.0)


def test_random_scene_valid():
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    sc = cj.paper_scenario(PAPER_POINTS)
    pts, ok = jax.vmap(lambda k: cj.random_scene(k, sc, 6))(keys)
    assert bool(np.all(ok)) and pts.shape == (8, 6, 3)
    import equinox as eqx
    for p in pts:
        tr = cj.check_scenario(eqx.tree_at(lambda s: s.points, sc, p))
        assert bool(np.all(tr.mask))


@pytest.mark.parametrize("n", [3, 2])
def test_assumption1_too_few_points(n):
    with pytest.raises(cj.CamobsInputError, match="N >= 4"):
        cj.check_assumption_1(np.random.default_rng(0).uniform(0, 500, (n, 2)))


def test_assumption1_collinear():
    t = np.linspace(0, 1, 5)[:, None]
    with pytest.raises(cj.CamobsInputError, match="collinear"):
        cj.check_assumption_1(np.array([100.0, 50.0]) + t * np.array([300.0, 200.0]))
    # a slightly bent line passes
    pts = np.array([100.0, 50.0]) + t * np.array([300.0, 200.0])
    pts[2, 1] += 5.0
    cj.check_assumption_1(pts)


def test_assumption_1_for_many_points_is_linear_time():
    """Above 40 points the check uses the widest pair's line (the all-triples margin
    would need O(N³) memory): 2000 collinear points fail, a scattered set passes."""
    u = np.linspace(0.0, 700.0, 2000)
    with pytest.raises(cj.CamobsInputError, match="collinear"):
        cj.check_assumption_1(np.stack([u, 0.3 * u + 20.0], -1))
    rng = np.random.default_rng(0)
    cj.check_assumption_1(rng.uniform(0, 700, (2000, 2)))
    from camobs_jax._scene import _exact_margin, _line_margin, collinearity_margin
    pts = rng.uniform(0, 700, (30, 2))   # within a constant factor of the exact margin
    exact, fast = float(collinearity_margin(pts)), _line_margin(pts)
    assert exact / 4 <= fast <= exact * (1 + 1e-12)
    # the host-side (NumPy) copy of the exact margin is the traceable one
    for q in (pts, pts[:4], np.stack([u[:5], 0.3 * u[:5] + 20.0], -1)):
        np.testing.assert_allclose(_exact_margin(q), float(collinearity_margin(q)), rtol=1e-12, atol=1e-18)
