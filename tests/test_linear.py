"""Linear least squares on the filtered regression of eq 14-15."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._linear import calibrate_linear, filtered_regression, pair_indices
from camobs_jax._motion import MultisineAngularVelocity
from camobs_jax._recording import recording_from_arrays as tracks_from_arrays

from .helpers import PAPER_K, PAPER_POINTS
from .test_io import PAPER5, scene_arrays, with_dropouts

ROLL = MultisineAngularVelocity(
    jnp.array([[0.07, 0.02], [0.1, 0.03], [0.1, 0.04]]),
    jnp.array([[0.13, 0.4], [0.25, 0.33], [0.2, 0.45]]),
    jnp.array([[0.0, 1.0], [0.5, 0.0], [1.0, 2.0]]),
)


def test_noise_free_is_exact():
    t, om, px = scene_arrays()
    res = calibrate_linear(tracks_from_arrays(t, om[:, :2], px, (780, 582)))
    assert bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.intrinsics), PAPER_K, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(res.principal_point_alt), PAPER_K[2:], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(res.theta), np.asarray(cj.theta_from_intrinsics(PAPER_K)), rtol=1e-5)


def test_filtered_rows_hold_at_the_true_theta():
    """λ(g - H[g]) = λ(G - H[G]) θ row by row: the same filter on both sides."""
    t, om, px = scene_arrays()
    tracks = tracks_from_arrays(t, om[:, :2], px, (780, 582))
    lhs, rhs, weight = filtered_regression(tracks, 2.0, pair_indices(4))
    pred = jnp.einsum("tprc,c->tpr", rhs, cj.theta_from_intrinsics(jnp.asarray(PAPER_K)))
    assert bool(jnp.all(weight))
    scale = float(jnp.max(jnp.abs(lhs)))
    assert scale > 1.0  # a real signal (px/s)
    assert float(jnp.max(jnp.abs(lhs - pred))) < 1e-5 * scale


def test_dropouts_including_track_1():
    t, om, px = scene_arrays(PAPER5)
    tracks = tracks_from_arrays(t, om[:, :2], with_dropouts(px, t), (780, 582))
    res = calibrate_linear(tracks)
    assert bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.intrinsics), PAPER_K, rtol=1e-5)
    # Fewer rows than without dropouts: the lost pairs are left out, not zero-filled.
    full = calibrate_linear(tracks_from_arrays(t, om[:, :2], px, (780, 582)))
    assert int(res.num_rows) < int(full.num_rows)


def test_roll_rate_is_used():
    t, om, px = scene_arrays(omega=ROLL)
    assert np.max(np.abs(om[:, 2])) > 0.05
    res = calibrate_linear(tracks_from_arrays(t, om, px, (780, 582)))
    assert bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.intrinsics), PAPER_K, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(res.roll_ratios), [PAPER_K[0] / PAPER_K[1], PAPER_K[1] / PAPER_K[0]],
                               rtol=1e-5)
    # Dropping ωz (the pan-tilt regression of the paper) leaves a visible bias, and
    # the fit says so: the estimate does not explain the tracks.
    pan_tilt = calibrate_linear(tracks_from_arrays(t, om[:, :2], px, (780, 582)), throw=False)
    assert np.max(np.abs(np.asarray(pan_tilt.intrinsics) / PAPER_K - 1)) > 1e-3
    assert cj.result_name(pan_tilt.result) == "implausible"
    with pytest.raises(cj.EstimationError, match="implausible"):
        calibrate_linear(tracks_from_arrays(t, om[:, :2], px, (780, 582)))


def test_vmap_matches_single_runs():
    truth = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=5.0))
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    tracks = eqx.filter_vmap(
        lambda k: cj.measure(truth, k, pixel_noise=cj.GaussianNoise(0.316)))(keys)
    batched = eqx.filter_vmap(calibrate_linear)(tracks)
    for i in range(3):
        one = calibrate_linear(jax.tree_util.tree_map(lambda x: x[i], tracks))
        np.testing.assert_allclose(np.asarray(batched.intrinsics[i]), np.asarray(one.intrinsics), rtol=1e-9)
    # Noisy but sane: the closed form lands within 15 % (it is biased by noise in W).
    assert bool(jnp.all(batched.successful))
    assert float(jnp.max(jnp.abs(batched.intrinsics[:, :2] / PAPER_K[None, :2] - 1))) < 0.15
