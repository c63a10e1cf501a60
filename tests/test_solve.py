"""The diffrax driver: vmapping, gains of Lemma 1, interpolation, gradients."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj

from .helpers import PAPER_GUESS, PAPER_POINTS


@pytest.fixture(scope="module")
def truth():
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=3.0))


def _obs(scale):
    return cj.Fang2011Observer.diagonal(jnp.full(6, 20.0), scale * jnp.array([2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]))


@pytest.mark.slow  # ~20 s; vmapped runs = single runs: the sweep tests
def test_vmap_over_gains_and_noise_equals_loop(truth):
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    meas = jax.vmap(lambda k: cj.measure(truth, k, pixel_noise=cj.GaussianNoise(0.3)))(keys)
    scales = jnp.array([0.5, 1.0, 4.0])
    obs = jax.vmap(_obs)(scales)
    guess = jnp.asarray(PAPER_GUESS)
    batched = eqx.filter_vmap(lambda o, m: cj.solve_observer(o, m, guess))(obs, meas)
    for i in range(3):
        m_i = jax.tree_util.tree_map(lambda a: a[i], meas)
        single = cj.solve_observer(_obs(scales[i]), m_i, guess)
        np.testing.assert_allclose(batched.state[i], single.state, rtol=1e-12, atol=1e-12)
    assert bool(jnp.all(batched.result == cj.RESULTS.successful))
    assert batched.intrinsics.shape == (3, truth.ts.shape[0], 4)
    # different gains give different answers: the vmap did not collapse the batch
    assert float(jnp.abs(batched.theta[0, -1] - batched.theta[2, -1]).max()) > 1e-9


def test_full_spd_gain_and_diagonal_agree_when_diagonal(truth):
    meas = cj.measure(truth)
    guess = jnp.asarray(PAPER_GUESS)
    d = _obs(1.0)
    full = cj.Fang2011Observer(d.k_output, jnp.asarray(np.asarray(d.gain)))
    np.testing.assert_array_equal(cj.solve_observer(d, meas, guess).state, cj.solve_observer(full, meas, guess).state)


@pytest.mark.slow  # ~12 s
def test_substeps_converge_and_cubic_path(truth):
    meas = cj.measure(truth)
    guess = jnp.asarray(PAPER_GUESS)
    obs = _obs(1.0)
    a = cj.solve_observer(obs, meas, guess, substeps=10).state
    b = cj.solve_observer(obs, meas, guess, substeps=40).state
    assert np.max(np.abs(a - b) / (np.abs(b) + 1e-3)) < 1e-6  # RK4 at 10 substeps is converged
    c = cj.solve_observer(obs, meas, guess, interpolation="cubic").state
    assert np.max(np.abs(c - a)) > 0  # a different path
    np.testing.assert_allclose(c[:, -6:], a[:, -6:], rtol=1e-2)
    with pytest.raises(ValueError, match="interpolation"):
        cj.solve_observer(obs, meas, guess, interpolation="spline")


def test_forward_mode_gradient_matches_finite_differences(truth):
    meas = cj.measure(truth)
    guess = jnp.asarray(PAPER_GUESS)

    def final_fx(log_scale):
        sol = cj.solve_observer(_obs(jnp.exp(log_scale)), meas, guess, adjoint=diffrax.ForwardMode())
        return sol.intrinsics[-1, 0]

    g = jax.jacfwd(final_fx)(0.0)
    h = 1e-4
    fd = (final_fx(h) - final_fx(-h)) / (2 * h)
    assert abs(float(g)) > 1e-3
    np.testing.assert_allclose(g, fd, rtol=1e-5)


@pytest.mark.parametrize("method", ["diffrax", "scan"])
def test_bad_measurements_fail_clearly_not_as_nan(truth, method):
    meas = cj.measure(truth, jax.random.PRNGKey(0))
    guess = jnp.asarray(PAPER_GUESS)
    nan_px = meas.pixels.at[5, 2, 0].set(jnp.nan)
    with pytest.raises(cj.CamobsInputError, match=r"NaN where marked observed \(frame 5, track 3\)"):
        cj.solve_observer(_obs(1.0), cj.Recording(meas.ts, nan_px, meas.omega, meas.mask, image_size=meas.image_size),
                          guess, method=method)
    still = cj.Recording(meas.ts, meas.pixels, jnp.zeros_like(meas.omega), meas.mask, image_size=meas.image_size)
    with pytest.raises(cj.CamobsInputError, match=r"no excitation: .* about x \(tilt\)"):
        cj.solve_observer(_obs(1.0), still, guess, method=method)
    # The same NaN is fine where the track is marked missing.
    lost = cj.Recording(meas.ts, nan_px, meas.omega, meas.mask.at[5, 2].set(False), image_size=meas.image_size)
    sol = cj.solve_observer(_obs(1.0), lost, guess, method=method)
    assert bool(jnp.all(jnp.isfinite(sol.state)))


def test_solve_checks_assumption_1_at_the_first_frame(truth):
    meas = cj.measure(truth, jax.random.PRNGKey(0))
    guess = jnp.asarray(PAPER_GUESS)
    three = cj.Recording(meas.ts, meas.pixels[:, :3], meas.omega, meas.mask[:, :3], image_size=meas.image_size)
    with pytest.raises(cj.CamobsInputError, match="N >= 4"):
        cj.solve_observer(cj.Fang2011Observer.diagonal(jnp.full(4, 20.0), jnp.ones(6)), three, guess)
    line = cj.simulate_truth(cj.paper_scenario([[-0.3, 0.0, 3.0], [0.4, 0.0, 2.5], [0.1, 0.0, 4.0],
                                                [-0.2, 0.0, 3.5]], duration=1.0))
    with pytest.raises(cj.CamobsInputError, match="collinear"):
        cj.solve_observer(_obs(1.0), cj.measure(line, jax.random.PRNGKey(0)), guess)
