"""The batch fit and the bound with a lens (KB4, radial-tangential) and a rolling
shutter, on tracks made independently of the fit's model (tests/_lens_data.py)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._batch import GyroReprojectionModel, calibrate_batch, gyro_stream, place_blocks
from camobs_jax._camera import KannalaBrandt, RadialTangential
from camobs_jax._crlb import crlb
from camobs_jax._errors import CamobsInputError

from ._lens_data import BIAS, HERO9_KB4, OFFSET, READOUT, K, lens_clip

SIGMA = 0.3


@pytest.fixture(scope="module")
def clip():
    return lens_clip(duration=3.0, n_points=90, pixel_std=SIGMA, seed=1)


@pytest.mark.parametrize("lens,dist", [(KannalaBrandt, HERO9_KB4), pytest.param(
    RadialTangential, (-0.05, 0.01, 1e-3, -5e-4, 0.0), marks=pytest.mark.slow)])   # the same code; 33 s
def test_local_jacobian_is_the_autodiff_jacobian(lens, dist):
    """The per-track Jacobian (autodiff of the lens, analytic chaining, the rest by
    forward mode) placed into the full matrix equals jacfwd of the prediction."""
    c = lens_clip(duration=1.0, n_points=12, pixel_std=0.0, seed=2)
    rec = c.rec
    m = GyroReprojectionModel.build(rec.ts, rec.pixels, rec.mask, gyro_stream(c.gyro_t, c.gyro, rec.ts), n_bias=3,
                                    estimate_offset=True, lens=lens, estimate_readout=True,
                                    height=float(rec.image_size[1]))
    rng = np.random.default_rng(0)
    ab = rng.normal(0, 0.3, (m.n_points, 2))
    x = m.pack(K, ab, BIAS, OFFSET, dist=dist, readout=READOUT)
    dense = np.asarray(jax.jacfwd(m.predict)(x))
    dense = np.where(np.asarray(rec.mask)[..., None, None], dense, 0.0)
    loc = m.local_jacobian(x)
    h_loc = np.asarray(place_blocks(jnp.einsum("tnci,tncj->nij", loc, loc), None, m.n_points, m.n_rest))
    d2 = dense.reshape(-1, dense.shape[-1])
    np.testing.assert_allclose(h_loc, d2.T @ d2, rtol=1e-8, atol=1e-6 * np.abs(d2.T @ d2).max())
    np.testing.assert_allclose(np.asarray(m.jacobian(x)), dense, rtol=1e-8, atol=1e-8)


def test_kb4_rolling_shutter_clip(clip):
    """A 1280x720 HERO9-Linear KB4 lens, 20 ms readout, 200 Hz gyro with bias and a
    15 ms offset, >= 60 tracks: the fit with the lens and the shutter recovers every
    parameter within its std and the pixel noise; without them it does not."""
    rec = clip.rec
    assert rec.pixels.shape[1] >= 60
    res = calibrate_batch(rec, gyro_t=clip.gyro_t, gyro=clip.gyro, estimate_gyro_bias=True,
                          estimate_time_offset=True, distortion="kb4", estimate_readout=True)
    k = np.asarray(res.intrinsics)
    assert np.all(np.abs(k[:2] - K[:2]) / K[:2] < 0.003) and np.all(np.abs(k[2:] - K[2:]) < 2.0)
    assert np.all(np.abs(k - K) < 3 * np.asarray(res.std)), (k - K, res.std)
    assert abs(float(res.readout) - READOUT) < 5e-4
    assert abs(float(res.readout) - READOUT) < 3 * float(res.readout_std)
    z = (np.asarray(res.distortion) - np.asarray(HERO9_KB4)) / np.asarray(res.distortion_std)
    assert np.all(np.abs(z) < 3), z
    assert abs(float(res.time_offset) - OFFSET) < 3 * float(res.time_offset_std)
    assert abs(float(res.residual_rms) / SIGMA - 1) < 0.1
    assert res.distortion_model == "kb4"
    # Without the shutter the same lens fit is biased and its residual far above the noise.
    glob = calibrate_batch(rec, gyro_t=clip.gyro_t, gyro=clip.gyro, estimate_gyro_bias=True,
                           estimate_time_offset=True, distortion="kb4", throw=False)
    assert float(glob.residual_rms) > 3 * SIGMA
    assert np.max(np.abs(np.asarray(glob.intrinsics) - K) / np.asarray(glob.std)) > 5   # 7.6 sigma measured


def test_pinhole_estimate_of_the_lens_clip_is_a_mismatch(clip, tmp_path):
    """`estimate` (pinhole, the default) on the lens clip: model_mismatch, exit 1, with
    the rolling shutter among the likely causes; with --distortion kb4
    --rolling-shutter it is successful."""
    import json

    from camobs_jax.cli import main

    path = tmp_path / "lens.npz"
    cj.save_tracks(path, clip.rec)
    out = tmp_path / "r.json"
    assert main(["estimate", str(path), "--out", str(out), "--loss", "linear"]) == 1
    res = json.loads(out.read_text())
    assert res["status"] == "model_mismatch"
    names = [c["name"] for c in res["likely_causes"] if (c["evidence"] or 0) > 0.2]
    assert "rolling shutter" in names, res["likely_causes"]
    assert main(["estimate", str(path), "--out", str(out), "--loss", "linear", "--distortion", "kb4",
                 "--rolling-shutter"]) == 0
    res = json.loads(out.read_text())
    assert res["status"] == "successful"
    assert abs(res["readout"] - READOUT) < 5e-4 and res["readout_std"] > 0
    assert res["distortion"]["model"] == "kb4" and len(res["distortion"]["coefficients"]) == 4
    assert abs(res["fx"] / K[0] - 1) < 0.003


def test_bad_lens_options(clip):
    rec = clip.rec
    kw = dict(gyro_t=clip.gyro_t, gyro=clip.gyro)
    with pytest.raises(CamobsInputError, match="distortion must be one of none, kb4, radtan"):
        calibrate_batch(rec, distortion="fisheye", **kw)
    with pytest.raises(CamobsInputError, match="initial_distortion for 'kb4' must be 4"):
        calibrate_batch(rec, distortion="kb4", initial_distortion=[0.1], **kw)
    with pytest.raises(CamobsInputError, match="gyro taken as exact"):
        calibrate_batch(rec, estimate_readout=True, gyro_std=0.001, **kw)


@pytest.mark.slow
def test_monte_carlo_against_the_bound():
    """200 noisy copies of one KB4 + rolling-shutter clip (same tracks): RMSE / CRLB
    <= 1.15 and std / RMSE in 0.8-1.25 for fx, fy, u0, v0 and the readout."""
    c = lens_clip(duration=3.0, n_points=90, pixel_std=0.0, bias=np.zeros(3), seed=3)
    rec = c.rec
    opts = dict(gyro_t=c.gyro_t, gyro=c.gyro, estimate_gyro_bias=True, estimate_time_offset=True,
                distortion="kb4", estimate_readout=True)
    bound = crlb(rec, SIGMA, intrinsics=K, time_offset=OFFSET, distortion_coefficients=HERO9_KB4, readout=READOUT,
                 **{k: v for k, v in opts.items()})
    full = np.sqrt(np.diag(np.asarray(bound.full_covariance)))
    bound5 = np.concatenate([np.asarray(bound.std), full[-1:]])
    fit = eqx.filter_jit(eqx.filter_vmap(
        lambda px: calibrate_batch(eqx.tree_at(lambda q: q.pixels, rec, px), throw=False, **opts)))
    est, std, ok = [], [], []
    for i in range(8):
        noise = SIGMA * jax.random.normal(jax.random.PRNGKey(i), (25,) + rec.pixels.shape)
        res = fit(rec.pixels[None] + noise * rec.mask[None, ..., None])
        est.append(np.concatenate([np.asarray(res.intrinsics), np.asarray(res.readout)[:, None]], axis=1))
        std.append(np.concatenate([np.asarray(res.std), np.asarray(res.readout_std)[:, None]], axis=1))
        ok.append(np.asarray(res.successful))
    est, std, ok = np.concatenate(est), np.concatenate(std), np.concatenate(ok)
    assert ok.all()
    truth = np.concatenate([K, [READOUT]])
    rmse = np.sqrt(np.mean((est - truth) ** 2, axis=0))
    ratio = rmse / bound5
    cover = np.mean(std, axis=0) / rmse
    print("RMSE/CRLB", ratio, "std/RMSE", cover)
    assert np.all(ratio <= 1.15), ratio
    assert np.all((cover > 0.8) & (cover < 1.25)), cover


@pytest.mark.slow
def test_rendered_lens_clip(tmp_path):
    """The rendered and tracked lens clip (tests/_clips.py:lens_video_clip: KB4
    HERO9 Linear at 1280x720, 20 ms readout, 200 Hz gyro with bias and offset):
    the pinhole default is a mismatch; --distortion kb4 --rolling-shutter, with the
    tracker's error given (0.35 px: its residual at the true parameters is 0.36 px
    RMS, which the second differences cannot see), is successful and close."""
    import json

    from camobs_jax.cli import main

    from . import _clips

    clip = _clips.lens_video_clip(tmp_path)
    assert clip.stats.n_tracks >= 60
    k_true = np.asarray(clip.truth.intrinsics)
    out = tmp_path / "r.json"
    assert main(["estimate", clip.tracks, "--out", str(out)]) == 1
    assert json.loads(out.read_text())["status"] == "model_mismatch"
    assert main(["estimate", clip.tracks, "--out", str(out), "--distortion", "kb4", "--rolling-shutter",
                 "--pixel-std", "0.35"]) == 0
    res = json.loads(out.read_text())
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    assert np.all(np.abs(k[:2] / k_true[:2] - 1) < 0.003) and np.all(np.abs(k[2:] - k_true[2:]) < 2.0)
    assert abs(res["readout"] - _clips.LENS_READOUT) < 5e-4
    z = (np.array(res["distortion"]["coefficients"]) - np.array(_clips.LENS_KB4)) / np.array(res["distortion"]["std"])
    assert np.all(np.abs(z) < 3), z


def test_simulator_lens_and_shutter_against_exact_exposure_times():
    """simulate_truth through a KB4 lens with a 20 ms readout (midpoint rate, three
    row rounds) against the independent generator's exposure times solved exactly
    on a 10 kHz rotation grid: agree to 5e-3 px (1.7e-3 measured, from the shutter's
    midpoint-rate turn: with readout 0 the two agree to 1e-6 px). And the [camera]
    table spells it."""
    from camobs_jax._config import parse_config
    from camobs_jax._run import build_scenario
    from camobs_jax._simulate import Scenario

    from ._lens_data import SIZE, _grid_rotations, _rot_at, motion

    pts = np.array([[0.1, 0.05, 1.0], [-0.4, 0.2, 1.0], [0.5, -0.25, 1.0], [-0.3, -0.3, 1.0], [0.7, 0.35, 1.0]])
    sc = Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), motion(), jnp.asarray(pts), SIZE, 30.0, 2.0,
                  lens=KannalaBrandt, distortion=jnp.asarray(HERO9_KB4), readout=READOUT)
    truth = cj.simulate_truth(sc)
    cam = KannalaBrandt(K, HERO9_KB4)
    grid, rots = _grid_rotations(motion(), 0.0, 2.2)   # Q(0) = I, as the simulator
    ts = np.asarray(truth.ts)
    t = np.repeat(ts[:, None], len(pts), axis=1)
    for _ in range(8):
        m = np.einsum("tnij,nj->tni", _rot_at(grid, rots, t), pts)
        p = np.asarray(cam.project(jnp.asarray(m)))
        t = ts[:, None] + READOUT * np.clip(p[..., 1], 0, SIZE[1]) / SIZE[1]
    seen = np.asarray(truth.mask)
    assert seen.sum() > 0.5 * seen.size
    err = np.abs(np.asarray(truth.pixels)[seen] - p[seen])
    print("max px difference", err.max())
    assert err.max() < 5e-3   # 1.7e-3 measured, 200x below the pixel noise

    base = {"camera": {"fx": 610.0, "fy": 607.0, "u0": 646.0, "v0": 357.0, "width": 1280, "height": 720,
                       "readout": 0.02, "distortion": {"model": "kb4", "k": list(HERO9_KB4)}},
            "scene": {"n_points": 6}}
    cfg = parse_config(base)
    built, _ = build_scenario(cfg, jax.random.PRNGKey(0))
    assert built.lens is KannalaBrandt and float(built.readout) == 0.02
    np.testing.assert_allclose(np.asarray(built.distortion), HERO9_KB4)
    bad = {**base, "camera": {**base["camera"], "distortion": {"model": "kb4", "k": [0.1]}}}
    with pytest.raises(CamobsInputError, match="takes 4 coefficients k, got 1"):
        parse_config(bad)
    bad = {**base, "camera": {**base["camera"], "distortion": {"model": "kb4", "kk": [0.1]}}}
    with pytest.raises(CamobsInputError, match="unknown key"):
        parse_config(bad)


def test_what_a_small_turn_over_the_centre_identifies():
    """Tracks that stay within the central fifth of the image under a small pan-tilt
    say little about the high-order KB4 terms (θ⁷, θ⁹ are tiny there): the bound
    shows it, and `estimate`'s identification table reports k3, k4 as not identified
    (without failing the intrinsics), while the wide clip identifies all four."""
    narrow = lens_clip(duration=3.0, n_points=40, pixel_std=SIGMA, seed=4, region=0.2, scale=0.15, bias=np.zeros(3))
    opts = dict(gyro_t=narrow.gyro_t, gyro=narrow.gyro, distortion="kb4")
    b = crlb(narrow.rec, SIGMA, intrinsics=K, time_offset=OFFSET, estimate_time_offset=True,
             distortion_coefficients=HERO9_KB4, **opts)
    n = narrow.rec.pixels.shape[1]
    k_std = np.sqrt(np.diag(np.asarray(b.full_covariance)))[4 + 2 * n + 1:]
    assert np.all(k_std[2:] > 1.0), k_std   # k3, k4: unknown to within 1 (their values are 0.3, -0.16)
    est = cj.estimate(narrow.rec, "batch", distortion="kb4", loss="linear", time_offset=True, bias=False)
    table = est.details["identification"]
    assert not table["k3"]["identified"] and not table["k4"]["identified"]
    assert all(table[n]["identified"] for n in ("fx", "fy"))
    assert est.status != "not_identified"
