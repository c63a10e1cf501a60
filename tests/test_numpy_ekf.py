"""The NumPy EKF baseline (tests/_numpy_ekf.py, the baseline of benchmarks/bench_ekf.py)
against the JAX ``PixelEKF`` on the same inputs, batch against batch: mean and
covariance at every frame, the reported std and the dropped tracks."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj

from ._numpy_ekf import NumpyEKF
from .helpers import PAPER_GUESS, PAPER_POINTS


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _stack(recs):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *recs)


def _jax(opts, batched, meas, guess, p0=None, **kw):
    """vmap of solve_observer over runs; ``batched`` options vary per run."""
    def one(b, m, p):
        return cj.solve_observer(cj.PixelEKF(**opts, **b), m, guess, method="scan", save_state=True,
                                 initial_pixels=p, throw=False, **kw)
    return eqx.filter_vmap(one)(batched, meas, p0)


def _agree(sol, ref, tol=1e-12):   # measured: 1e-13 (mean), 3e-14 (cov, std)
    st = sol.estimator_state
    assert np.all(np.isfinite(ref["mean"])) and np.all(np.isfinite(ref["cov"]))
    assert _rel(st.mean, ref["mean"]) < tol
    assert _rel(st.cov, ref["cov"]) < tol
    assert _rel(sol.std, ref["std"]) < tol
    np.testing.assert_array_equal(np.asarray(sol.dropped), ref["dropped"])


def test_recommended_configuration_matches_jax():
    """What ``[observer] kind = "ekf"`` runs: one quadratic-interpolated RK4 step per
    frame, the gate, the first second relinearised; three runs with their own noise."""
    truth = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=2.0))
    stds = np.array([0.316, 0.2, 0.5])
    meas = _stack([cj.measure(truth, jax.random.PRNGKey(i), pixel_noise=cj.GaussianNoise(s))
                   for i, s in enumerate(stds)])
    opts = dict(relinearise_at=1.0)
    sol = _jax(opts, dict(pixel_std=jnp.asarray(stds)), meas, jnp.asarray(PAPER_GUESS), substeps=1,
               interpolation="quadratic")
    ref = NumpyEKF(3, 4, pixel_std=stds, **opts).run(
        meas.ts[0], meas.pixels, meas.omega, meas.mask, PAPER_GUESS, substeps=1, interpolation="quadratic",
        save_cov=True)
    _agree(sol, ref)
    # a real run: far from the guess at the end, and the second pass changed the estimate
    assert np.all(np.abs(ref["mean"][:, -1, 8] - PAPER_GUESS[0]) > 150)
    plain = NumpyEKF(3, 4, pixel_std=stds).run(meas.ts[0], meas.pixels, meas.omega, meas.mask, PAPER_GUESS)
    np.testing.assert_array_equal(plain["mean"][:, :30], ref["mean"][:, :30])
    assert np.max(np.abs(plain["mean"][:, -1, 8:] - ref["mean"][:, -1, 8:])) > 1e-3


@pytest.fixture(scope="module")
def hard_case():
    """Five tracks with a late one, losses and a frame with none, a track that walks
    off (the gate drops it), a gyro bias in the state, gyro noise, both walks, σ per
    track and axis, a start offset, linear interpolation with two RK4 steps a frame."""
    truth = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS + [[0.25, 0.15, 3.2]], duration=1.5))
    recs = []
    for i in range(2):
        m = cj.measure(truth, jax.random.PRNGKey(10 + i), pixel_noise=cj.GaussianNoise(0.3), gyro_std=0.002,
                       gyro_bias=jnp.array([0.003, -0.002]))
        mask = np.array(m.mask)
        pixels = np.array(m.pixels)
        mask[: 8 + 4 * i, 4] = False        # late track
        mask[15:25, 0] = False              # point 1 lost
        mask[30, :] = False                 # no track at all
        pixels[20:, 2] += np.arange(pixels.shape[0] - 20)[:, None] * (2.0 + i)   # walks off: dropped
        pixels = np.where(mask[..., None], pixels, np.nan)
        recs.append(eqx.tree_at(lambda r: (r.mask, r.pixels), m, (jnp.asarray(mask), jnp.asarray(pixels))))
    meas = _stack(recs)
    std = np.stack([np.full((5, 2), 0.3), np.where(np.arange(10).reshape(5, 2) % 3 == 0, 0.4, 0.25)])
    batched = dict(pixel_std=std, gyro_std=np.array([0.002, 0.003]), intrinsics_walk=np.array([[0.5, 0.4, 0.3, 0.2],
                                                                                               [0.0, 1.0, 0.0, 0.5]]))
    opts = dict(start_offset=1.5, intrinsics_prior_std=(200.0, 150.0, 50.0, 40.0), bias_prior_std=(0.01, 0.02, 0.005),
                bias_walk=(1e-3, 1e-3, 5e-4), estimate_bias=True, relinearise_at=0.5)
    sign = np.where((np.arange(5)[:, None] + np.arange(2)) % 2 == 0, 1.0, -1.0)
    p0 = np.where(np.asarray(meas.mask[:, 0])[..., None], np.nan_to_num(np.asarray(meas.pixels[:, 0])) + 1.5 * sign, 0.0)
    kw = dict(substeps=2, interpolation="linear")
    sol = _jax(opts, jax.tree_util.tree_map(jnp.asarray, batched), meas, jnp.asarray(PAPER_GUESS), jnp.asarray(p0),
               **kw)
    ref = NumpyEKF(2, 5, **opts, **batched).run(meas.ts[0], meas.pixels, meas.omega, meas.mask, PAPER_GUESS,
                                                initial_pixels=p0, save_cov=True, **kw)
    return meas, sol, ref


def test_everything_else_matches_jax(hard_case):
    meas, sol, ref = hard_case
    assert ref["mean"].shape == (2, 46, 17)
    _agree(sol, ref)


def test_the_hard_case_exercises_each_branch(hard_case):
    """Not vacuous: the late track joined, the walking track was dropped (and only it),
    the bias moved, and the per-run walks differ."""
    meas, _, ref = hard_case
    assert np.all(ref["dropped"][:, -1] == [False, False, True, False, False])
    assert not ref["dropped"][:, 20].any()
    cov = ref["cov"]
    assert np.all(cov[0, 7, 8:10, :8] == 0) and np.all(cov[0, 8, 8:10, 10:14] == 0)   # joins at frame 8
    assert np.all(cov[0, 12, 8:10, 10:14] != 0)
    assert np.all(np.abs(ref["mean"][:, -1, 14:16]) > 1e-4)
    assert not np.allclose(ref["std"][0, -1], ref["std"][1, -1], rtol=0.05)
