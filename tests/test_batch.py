"""Batch maximum-likelihood calibration (optimistix Levenberg-Marquardt)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._batch import ReprojectionModel, calibrate_batch, sampled_rotations
from camobs_jax._crlb import crlb
from camobs_jax._motion import ConstantIntrinsics, MultisineAngularVelocity
from camobs_jax._recording import recording_from_arrays as tracks_from_arrays
from camobs_jax._simulate import Scenario, frame_rotations, random_scene

from .helpers import PAPER_K, PAPER_POINTS
from .test_io import scene_arrays

HARD_K = np.array([1500.0, 1480.0, 660.0, 350.0])
HARD_SIZE = (1280, 720)


@pytest.fixture(scope="module")
def paper_truth():
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=5.0))


def hard_points(n=8, key=1):
    sc = Scenario(ConstantIntrinsics(jnp.asarray(HARD_K)), cj.PaperAngularVelocity(), jnp.zeros((n, 3)),
                  HARD_SIZE, 30.0, 5.0)
    pts, ok = random_scene(jax.random.PRNGKey(key), sc, n, region=0.6)
    assert bool(ok)
    return np.asarray(pts)


def hard_dropouts(px, t):
    px = px.copy()
    px[t > 2.0, 0] = np.nan  # track 1 ends early
    px[t < 1.5, 3] = np.nan  # a track starts late
    px[(t > 1.0) & (t < 3.0), 5] = np.nan  # and one has a gap
    px[t > 4.0, 6] = np.nan
    return px


def test_sampled_rotations_match_exact():
    ts = jnp.arange(301) / 30.0
    omega = cj.PaperAngularVelocity()
    exact = frame_rotations(omega, ts, substeps=16)
    approx = sampled_rotations(ts, jax.vmap(omega)(ts))
    assert float(jnp.max(jnp.abs(exact - approx))) < 1e-9
    # ... and with a roll rate (ωz is used when given).
    ms = MultisineAngularVelocity(jnp.array([[0.1], [0.1], [0.2]]), jnp.array([[0.2], [0.3], [0.25]]),
                                  jnp.zeros((3, 1)))
    exact = frame_rotations(ms, ts, substeps=16)
    assert float(jnp.max(jnp.abs(exact - sampled_rotations(ts, jax.vmap(ms)(ts))))) < 1e-9


def test_noise_free_recovers_intrinsics_from_default_start(paper_truth):
    tracks = cj.measure(paper_truth)
    res = calibrate_batch(tracks)
    assert bool(res.successful)
    # The default start is a closed-form guess, not the truth.
    assert np.max(np.abs(np.asarray(res.initial_intrinsics) / PAPER_K - 1)) > 0.01
    np.testing.assert_allclose(np.asarray(res.intrinsics), PAPER_K, rtol=1e-6)
    assert float(res.residual_rms) < 1e-6
    assert res.covariance.shape == (4, 4) and res.bearings.shape == (4, 2)


def test_hard_scene_with_dropouts_noise_free_and_noisy():
    """1280×720, intrinsics far from the paper's, 8 tracks that start late / end
    early (track 1 included)."""
    pts = hard_points()
    t, om, px = scene_arrays(pts, HARD_K, HARD_SIZE, duration=5.0)
    tracks = tracks_from_arrays(t, om[:, :2], hard_dropouts(px, t), HARD_SIZE)
    res = calibrate_batch(tracks)
    assert bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.intrinsics), HARD_K, rtol=1e-6)

    # Pixel noise 0.5 px: within 4 reported std (which count the dropouts).
    t, om, px = scene_arrays(pts, HARD_K, HARD_SIZE, duration=5.0, key=3, pixel_std=0.5)
    tracks = tracks_from_arrays(t, om[:, :2], hard_dropouts(px, t), HARD_SIZE)
    res = calibrate_batch(tracks)
    assert bool(res.successful) and 0.4 < float(res.noise_std) < 0.6
    assert np.all(np.abs(np.asarray(res.intrinsics) - HARD_K) < 4 * np.asarray(res.std))

    # Add gyro noise 1e-3 rad/s per sample: taken as exact, the error exceeds the
    # reported std (measured ~3-6 px here), but the fit still converges and fx, fy
    # stay within 0.5 %.
    t, om, px = scene_arrays(pts, HARD_K, HARD_SIZE, duration=5.0, key=3, pixel_std=0.5, gyro_std=1e-3)
    tracks = tracks_from_arrays(t, om[:, :2], hard_dropouts(px, t), HARD_SIZE)
    res = calibrate_batch(tracks)
    assert bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.intrinsics[:2]), HARD_K[:2], rtol=0.005)
    np.testing.assert_allclose(np.asarray(res.intrinsics[2:]), HARD_K[2:], atol=10.0)


@pytest.mark.slow
def test_hard_scene_gyro_noise_modelled():
    """The noisy hard scene above with the gyro noise modelled (gyro_std): every error
    within 3 of its reported std (taken as exact, fx was 8.5 and v0 5.7 std off), the
    std now larger than that of the exact-gyro fit, and σ still estimated."""
    pts = hard_points()
    t, om, px = scene_arrays(pts, HARD_K, HARD_SIZE, duration=5.0, key=3, pixel_std=0.5, gyro_std=1e-3)
    tracks = tracks_from_arrays(t, om[:, :2], hard_dropouts(px, t), HARD_SIZE)
    res = calibrate_batch(tracks)
    modelled = calibrate_batch(tracks, gyro_std=1e-3)
    assert bool(modelled.successful)
    err = np.abs(np.asarray(modelled.intrinsics) - HARD_K)
    assert np.all(err < 3 * np.asarray(modelled.std)), (err, np.asarray(modelled.std))
    assert np.any(np.abs(np.asarray(res.intrinsics) - HARD_K) > 5 * np.asarray(res.std))
    assert np.all(np.asarray(modelled.std) > np.asarray(res.std)) and 0.4 < float(modelled.noise_std) < 0.6


def test_gyro_bias(paper_truth):
    bias = jnp.array([0.01, -0.005])
    meas = cj.measure(paper_truth, gyro_bias=bias)
    tracks = meas
    res = calibrate_batch(tracks, estimate_gyro_bias=True)
    assert bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.gyro_bias[:2]), np.asarray(bias), rtol=1e-6)
    assert float(res.gyro_bias[2]) == 0.0  # no ωz in the data: no z bias
    np.testing.assert_allclose(np.asarray(res.intrinsics), PAPER_K, rtol=1e-6)
    assert res.full_covariance.shape == (4 + 8 + 2, 4 + 8 + 2)
    # Ignoring the bias leaves a misfit far above round-off.
    plain = calibrate_batch(tracks, throw=False)
    assert float(plain.residual_rms) > 1e3 * float(res.residual_rms)


def test_result_codes_and_throw(paper_truth):
    """``result`` is a camobs RESULTS; an unsuccessful concrete fit raises with
    ``throw`` (the default) and is returned with ``throw=False``."""
    from camobs_jax._results import RESULTS, EstimationError, result_name

    tracks = cj.measure(paper_truth)
    res = calibrate_batch(tracks, max_steps=2, throw=False)
    assert isinstance(res.result, RESULTS) and result_name(res.result) == "nonlinear_max_steps_reached"
    assert not bool(res.successful)
    with pytest.raises(EstimationError, match="calibrate_batch: nonlinear_max_steps_reached"):
        calibrate_batch(tracks, max_steps=2)
    assert result_name(calibrate_batch(tracks).result) == "successful"


def test_lm_failure_is_not_reported_as_convergence(paper_truth):
    """λ overflowing, a non-finite start and a fit stopped after one step from a bad
    start are failures (not ``successful``)."""
    from camobs_jax._batch import LM_DIVERGED, initial_bearings
    from camobs_jax._batch._frame import _frame_lm
    from camobs_jax._results import result_name

    tracks = cj.measure(paper_truth, jax.random.PRNGKey(5), pixel_noise=cj.GaussianNoise(0.3))
    model = ReprojectionModel.from_tracks(tracks)
    k0 = jnp.asarray(PAPER_K * 1.3)
    x0 = model.pack(k0, initial_bearings(k0, model))
    # λ past its overflow: every step is tiny and "decreases" nothing: not a minimum.
    _, steps, code = eqx.filter_jit(_frame_lm)(model, x0, model.mask.astype(float), 50, 1e-10, 1e-10, lam0=1e15)
    assert int(code) == LM_DIVERGED and int(steps) == 1
    # The gyro-stream model runs the same loop (camobs_jax._batch._lm): the same verdict.
    from camobs_jax._batch import GyroReprojectionModel, stream_from_tracks
    from camobs_jax._batch._fit_gyro import _lm

    gm = GyroReprojectionModel.build(tracks.ts, tracks.pixels, tracks.mask, stream_from_tracks(tracks))
    st = eqx.filter_jit(_lm)(gm, gm.pack(k0, initial_bearings(k0, gm)), gm.measured_u(), 1.0, 1.0, False, 50,
                             lam0=1e15)
    assert int(st.code) == LM_DIVERGED and int(st.steps) == 1
    res = calibrate_batch(tracks, initial_intrinsics=PAPER_K * 1.3, max_steps=1, throw=False)
    assert result_name(res.result) == "nonlinear_max_steps_reached"
    res = calibrate_batch(tracks, initial_intrinsics=[np.nan, 800.0, 320.0, 240.0], throw=False)
    assert not bool(res.successful)
    assert result_name(calibrate_batch(tracks, initial_intrinsics=PAPER_K * 1.3).result) == "successful"


def test_covariance_matches_monte_carlo_and_crlb(paper_truth):
    """vmapped fits of 24 noisy runs: the spread matches the reported std, which
    matches the Cramér-Rao bound at the same noise."""
    sigma = 0.5
    keys = jax.random.split(jax.random.PRNGKey(7), 24)

    def fit(key):
        meas = cj.measure(paper_truth, key, pixel_noise=cj.GaussianNoise(sigma))
        res = calibrate_batch(meas)
        return res.intrinsics, res.std, res.successful

    ks, stds, ok = eqx.filter_jit(eqx.filter_vmap(fit))(keys)
    assert bool(jnp.all(ok))
    # vmap changes nothing: two of the runs fitted one by one agree.
    for i in (0, 5):
        k_i, std_i, _ = fit(keys[i])
        np.testing.assert_allclose(np.asarray(k_i), np.asarray(ks[i]), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(std_i), np.asarray(stds[i]), rtol=1e-6)
    spread = np.std(np.asarray(ks), axis=0, ddof=1)
    reported = np.mean(np.asarray(stds), axis=0)
    # 24 samples: the sample std is within ±40 % of the true one at ~3σ.
    assert np.all((spread / reported > 0.6) & (spread / reported < 1.4)), (spread, reported)
    bound = np.asarray(crlb(cj.paper_scenario(PAPER_POINTS, duration=5.0), sigma).std)
    np.testing.assert_allclose(reported, bound, rtol=0.1)
    # Unbiased to within the Monte Carlo error.
    mean_err = np.mean(np.asarray(ks), axis=0) - PAPER_K
    assert np.all(np.abs(mean_err) < 4 * spread / np.sqrt(24))


def test_model_predicts_truth(paper_truth):
    tracks = cj.measure(paper_truth)
    model = ReprojectionModel.from_tracks(tracks)
    pts = np.asarray(PAPER_POINTS)
    x = model.pack(PAPER_K, pts[:, :2] / pts[:, 2:])
    np.testing.assert_allclose(np.asarray(model.predict(x)), np.asarray(paper_truth.pixels), atol=1e-7)


def test_optimistix_reference_agrees(paper_truth):
    """The structured LM and the optimistix reference (``solver="optimistix"``) find
    the same minimum and covariance on a noisy paper-scene fit."""
    from camobs_jax._errors import CamobsInputError

    tracks = cj.measure(paper_truth, jax.random.PRNGKey(9), pixel_noise=cj.GaussianNoise(0.5))
    res = calibrate_batch(tracks)
    ref = calibrate_batch(tracks, solver="optimistix")
    assert bool(res.successful) and bool(ref.successful)
    print("structured - optimistix", np.asarray(res.intrinsics) - np.asarray(ref.intrinsics),
          "steps", int(res.num_steps), int(ref.num_steps))
    np.testing.assert_allclose(np.asarray(res.intrinsics), np.asarray(ref.intrinsics), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(res.std), np.asarray(ref.std), rtol=1e-6)
    np.testing.assert_allclose(float(res.noise_std), float(ref.noise_std), rtol=1e-6)
    for kw in (dict(loss="huber"), dict(gyro_std=0.002)):
        with pytest.raises(CamobsInputError, match='solver="optimistix"'):
            calibrate_batch(tracks, solver="optimistix", **kw)
    with pytest.raises(CamobsInputError, match="solver must be one of structured, optimistix"):
        calibrate_batch(tracks, solver="scipy")


@pytest.mark.parametrize("loss", [cj.Linear(), cj.Huber(), cj.Huber(0.7), cj.Cauchy(), cj.Cauchy(1.5)],
                         ids=lambda loss: f"{loss.name}-{loss.c}")
def test_loss_weights_and_slope_are_its_derivatives(loss):
    """w = ρ'(r)/r and the sandwich's slope w + w'(r)·r/2, from ρ by finite differences
    (off Huber's kink at c)."""
    r = jnp.linspace(0.05, 8.0, 161)
    r = r[jnp.abs(r - loss.c) > 0.02]
    h = 1e-6
    drho = (loss.rho(r + h) - loss.rho(r - h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(loss.weights(r)), np.asarray(drho / r), rtol=1e-7)
    dw = (loss.weights(r + h) - loss.weights(r - h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(loss.slope(r)), np.asarray(loss.weights(r) + 0.5 * dw * r), rtol=1e-6,
                               atol=1e-9)


def test_loss_objects_are_the_named_losses(paper_truth):
    """``loss=Huber()`` is ``loss="huber"``, ``Cauchy(3.0)`` is ``"cauchy"`` with
    ``loss_c=3.0``, another c gives another fit; a loss object with ``loss_c``, or an
    unknown name, is refused naming the problem."""
    tracks = cj.measure(paper_truth, jax.random.PRNGKey(7), pixel_noise=cj.GaussianNoise(0.3))
    by_name = calibrate_batch(tracks, loss="huber")
    np.testing.assert_array_equal(np.asarray(calibrate_batch(tracks, loss=cj.Huber()).intrinsics),
                                  np.asarray(by_name.intrinsics))
    np.testing.assert_array_equal(np.asarray(calibrate_batch(tracks, loss=cj.Cauchy(3.0)).intrinsics),
                                  np.asarray(calibrate_batch(tracks, loss="cauchy", loss_c=3.0).intrinsics))
    other = calibrate_batch(tracks, loss=cj.Huber(0.5))
    assert float(jnp.max(jnp.abs(other.intrinsics - by_name.intrinsics))) > 1e-6
    with pytest.raises(cj.CamobsInputError, match="loss_c goes with a loss name"):
        calibrate_batch(tracks, loss=cj.Huber(), loss_c=2.0)
    with pytest.raises(cj.CamobsInputError, match="loss must be one of linear, huber, cauchy, got 'l1'"):
        calibrate_batch(tracks, loss="l1")


def test_one_integrator_and_one_projection():
    """The quaternion RK4 of ``_kinematics`` (both models' rotations) against the exact
    rotation of a constant rate, in structure-of-arrays form and per interval alike;
    ``project_components`` (the frame kernels' pinhole) against the camera model's
    ``Pinhole``, its derivative factors against autodiff."""
    from camobs_jax._camera import Pinhole, project, project_components
    from camobs_jax._kinematics import chain_rotations, quaternion_increments, rotate_vectors

    w = jnp.array([[0.3, -0.2], [0.1, 0.5], [-0.4, 0.2]])          # (3, I): two intervals' constant rates
    h = jnp.array([0.02, 0.05])
    rates = jnp.broadcast_to(w[:, None, :], (3, 5, 2))             # S = 2 steps of h each
    q = quaternion_increments(rates, h)                            # (4, I)
    rot = chain_rotations(q.T)
    # Q' = -[ω]× Q: the first increment turns vectors by exp(-[ω]× 2h).
    v = jnp.array([0.2, -0.7, 1.0])
    exact = rotate_vectors(-w[:, 0] * 2 * h[0], v)
    np.testing.assert_allclose(np.asarray(rot[1] @ v), np.asarray(exact), atol=1e-10)
    one = quaternion_increments(rates[:, :, 1], h[1])               # one interval: the same numbers
    np.testing.assert_allclose(np.asarray(one), np.asarray(q[:, 1]), atol=1e-15)

    k = jnp.array([710.0, 705.0, 390.0, 290.0])
    m = jnp.array([[0.1, -0.2, 1.0], [0.4, 0.3, 2.0], [-0.5, 0.1, 0.8]])
    np.testing.assert_allclose(np.asarray(project(k, m)), np.asarray(Pinhole(k).project(m)), atol=1e-10)
    (u, v_), (x, y), (fu, fv) = project_components(k, m.T)
    jm = jax.vmap(Pinhole(k).ray_jacobian)(m)                       # (3, 2, 3)
    np.testing.assert_allclose(np.asarray(jm[:, 0]), np.stack([fu, 0 * fu, -fu * x], -1), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jm[:, 1]), np.stack([0 * fv, fv, -fv * y], -1), rtol=1e-12)
