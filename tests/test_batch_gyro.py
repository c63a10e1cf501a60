"""Batch maximum likelihood with gyro noise, a camera-gyro time offset, a gyro bias
and a raw gyro stream at its own rate."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._batch import calibrate_batch
from camobs_jax._crlb import crlb
from camobs_jax._errors import CamobsInputError
from camobs_jax._recording import recording_from_arrays
from camobs_jax._simulate import frame_rotations

from .helpers import PAPER_K, PAPER_POINTS

SIGMA = 0.316
SHORT = 2.0


@pytest.fixture(scope="module")
def short_truth():
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=SHORT))


def offset_arrays(delta, bias, *, duration=3.0, rate=200.0, pixel_std=0.0, gyro_std=0.0, key=0):
    """Frames at 30 fps exposed at t_k + δ on the gyro clock; a gyro log at ``rate``
    Hz from 0.1 s before to 0.1 s after the frames, reading ω + bias + white noise.
    Returns (t, omega at the frames, pixels, gyro_t, gyro)."""
    omega = cj.PaperAngularVelocity()
    ts = np.arange(int(round(duration * 30)) + 1) / 30.0
    rot = np.asarray(frame_rotations(omega, jnp.asarray(ts + delta), substeps=16))
    m = np.einsum("tij,nj->tni", rot, np.asarray(PAPER_POINTS))
    px = np.stack([PAPER_K[0] * m[..., 0] / m[..., 2] + PAPER_K[2], PAPER_K[1] * m[..., 1] / m[..., 2] + PAPER_K[3]], -1)
    kp, kg = jax.random.split(jax.random.PRNGKey(key))
    px = px + pixel_std * np.asarray(jax.random.normal(kp, px.shape))
    gt = np.arange(-0.1, ts[-1] + 0.1, 1 / rate)
    g = np.asarray(jax.vmap(omega)(jnp.asarray(gt)))[:, :2] + np.asarray(bias)
    g = g + gyro_std * np.asarray(jax.random.normal(kg, g.shape))
    om = np.asarray(jax.vmap(omega)(jnp.asarray(ts)))[:, :2] + np.asarray(bias)
    return ts, om, px, gt, g


class _Shifted(cj.AbstractAngularVelocity):
    """The paper's motion started ``delta`` s late: the scene clock of ``offset_arrays``'s frames."""

    delta: float

    def __call__(self, t):
        return cj.PaperAngularVelocity()(t + self.delta)


def test_measure_raw_gyro_is_the_hand_built_stream():
    """``measure(..., raw_gyro=RawGyro(...))`` gives ``offset_arrays``'s gyro log (rate,
    offset, bias, noise) sample for sample, and its frames' pixels; without the stream the
    recording has none."""
    from camobs_jax._measurements import RawGyro

    delta, bias, std = 0.015, np.array([0.01, -0.006]), 0.003
    t, _, px, gt, g = offset_arrays(delta, bias, pixel_std=SIGMA, gyro_std=std, key=4)
    omega = _Shifted(delta)
    scenario = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(PAPER_K)), omega, jnp.asarray(PAPER_POINTS),
                           (780, 582), 30.0, 3.0)
    truth = cj.simulate_truth(scenario)
    rec = cj.measure(truth, jax.random.PRNGKey(4), pixel_noise=cj.GaussianNoise(SIGMA), gyro_std=std,
                     gyro_bias=bias, raw_gyro=RawGyro(omega, rate=200.0, offset=delta))
    np.testing.assert_allclose(np.asarray(rec.ts), t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(rec.gyro_t), gt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(rec.gyro)[:, :2], g, rtol=0, atol=1e-12)
    assert np.all(np.asarray(rec.gyro)[:, 2] == 0.0)
    np.testing.assert_allclose(np.asarray(rec.pixels), px, rtol=0, atol=1e-9)
    assert cj.measure(truth, jax.random.PRNGKey(4)).gyro_t is None


@pytest.mark.slow  # ~18 s
def test_general_model_equals_the_default_fit(short_truth):
    """The gyro-stream model given the frame-rate gyro as a raw stream is the default
    fit (same estimate and std), though solved by its own LM."""
    meas = cj.measure(short_truth, jax.random.PRNGKey(2), pixel_noise=cj.GaussianNoise(0.5))
    tracks = meas
    ref = calibrate_batch(tracks)
    res = calibrate_batch(tracks, gyro_t=tracks.ts, gyro=tracks.omega[:, :2])
    assert bool(ref.successful) and bool(res.successful)
    np.testing.assert_allclose(np.asarray(res.intrinsics), np.asarray(ref.intrinsics), rtol=1e-7)
    np.testing.assert_allclose(np.asarray(res.std), np.asarray(ref.std), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(res.bearings), np.asarray(ref.bearings), atol=1e-9)
    assert float(res.time_offset) == 0.0 and float(res.gyro_std) == 0.0


@pytest.mark.slow
def test_time_offset_and_bias_from_a_raw_gyro_stream():
    delta, bias = 0.015, np.array([0.01, -0.006])
    # Noise-free: both recovered to round-off, with the intrinsics.
    t, om, px, gt, g = offset_arrays(delta, bias)
    tracks = recording_from_arrays(t, om, px, (780, 582))
    res = calibrate_batch(tracks, estimate_time_offset=True, estimate_gyro_bias=True, gyro_t=gt, gyro=g)
    assert bool(res.successful)
    assert abs(float(res.time_offset) - delta) < 1e-7
    np.testing.assert_allclose(np.asarray(res.gyro_bias[:2]), bias, atol=1e-7)
    np.testing.assert_allclose(np.asarray(res.intrinsics), PAPER_K, rtol=1e-7)
    assert float(res.residual_rms) < 1e-8

    # With pixel noise and 200 Hz gyro noise, modelled: within 4 reported std, and the
    # offset's std under 2 ms even on this 3 s run.
    t, om, px, gt, g = offset_arrays(delta, bias, pixel_std=SIGMA, gyro_std=0.003, key=4)
    tracks = recording_from_arrays(t, om, px, (780, 582))
    res = calibrate_batch(tracks, estimate_time_offset=True, estimate_gyro_bias=True, gyro_t=gt, gyro=g,
                          gyro_std=0.003)
    assert bool(res.successful)
    assert 0.0 < float(res.time_offset_std) < 2e-3
    assert abs(float(res.time_offset) - delta) < 4 * float(res.time_offset_std)
    bstd = np.asarray(res.gyro_bias_std[:2])
    assert np.all(bstd > 0) and np.all(np.abs(np.asarray(res.gyro_bias[:2]) - bias) < 4 * bstd)
    assert np.all(np.abs(np.asarray(res.intrinsics) - PAPER_K) < 4 * np.asarray(res.std))
    assert 0.8 * SIGMA < float(res.noise_std) < 1.2 * SIGMA
    assert res.full_covariance.shape == (4 + 8 + 2 + 1,) * 2


@pytest.mark.slow
def test_gyro_noise_model_std_matches_its_error(short_truth):
    """24 vmapped fits with gyro noise 0.003 rad/s: modelled, the spread matches the
    reported std, which matches the bound that includes gyro noise; taken as exact
    (the old fit), the reported std on fx, fy is several times too small."""
    sigma_g = 0.003
    keys = jax.random.split(jax.random.PRNGKey(5), 24)

    def fit(key, model_noise):
        meas = cj.measure(short_truth, key, pixel_noise=cj.GaussianNoise(SIGMA), gyro_std=sigma_g)
        res = calibrate_batch(meas, gyro_std=sigma_g if model_noise else None)
        return res.intrinsics, res.std, res.successful, res.noise_std

    ks, stds, ok, sig = eqx.filter_jit(eqx.filter_vmap(lambda k: fit(k, True)))(keys)
    assert bool(jnp.all(ok))
    err = np.asarray(ks) - PAPER_K
    spread = np.sqrt(np.mean(err**2, axis=0))
    reported = np.mean(np.asarray(stds), axis=0)
    # 24 samples: the sample RMSE is within ±40 % of the true std at ~3σ.
    assert np.all((spread / reported > 0.6) & (spread / reported < 1.4)), (spread, reported)
    bound = np.asarray(crlb(cj.paper_scenario(PAPER_POINTS, duration=SHORT), SIGMA, gyro_std=sigma_g).std)
    np.testing.assert_allclose(reported, bound, rtol=0.15)
    np.testing.assert_allclose(np.mean(np.asarray(sig)), SIGMA, rtol=0.05)

    ks0, stds0, ok0, _ = eqx.filter_jit(eqx.filter_vmap(lambda k: fit(k, False)))(keys)
    err0 = np.asarray(ks0) - PAPER_K
    ratio0 = np.sqrt(np.mean(err0**2, axis=0)) / np.mean(np.asarray(stds0), axis=0)
    assert np.all(ratio0[:2] > 2.5), ratio0


def test_batch_bad_options(short_truth):
    tracks = cj.measure(short_truth)
    cases = [
        (dict(gyro_std=-0.001), "gyro_std"),
        (dict(gyro_std="auto"), "gyro_std"),
        (dict(gyro_std=float("nan")), "gyro_std"),
        (dict(pixel_std=0.0), "pixel_std"),
        (dict(gyro_t=tracks.ts), "gyro_t and gyro"),
        (dict(gyro_t=tracks.ts[::-1], gyro=tracks.omega[:, :2]), "strictly increasing"),
        (dict(gyro_t=tracks.ts[5:], gyro=tracks.omega[5:, :2]), "does not cover"),
        (dict(gyro_t=tracks.ts, gyro=tracks.omega[:-1]), "shape"),
        (dict(variance_steps=0), "variance_steps"),
        (dict(substeps=0), "substeps"),
        (dict(initial_time_offset=float("inf")), "initial_time_offset"),
        (dict(initial_intrinsics=[700.0, 700.0]), "initial_intrinsics"),
    ]
    for kwargs, match in cases:
        with pytest.raises(CamobsInputError, match=match):
            calibrate_batch(tracks, **kwargs)



@pytest.mark.slow
def test_estimate_cli_gyro_noise_time_offset_and_bias(tmp_path):
    """``estimate --method batch --gyro-std G --time-offset --bias`` on a saved tracks
    file with a 200 Hz raw gyro stream: the fit uses the stream, and RESULT.json
    reports the offset and bias with their std."""
    import json

    from camobs_jax._tracks import save_tracks
    from camobs_jax.cli import main

    delta, bias = 0.015, np.array([0.01, -0.006])
    t, om, px, gt, g = offset_arrays(delta, bias, pixel_std=SIGMA, gyro_std=0.003, key=4)
    g3 = np.concatenate([g, np.zeros((g.shape[0], 1))], axis=1)
    save_tracks(tmp_path / "t.npz", recording_from_arrays(t, om, px, (780, 582), gyro_t=gt, gyro=g3))
    out = tmp_path / "r.json"
    argv = ["estimate", str(tmp_path / "t.npz"), "--method", "batch", "--gyro-std", "0.003", "--time-offset",
            "--bias", "--out", str(out)]
    assert main(argv) == 0
    res = json.loads(out.read_text())
    assert res["status"] == "successful" and res["gyro_stream"].startswith("raw") and res["gyro_std"] == 0.003
    assert 0.0 < res["time_offset_std"] < 2e-3 and abs(res["time_offset"] - delta) < 4 * res["time_offset_std"]
    b, bstd = np.asarray(res["gyro_bias"]), np.asarray(res["gyro_bias_std"])
    assert b.shape == (2,) and np.all(bstd > 0) and np.all(np.abs(b - bias) < 4 * bstd)
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    s = np.array([res[f"{n}_std"] for n in ("fx", "fy", "u0", "v0")])
    assert np.all(np.abs(k - PAPER_K) < 4 * s)

    # A raw gyro stream turns the bias and the offset on by default (issue 16: real data,
    # real defaults); --no-bias --no-time-offset turn them off, and then the keys are absent.
    assert main(["estimate", str(tmp_path / "t.npz"), "--method", "batch", "--out", str(out)]) in (0, 1)
    res = json.loads(out.read_text())
    assert {"time_offset", "gyro_bias"} <= set(res) and res["defaults"]["reason"] == "raw gyro stream"
    assert abs(res["time_offset"] - delta) < 4 * res["time_offset_std"]
    assert main(["estimate", str(tmp_path / "t.npz"), "--method", "batch", "--no-bias", "--no-time-offset",
                 "--out", str(out)]) in (0, 1)
    assert not {"time_offset", "gyro_bias", "gyro_std"} & set(json.loads(out.read_text()))
    rec = recording_from_arrays(t, om, px, (780, 582))
    with pytest.raises(CamobsInputError, match="time_offset=True .*batch' only"):
        cj.estimate(rec, "linear", time_offset=True)
    with pytest.raises(CamobsInputError, match="gyro_std= .*not linear"):
        cj.estimate(rec, "linear", gyro_std=0.003)
    with pytest.raises(CamobsInputError, match="gyro_std= must be a finite number >= 0"):
        cj.estimate(rec, "batch", gyro_std=-1.0)


def test_a_long_gyro_log_is_cut_to_the_frames():
    """A 2 s clip with a 12 s log: the stream keeps the frames' span ± the margin (and
    a stencil more each side), so the model's static window and substeps, sized from
    samples per frame interval, do not grow with the log (the GoPro clip's first 2 s
    took 15 GB before)."""
    from camobs_jax._batch import gyro_stream
    from camobs_jax._batch._gyro_model import STENCIL, default_substeps, window_size

    gt = np.arange(0.0, 12.0, 1 / 400)
    g = np.stack([np.sin(gt), np.cos(gt), 0 * gt], axis=1)
    ts = np.arange(61) / 30.0 + 5.0
    full = gyro_stream(gt, g, ts)
    cut = gyro_stream(gt, g, ts, margin=0.25)
    assert full.t.shape[0] == gt.shape[0]
    kept = np.asarray(cut.t)
    assert kept[STENCIL] <= ts[0] - 0.25 and kept[-STENCIL - 1] >= ts[-1] + 0.25
    assert kept[0] >= ts[0] - 0.25 - (STENCIL + 1) / 400 and kept[-1] <= ts[-1] + 0.25 + (STENCIL + 1) / 400
    np.testing.assert_array_equal(np.asarray(cut.omega), g[np.isin(gt, kept)])
    assert window_size(len(ts), kept.shape[0]) < window_size(len(ts), gt.shape[0]) / 3
    assert default_substeps(len(ts), kept.shape[0]) < default_substeps(len(ts), gt.shape[0]) / 3
