"""Robust batch estimation: Huber / Cauchy IRLS, the per-track outlier test, and the
robust default of ``camobs-jax estimate --method batch``."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax import cli
from camobs_jax._batch import calibrate_batch
from camobs_jax._errors import CamobsInputError
from camobs_jax._tracks import save_tracks

from .helpers import PAPER_K, PAPER_POINTS

SIGMA = 0.3
DURATION = 5.0
# The paper's 4 points and 4 more, static, in the image for the whole eq 27 motion.
EXTRA = [[0.3, 0.25, 3.2], [-0.4, -0.05, 3.0], [0.05, -0.25, 2.7], [-0.1, 0.1, 3.8]]
POINTS = PAPER_POINTS + EXTRA
# Tracks 2 and 6 follow something moving: drifts of a few px/s (a point on a moving
# object), on top of the same pixel noise.
OUTLIERS = (2, 6)
DRIFT = np.array([[3.0, -2.0], [-2.5, 2.5]])   # px/s


@pytest.fixture(scope="module")
def truth():
    return cj.simulate_truth(cj.paper_scenario(POINTS, duration=DURATION))


def noisy(truth, key, outliers=True):
    meas = cj.measure(truth, jax.random.PRNGKey(key), pixel_noise=cj.GaussianNoise(SIGMA))
    if not outliers:
        return meas
    t = np.asarray(meas.ts)[:, None]
    px = np.asarray(meas.pixels).copy()
    for n, v in zip(OUTLIERS, DRIFT):
        px[:, n] += t * v
    return eqx.tree_at(lambda r: r.pixels, meas, jnp.asarray(px))


@pytest.fixture(scope="module")
def with_outliers(truth):
    return noisy(truth, 11)


@pytest.mark.parametrize("loss", ["huber", pytest.param("cauchy", marks=pytest.mark.slow)])   # cauchy: same code path
def test_outlier_tracks_rejected_and_estimate_unbiased(with_outliers, loss):
    plain = calibrate_batch(with_outliers)
    rob = calibrate_batch(with_outliers, loss=loss)
    assert bool(rob.successful)
    rejected = np.nonzero(np.asarray(rob.rejected_tracks))[0]
    assert rejected.tolist() == list(OUTLIERS)
    assert not np.any(np.asarray(plain.rejected_tracks))
    # Rejected tracks carry no weight; the inliers are mostly at weight 1.
    w = np.asarray(rob.weights)
    assert np.all(w[:, list(OUTLIERS)] == 0.0)
    inl = np.delete(w, OUTLIERS, axis=1)
    assert np.all((inl > 0) & (inl <= 1))
    if loss == "huber":
        assert np.median(inl) == 1.0
    else:
        assert np.median(inl) > 0.8, np.median(inl)
    err_rob = (np.asarray(rob.intrinsics) - PAPER_K) / np.asarray(rob.std)
    err_ml = (np.asarray(plain.intrinsics) - PAPER_K) / np.asarray(plain.std)
    print(loss, "robust error / std", err_rob, "plain ML error / std", err_ml,
          "robust error px", np.asarray(rob.intrinsics) - PAPER_K, "ML error px", np.asarray(plain.intrinsics) - PAPER_K)
    assert np.all(np.abs(err_rob) < 2.5), err_rob
    assert np.max(np.abs(err_ml)) > 10, err_ml
    # σ̂ from the inliers is the pixel noise; the ML σ̂ is inflated by the drifts.
    assert 0.9 * SIGMA < float(rob.noise_std) < 1.1 * SIGMA
    assert float(plain.noise_std) > 2 * SIGMA
    # The test statistic: outliers far above the threshold, inliers near the Rayleigh median 1.18.
    stat = np.asarray(rob.track_residual)
    assert np.all(stat[list(OUTLIERS)] > 10) and np.all(np.delete(stat, OUTLIERS) < 1.6)
    # The rejected tracks' bearings are not estimated: NaN rows in full_covariance.
    bad = [4 + 2 * n + i for n in OUTLIERS for i in range(2)]
    cov = np.asarray(rob.full_covariance)
    assert np.all(np.isnan(cov[bad])) and np.all(np.isfinite(np.delete(np.delete(cov, bad, 0), bad, 1)))


def test_clean_data_robust_equals_ml_and_rejects_nothing(truth):
    meas = noisy(truth, 12, outliers=False)
    plain = calibrate_batch(meas)
    for loss in ("huber", "cauchy"):
        rob = calibrate_batch(meas, loss=loss)
        assert bool(rob.successful) and not np.any(np.asarray(rob.rejected_tracks))
        diff = (np.asarray(rob.intrinsics) - np.asarray(plain.intrinsics)) / np.asarray(plain.std)
        print(loss, "robust - ML, in ML std", diff, "std ratio", np.asarray(rob.std) / np.asarray(plain.std))
        assert np.all(np.abs(diff) < 0.3), diff
        # The sandwich std is that of a 98 %-efficient estimator: a few % above ML's.
        ratio = np.asarray(rob.std) / np.asarray(plain.std)
        assert np.all((ratio > 0.97) & (ratio < 1.2)), ratio
    # A single-frame glitch is down-weighted, not a reason to reject its track.
    px = np.asarray(meas.pixels).copy()
    px[75, 1] += [8.0, -6.0]
    rob = calibrate_batch(eqx.tree_at(lambda r: r.pixels, meas, jnp.asarray(px)), loss="huber")
    assert not np.any(np.asarray(rob.rejected_tracks))
    assert float(rob.weights[75, 1]) < 0.1   # c/r = 1.94 / (10 px / 0.3 px)


def test_vmap_over_trials_with_robust_loss(truth):
    keys = [21, 22, 23]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[noisy(truth, k) for k in keys])
    fit = eqx.filter_jit(eqx.filter_vmap(lambda r: calibrate_batch(r, loss="huber")))
    res = fit(stacked)
    assert res.intrinsics.shape == (3, 4) and res.rejected_tracks.shape == (3, len(POINTS))
    assert bool(jnp.all(res.successful))
    for i, k in enumerate(keys):
        one = calibrate_batch(noisy(truth, k), loss="huber")
        np.testing.assert_allclose(np.asarray(res.intrinsics[i]), np.asarray(one.intrinsics), rtol=1e-8)
        np.testing.assert_array_equal(np.asarray(res.rejected_tracks[i]), np.asarray(one.rejected_tracks))
        assert np.nonzero(np.asarray(one.rejected_tracks))[0].tolist() == list(OUTLIERS)


@pytest.mark.slow   # the general path with a robust loss is also test_gyro_noise_path_robust[noise]
def test_general_path_robust(with_outliers):
    """The gyro-stream model (here: the frame-rate gyro given as a raw stream, on the
    first 2 s to keep its dense LM quick) takes the robust loss too: it rejects the
    drifting tracks and lands within its std of the truth, where plain ML does not."""
    short = with_outliers.select(slice(0, 61), np.arange(len(POINTS)))
    kw = dict(gyro_t=short.ts, gyro=short.omega[:, :2])
    res = calibrate_batch(short, loss="huber", **kw)
    plain = calibrate_batch(short, **kw)
    assert bool(res.successful) and float(res.gyro_std) == 0.0
    assert np.nonzero(np.asarray(res.rejected_tracks))[0].tolist() == list(OUTLIERS)
    err = (np.asarray(res.intrinsics) - PAPER_K) / np.asarray(res.std)
    err_ml = (np.asarray(plain.intrinsics) - PAPER_K) / np.asarray(plain.std)
    print("general path: robust error / std", err, "plain", err_ml)
    assert np.all(np.abs(err) < 2.5) and np.max(np.abs(err_ml)) > 3   # 2 s: drifts of 5-7 px


@pytest.mark.parametrize("kwargs, message", [
    (dict(loss="l2"), "loss must be one of linear, huber, cauchy, got 'l2'"),
    (dict(loss="Huber"), "loss must be one of linear, huber, cauchy, got .Huber."),
    (dict(loss="huber", loss_c=-1.0), "loss_c must be a number > 0"),
    (dict(loss="huber", robust_rounds=0), "robust_rounds must be an integer >= 1"),
    (dict(loss="cauchy", reject_threshold=float("nan")), "reject_threshold must be a number > 0"),
])
def test_bad_loss_options(with_outliers, kwargs, message):
    with pytest.raises(CamobsInputError, match=message):
        calibrate_batch(with_outliers, **kwargs)


def test_cli_default_is_robust_and_writes_rejections(with_outliers, tmp_path, capsys):
    path = tmp_path / "tracks.npz"
    save_tracks(path, with_outliers)
    out, out_lin = tmp_path / "robust.json", tmp_path / "linear.json"
    assert cli.main(["estimate", str(path), "--method", "batch", "--out", str(out)]) == 0, capsys.readouterr()
    # Plain ML takes every track as an inlier: the outlier tracks are not explained.
    assert cli.main(["estimate", str(path), "--method", "batch", "--loss", "linear", "--out", str(out_lin)]) == 1
    rob, lin = json.loads(out.read_text()), json.loads(out_lin.read_text())
    assert lin["status"] == "model_mismatch" and rob["status"] == "successful"
    assert set(lin["adequacy"]["poorly_explained_tracks"]) >= {n + 1 for n in OUTLIERS}
    assert rob["loss"] == "huber" and lin["loss"] == "linear"
    # 1-based file columns, as ``tracks_used`` of the online methods.
    assert rob["rejected_tracks"] == [n + 1 for n in OUTLIERS] and lin["rejected_tracks"] == []
    w = rob["track_weights"]
    assert len(w) == len(POINTS) and all(w[n] == 0.0 for n in OUTLIERS)
    assert all(0.8 < w[n] <= 1.0 for n in range(len(POINTS)) if n not in OUTLIERS)
    k_rob = np.array([rob[n] for n in cj.INTRINSIC_NAMES])
    k_lin = np.array([lin[n] for n in cj.INTRINSIC_NAMES])
    std = np.array([rob[f"{n}_std"] for n in cj.INTRINSIC_NAMES])
    assert np.all(np.abs(k_rob - PAPER_K) < 2.5 * std) and np.max(np.abs(k_lin - PAPER_K) / std) > 10
    with pytest.raises(SystemExit):
        cli.main(["estimate", str(path), "--loss", "l1", "--out", str(out)])
    assert "invalid choice: 'l1'" in capsys.readouterr().err
    # --loss applies to the batch fit only.
    assert cli.main(["estimate", str(path), "--method", "linear", "--loss", "huber", "--out", str(out_lin)]) == 2


@pytest.mark.parametrize("n_bias", [0, 2])
def test_structured_normal_equations_match_jacfwd(with_outliers, n_bias):
    """The LM's per-track normal equations (analytic Jacobian, frames-minor layout)
    are Σ w JᵀJ and Σ w Jᵀe of ``jax.jacfwd`` of the residual, with robust weights
    and missing observations."""
    from camobs_jax._batch import ReprojectionModel
    from camobs_jax._batch import place_blocks as _place_blocks
    from camobs_jax._batch._frame import _frame_kernel

    rec = with_outliers.select(slice(0, 40), np.arange(len(POINTS)))
    mask = np.asarray(rec.mask).copy()
    mask[5:12, 1] = False
    mask[:20, 3] = False
    rec = eqx.tree_at(lambda r: r.mask, rec, jnp.asarray(mask))
    model = ReprojectionModel.from_tracks(rec, n_bias=n_bias)
    n = model.n_points
    rng = np.random.default_rng(3)
    x = model.pack(PAPER_K * 1.01, np.asarray(POINTS)[:, :2] / np.asarray(POINTS)[:, 2:] + 0.01,
                   np.array([0.002, -0.001])[:n_bias] if n_bias else None)
    w = jnp.asarray(rng.uniform(0.2, 1.0, mask.shape) * mask)

    @eqx.filter_jit
    def both(model, x, w):
        cost, blocks, gl, e = _frame_kernel(model)(x, w.T)
        return cost, *_place_blocks(blocks, gl, n, n_bias), e, model.jacobian(x), model.residuals(x)

    cost, h, g, e, jac, r = both(model, x, w)
    jac, r = np.asarray(jac), np.asarray(r)           # ∂residual/∂x = -∂pred/∂x
    wr = np.repeat(np.asarray(w).reshape(-1), 2)
    np.testing.assert_allclose(np.asarray(h), jac.T @ (wr[:, None] * jac), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(g), -jac.T @ (wr * r), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(float(cost), 0.5 * np.sum(wr * r**2), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(e).reshape(-1), r, atol=1e-12)


@pytest.mark.parametrize("extra", [dict(), pytest.param(dict(estimate_time_offset=True), marks=pytest.mark.slow)],
                         ids=["noise", "noise+offset"])
def test_gyro_noise_path_robust(with_outliers, extra):
    """With gyro noise modelled (the Schur-complement LM), the rejected tracks'
    bearings have no information (zero rows in S): the fit still converges, its std
    is finite and the bearings' rows of ``full_covariance`` are NaN."""
    short = with_outliers.select(slice(0, 61), np.arange(len(POINTS)))
    res = calibrate_batch(short, loss="huber", gyro_std=0.002, throw=False, **extra)
    assert cj.result_name(res.result) == "successful"
    assert np.all(np.isfinite(np.asarray(res.std)))
    assert np.nonzero(np.asarray(res.rejected_tracks))[0].tolist() == list(OUTLIERS)
    err = (np.asarray(res.intrinsics) - PAPER_K) / np.asarray(res.std)
    print("gyro-noise path: robust error / std", err, extra)
    assert np.all(np.abs(err) < 3.0), err
    cov = np.asarray(res.full_covariance)
    bad = [4 + 2 * n + i for n in OUTLIERS for i in range(2)]
    assert np.all(np.isnan(cov[bad])) and np.all(np.isnan(cov[:, bad]))
    assert np.all(np.isfinite(np.delete(np.delete(cov, bad, 0), bad, 1)))


def test_irls_unsettled_is_its_own_result_and_median_ignores_non_finite():
    """The IRLS reports ``outliers_unsettled`` (not the online methods'
    ``not_converged``) when the outlier test at its final fit rejects other tracks
    than that fit used; ``masked_median`` skips NaN and inf."""
    from camobs_jax._batch import LM_CONVERGED, LM_UNSETTLED, Huber, masked_median
    from camobs_jax._batch._lm import _lm_result
    from camobs_jax._batch._robust import _irls

    assert cj.result_name(_lm_result(jnp.asarray(LM_UNSETTLED))) == "outliers_unsettled"
    assert cj.result_name(_lm_result(jnp.asarray(LM_CONVERGED))) == "successful"

    v = jnp.array([[1.0, jnp.nan], [3.0, jnp.inf], [2.0, -jnp.inf]])
    assert float(masked_median(v, jnp.ones((3, 2), bool))) == 2.0
    np.testing.assert_array_equal(np.asarray(masked_median(v, jnp.ones((3, 2), bool), axis=0)), [2.0, np.nan])
    base = jnp.asarray(np.random.default_rng(0).normal(0.0, 1.0, (20, 5, 2)))
    mask = jnp.ones((20, 5), bool)

    def fit(x, w, rejected, final):   # each fit moves x by 1; no solver of its own to fail
        return x + 1.0, jnp.asarray(1), jnp.asarray(LM_CONVERGED, jnp.int32)

    def run(flip):   # track 0 drifts at odd x only (flip), or always
        def resid(x):
            bad = ((jnp.round(x[0]) % 2) == 1) if flip else True
            return base.at[:, 0].add(jnp.where(bad, 50.0, 0.0))
        return _irls(jnp.zeros(1), fit, resid, lambda x, rej: x, mask, Huber(1.94), 1, 3.0, 1.0, 2)

    _, rob, _, code = run(flip=True)
    assert int(code) == LM_UNSETTLED and bool(rob.rejected[0])
    _, rob, _, code = run(flip=False)
    assert int(code) == LM_CONVERGED and np.asarray(rob.rejected).tolist() == [True] + [False] * 4


def test_arrow_solve_equals_the_dense_damped_solve(with_outliers):
    """The bearings eliminated track by track give the dense damped step, uninformed
    (rejected, unobserved) bearings included."""
    from camobs_jax._batch import arrow_solve, place_blocks
    from camobs_jax._batch._normal import _jacobi_solve, _with_unit_diagonal

    rng = np.random.default_rng(3)
    n, rest = 7, 3
    size = 6 + rest
    jac = rng.normal(size=(n, 40, size))
    jac[2, :, 4:6] = 0.0            # a track with no information on its bearing
    blocks = np.einsum("nti,ntj->nij", jac, jac)
    blocks[2, :4] = blocks[2, 6:] = 0.0
    blocks[2, :, :4] = blocks[2, :, 6:] = 0.0
    gl = rng.normal(size=(n, size))
    gl[2, 4:6] = 0.0
    for lam in (0.0, 1e-3, 10.0):
        h, g = place_blocks(jnp.asarray(blocks), jnp.asarray(gl), n, rest)
        dg = jnp.diag(h)
        dense = _jacobi_solve(_with_unit_diagonal(h) + lam * jnp.diag(dg + 1e-30 * jnp.max(dg)), g)
        np.testing.assert_allclose(np.asarray(arrow_solve(jnp.asarray(blocks), jnp.asarray(gl), lam, rest)),
                                   np.asarray(dense), rtol=1e-9, atol=1e-12)
