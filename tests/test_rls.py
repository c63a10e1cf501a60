"""The filtered least-squares estimator (beyond the paper): the regression identity
it rests on, a NumPy RK4 reference of its four equations, convergence, bad gains."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._estimators import gramian_observer, least_squares_estimator

from ._numpy_rk4 import rk4_frames, sample
from .helpers import PAPER_GUESS, PAPER_POINTS


@pytest.fixture(scope="module")
def run():
    truth = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS))
    meas = cj.measure(truth, jax.random.PRNGKey(0))
    guess = jnp.asarray(PAPER_GUESS)
    est = least_squares_estimator(meas, guess)
    return truth, meas, guess, est


def _states(est, meas, guess):
    from camobs_jax._scan_driver import scan_states

    y0 = est.init(meas.pixels[0], meas.mask[0], guess)
    return scan_states(est, meas, y0)


def test_filtered_regression_holds_at_the_true_theta(run):
    """ζ = y - y_f = Φ θ for the true θ (eq 14 through the filter; no derivative of y)."""
    truth, meas, guess, est = run
    y_f, phi, _, _ = _states(est, meas, guess)
    zeta = jax.vmap(cj.output_from_pixels)(meas.pixels) - y_f
    theta = cj.theta_from_intrinsics(truth.intrinsics[0])
    resid = zeta - phi @ theta
    assert float(jnp.max(jnp.abs(zeta))) > 1.0           # the regression is not trivially zero (px)
    # only the linear interpolation of the pixels between frames breaks it
    assert float(jnp.max(jnp.abs(resid))) < 2e-3 * float(jnp.max(jnp.abs(zeta)))


def _numpy_rk4(ts, pixels, omega, est, theta0, substeps=10):
    """RK4 of y_f' = k(y - y_f), Φ' = -kΦ + W, θ' = PΦᵀ(ζ - Φθ), P' = βP - PΦᵀΦP."""
    k, beta = float(est.k_filter), float(est.forgetting)
    n = pixels.shape[1]

    def w_of(p, w):
        return np.asarray(cj.regressor(jnp.asarray(p), jnp.asarray(w)))

    def f(t, x):
        p, w = sample(ts, pixels, t), sample(ts, omega, t)
        m = 2 * n - 2
        yf, phi, th, pm = x[:m], x[m : m + 6 * m].reshape(m, 6), x[7 * m : 7 * m + 6], x[7 * m + 6 :].reshape(6, 6)
        y = (p[1:] - p[0]).reshape(-1)
        eps = (y - yf) - phi @ th
        dp = beta * pm - pm @ phi.T @ phi @ pm
        return np.concatenate([k * (y - yf), (-k * phi + w_of(p, w)).ravel(), pm @ phi.T @ eps,
                               (0.5 * (dp + dp.T)).ravel()])

    m = 2 * n - 2
    x = np.concatenate([(pixels[0, 1:] - pixels[0, 0]).reshape(-1), np.zeros(6 * m), theta0, np.asarray(est.p0).ravel()])
    return rk4_frames(ts, f, x, substeps)


def test_matches_numpy_reference_both_drivers():
    truth = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=1.0))
    meas = cj.measure(truth, jax.random.PRNGKey(2), pixel_noise=cj.GaussianNoise(0.3))
    guess = jnp.asarray(PAPER_GUESS)
    est = least_squares_estimator(meas, guess, forgetting=0.2)
    ref = _numpy_rk4(np.asarray(meas.ts), np.asarray(meas.pixels), np.asarray(meas.omega), est,
                     np.asarray(cj.theta_from_intrinsics(guess)))
    theta_ref = ref[:, 42:48]
    for method in ("diffrax", "scan"):
        sol = cj.solve_observer(est, meas, guess, method=method)
        assert np.max(np.abs(np.asarray(sol.theta[-1]) / np.asarray(sol.theta[0]) - 1)) > 1e-3   # it moved
        np.testing.assert_allclose(np.asarray(sol.theta), theta_ref, rtol=1e-9)


def test_converges_faster_than_the_gradient_observer_and_p_stays_spd(run):
    truth, meas, guess, est = run
    ls = cj.solve_observer(est, meas, guess, method="scan")
    rec = cj.solve_observer(gramian_observer(meas, guess), meas, guess, method="scan")
    band = lambda sol: float(cj.settle_time(truth.ts, jnp.all(cj.relative_error(sol.intrinsics, truth.intrinsics)
                                                              <= 0.01, -1)))
    t_ls, t_rec = band(ls), band(rec)
    assert t_ls < 3.0 and t_ls < t_rec          # measured: 2.6 s vs 7.1 s
    p = _states(est, meas, guess)[3]
    assert float(jnp.min(jnp.linalg.eigvalsh(p))) > 0


def test_bad_gains_fail_clearly(run):
    _, meas, guess, est = run
    for bad, match in [(cj.FilteredLeastSquares(jnp.asarray(-1.0), est.p0, est.forgetting), "k_filter"),
                       (cj.FilteredLeastSquares(est.k_filter, -est.p0, est.forgetting), "positive definite"),
                       (cj.FilteredLeastSquares(est.k_filter, est.p0, jnp.asarray(-0.1)), "forgetting")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            cj.solve_observer(bad, meas, guess)
