"""The lax.scan RK4 integrator (``method="scan"``) against the diffrax driver."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._estimators import gramian_observer
from camobs_jax._scan_driver import scan_states

from .helpers import PAPER_GUESS, PAPER_POINTS

RTOL = 1e-10


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b) / np.max(np.abs(b), axis=-2, keepdims=True)))


@pytest.fixture(scope="module")
def truth():
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=2.0))


@pytest.fixture(scope="module")
def guess():
    return jnp.asarray(PAPER_GUESS)


def _noisy(truth, key=0):
    return cj.measure(truth, jax.random.PRNGKey(key), pixel_noise=cj.PaperGlobalNoise(),
                      filter=cj.LowPassFilter(5.0))


def _with_dropouts(meas, cuts):
    mask = np.array(meas.mask)
    for frames, points in cuts:
        mask[frames, points] = False
    # what a lost track's pixels hold must not matter (NaN is not safe: with no track
    # seen at all the estimator's W·0 would be NaN·0)
    pixels = np.where(mask[..., None], np.asarray(meas.pixels), 1e4)
    return eqx.tree_at(lambda m: (m.mask, m.pixels), meas, (jnp.asarray(mask), jnp.asarray(pixels)))


def _both(obs, meas, guess, **kw):
    return cj.solve_observer(obs, meas, guess, **kw), cj.solve_observer(obs, meas, guess, method="scan", **kw)


@pytest.mark.parametrize("noise", ["off", "paper"])
def test_scan_equals_diffrax(truth, guess, noise):
    meas = cj.measure(truth) if noise == "off" else _noisy(truth)
    obs = gramian_observer(meas, guess)
    a, b = _both(obs, meas, guess)
    assert _rel(b.state, a.state) < RTOL
    np.testing.assert_array_equal(np.isnan(b.output_error), np.isnan(a.output_error))
    np.testing.assert_allclose(b.intrinsics, a.intrinsics, rtol=RTOL)
    np.testing.assert_array_equal(b.ts, a.ts)
    assert np.all(np.isnan(a.std)) and np.all(np.isnan(b.std)) and a.std.shape == (truth.ts.shape[0], 4)
    assert int(b.num_steps) == int(a.num_steps) == (truth.ts.shape[0] - 1) * 10
    assert bool(b.successful)


def test_scan_equals_diffrax_with_dropouts(truth, guess):
    """Dropouts of point 1 (the anchor), of other points, single frames, a lost
    frame boundary and a frame with no track at all: the last RK stage of an
    interval sees the next interval's mask, as in FramePath."""
    meas = _noisy(truth, 3)
    obs = gramian_observer(meas, guess)
    cuts = [(slice(10, 25), 0), (slice(30, 31), 2), (slice(40, 48), [1, 3]), (slice(50, 51), slice(None)),
            (slice(52, 54), 0), (slice(53, 55), 1), (slice(59, 61), 3)]
    dropped = _with_dropouts(meas, cuts)
    a, b = _both(obs, dropped, guess)
    assert np.all(np.isfinite(a.state))
    assert _rel(b.state, a.state) < RTOL
    # the dropouts matter: the answer differs from the fully observed run
    full = cj.solve_observer(obs, meas, guess, method="scan")
    assert _rel(b.state, full.state) > 1e-6


@pytest.mark.slow  # ~35 s; scan = diffrax is covered by test_scan_equals_diffrax
def test_scan_cubic_and_substeps(truth, guess):
    meas = _noisy(truth, 1)
    obs = gramian_observer(meas, guess)
    for kw in (dict(interpolation="cubic"), dict(interpolation="quadratic"), dict(substeps=3)):
        a, b = _both(obs, meas, guess, **kw)
        assert _rel(b.state, a.state) < RTOL, kw


def test_quadratic_path_is_the_causal_parabola():
    """On [t_k, t_{k+1}] the path is the parabola through samples k-1, k, k+1 (exact
    for a quadratic signal, uneven spacing included), linear on the first interval,
    and it never looks past t_{k+1}."""
    ts = jnp.array([0.0, 0.03, 0.07, 0.1, 0.14, 0.17])
    quad = lambda t: 3.0 - 2.0 * t + 40.0 * t**2
    omega = jnp.stack([quad(ts), -quad(ts)], axis=-1)
    pixels = jnp.broadcast_to(quad(ts)[:, None, None], (6, 4, 2))
    path = cj.FramePath(ts, pixels, omega, jnp.ones((6, 4), bool), "quadratic")
    for t in (0.04, 0.05, 0.09, 0.12, 0.155, 0.17):
        p, w, _ = path.evaluate(t)
        np.testing.assert_allclose(w, [quad(t), -quad(t)], rtol=1e-13)
        np.testing.assert_allclose(p, quad(t), rtol=1e-13)
    p, w, _ = path.evaluate(0.01)            # first interval: the chord
    np.testing.assert_allclose(w[0], quad(0.0) + (quad(0.03) - quad(0.0)) * (0.01 / 0.03), rtol=1e-13)
    changed = cj.FramePath(ts, pixels, omega.at[3:].add(5.0), jnp.ones((6, 4), bool), "quadratic")
    for t in (0.01, 0.04, 0.07):
        np.testing.assert_array_equal(changed.evaluate(t)[1], path.evaluate(t)[1])    # causal
    assert not np.allclose(changed.evaluate(0.08)[1], path.evaluate(0.08)[1])


@pytest.mark.slow  # ~16 s; vmapped = single runs: the sweep tests
def test_vmapped_batch_equals_diffrax_and_loop(truth, guess):
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    meas = jax.vmap(lambda k: cj.measure(truth, k, pixel_noise=cj.GaussianNoise(0.3)))(keys)
    mask = np.array(meas.mask)
    mask[1, 20:30, 0] = False  # one batch member loses point 1
    meas = eqx.tree_at(lambda m: m.mask, meas, jnp.asarray(mask))
    obs = jax.vmap(lambda m: gramian_observer(m, guess))(meas)
    scan = eqx.filter_vmap(lambda o, m: cj.solve_observer(o, m, guess, method="scan"))(obs, meas)
    ref = eqx.filter_vmap(lambda o, m: cj.solve_observer(o, m, guess))(obs, meas)
    assert scan.state.shape == ref.state.shape == (3, truth.ts.shape[0], 12)
    assert _rel(scan.state, ref.state) < RTOL
    for i in range(3):
        one = cj.solve_observer(jax.tree_util.tree_map(lambda x: x[i], obs),
                                jax.tree_util.tree_map(lambda x: x[i], meas), guess, method="scan")
        np.testing.assert_allclose(scan.state[i], one.state, rtol=1e-12, atol=1e-12)
    assert bool(jnp.all(scan.result == cj.RESULTS.successful))


class _PyTreeObserver(cj.AbstractEstimator):
    """The paper observer with a (ŷ, θ̂) tuple state: scan_states works on any pytree."""

    inner: cj.Fang2011Observer

    def init(self, pixels0, mask0, intrinsics0):
        x = self.inner.init(pixels0, mask0, intrinsics0)
        return x[:-6], x[-6:]

    def vector_field(self, t, state, pixels, omega, mask):
        d = self.inner.vector_field(t, jnp.concatenate(state), pixels, omega, mask)
        return d[:-6], d[-6:]

    def paper_state(self, state):
        return jnp.concatenate(state)


@pytest.mark.slow  # ~18 s; pytree states: the EKF and filtered-LS tests
def test_any_estimator_with_pytree_state(truth, guess):
    meas = _noisy(truth, 2)
    obs = gramian_observer(meas, guess)
    a, b = _both(_PyTreeObserver(obs), meas, guess)
    assert _rel(b.state, a.state) < RTOL
    ys = scan_states(_PyTreeObserver(obs), meas, _PyTreeObserver(obs).init(meas.pixels[0], meas.mask[0], guess))
    assert isinstance(ys, tuple) and ys[1].shape == (truth.ts.shape[0], 6)


@pytest.mark.slow  # ~27 s; gradients: test_solve's finite-difference test and test_tune's
def test_scan_is_differentiable(truth, guess):
    meas = cj.measure(truth)
    obs = gramian_observer(meas, guess)

    def final_fx(log_scale, method):
        o = cj.Fang2011Observer(obs.k_output, jnp.exp(log_scale) * obs.gain)
        return cj.solve_observer(o, meas, guess, method=method).intrinsics[-1, 0]

    g_rev = jax.grad(final_fx)(0.0, "scan")
    g_fwd = jax.jacfwd(final_fx)(0.0, "scan")
    h = 1e-4
    fd = (final_fx(h, "scan") - final_fx(-h, "scan")) / (2 * h)
    assert abs(float(g_rev)) > 1e-3
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-10)
    np.testing.assert_allclose(g_rev, fd, rtol=1e-5)


def test_bad_input_errors(truth, guess):
    meas = cj.measure(truth)
    obs = gramian_observer(meas, guess)
    with pytest.raises(ValueError, match="method"):
        cj.solve_observer(obs, meas, guess, method="euler")
    with pytest.raises(ValueError, match="RK4"):
        cj.solve_observer(obs, meas, guess, method="scan", solver=diffrax.Tsit5())
    with pytest.raises(ValueError, match="interpolation"):
        cj.solve_observer(obs, meas, guess, method="scan", interpolation="spline")
    with pytest.raises(ValueError, match="substeps"):
        cj.solve_observer(obs, meas, guess, method="scan", substeps=0)
    with pytest.raises(ValueError, match="substeps"):
        scan_states(obs, meas, obs.init(meas.pixels[0], meas.mask[0], guess), substeps=0)
    with pytest.raises(cj.CamobsInputError, match="2N-2"):
        cj.solve_observer(cj.Fang2011Observer(jnp.ones(5), obs.gain), meas, guess, method="scan")
    bad_gain = obs.gain.at[0, 1].add(1.0)
    with pytest.raises(cj.CamobsInputError, match="symmetric"):
        cj.solve_observer(cj.Fang2011Observer(obs.k_output, bad_gain), meas, guess, method="scan")
