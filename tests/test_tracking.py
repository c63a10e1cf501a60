"""``track_video``: rendered clips written to disk (an FFV1 video and PNG folders) and
read back, tracked, checked against the true image motion, and written as a tracks
file that ``load_tracks`` and ``calibrate_batch`` accept; and each bad input's error."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj

cv2 = pytest.importorskip("cv2")
pytest.importorskip("skimage")

import camobs_jax.video as cjv  # noqa: E402
from camobs_jax import _gyro_log  # noqa: E402
from camobs_jax._tracks import load_tracks, save_tracks, tracks_metadata  # noqa: E402
from camobs_jax.video._files import _Frames  # noqa: E402

# Neither the paper's camera nor the one of test_video_tracking.
K_TRUE = np.array([620.0, 610.0, 325.0, 238.0])
FPS, DURATION = 30.0, 2.5
N_FRAMES = int(round(FPS * DURATION)) + 1
# Flicker box of the forward-backward test: rows, columns (px) and its first frame.
BOX_Y, BOX_X, BOX_FRAME = (140, 300), (220, 420), 20


def motion():
    """Pan and tilt of about ±6° and ±8° plus a little roll (the gyro has 3 axes)."""
    return cj.MultisineAngularVelocity(
        jnp.array([[0.20, 0.08], [0.25, 0.10], [0.03, 0.0]]),
        jnp.array([[0.35, 0.8], [0.3, 0.65], [0.2, 0.1]]),
        jnp.array([[np.pi / 2, 1.0], [np.pi / 2, 2.0], [0.0, 0.0]]),
    )


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo recording: moving object, gyro bias, 15 ms clock offset, noisy gyro."""
    return cjv.render_demo(tmp_path_factory.mktemp("demo") / "demo.avi", K_TRUE, motion(),
                              duration=DURATION, fps=FPS, seed=5)


@pytest.fixture(scope="module")
def result(demo):
    return cjv.track_video(demo.video_path, demo.gyro_path, progress=False)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """No moving object, no bias, no clock offset (gyro noise 0.001 rad/s at 200 Hz)."""
    return cjv.render_demo(tmp_path_factory.mktemp("clean") / "clean.avi", K_TRUE, motion(),
                              duration=DURATION, fps=FPS, moving_object=False, gyro_bias=(0.0, 0.0, 0.0),
                              clock_offset=0.0, gyro_noise_std=0.001, seed=6)


@pytest.fixture(scope="module")
def flicker(tmp_path_factory):
    """A PNG folder of the rotating scene in which a fixed box turns into fresh TV static
    every frame from BOX_FRAME on (an occluding, changing patch); gyro = true rates."""
    root = tmp_path_factory.mktemp("flicker")
    video = cjv.synthesize_video(K_TRUE, motion(), fps=FPS, duration=DURATION, image=cjv.DEMO_IMAGE,
                                    noise_std=1.0, seed=7)
    frames = video.frames.copy()
    rng = np.random.default_rng(8)
    box = (slice(*BOX_Y), slice(*BOX_X))
    for k in range(BOX_FRAME, len(frames)):
        frames[k][box] = rng.integers(0, 256, frames[k][box].shape, dtype=np.uint8)
    cjv.write_frames(root / "frames", frames, FPS)
    _gyro_log.write_gyro_csv(root / "gyro.csv", video.ts, video.omega)
    return video, root / "frames", root / "gyro.csv"


def static_errors(truth, res):
    """|tracked - true| (T, N) px, the truth being the static-scene motion of each
    track's first position."""
    px = res.pixels
    first = res.track_start
    ref = truth.true_pixels(px[first, np.arange(px.shape[1])], first)
    return np.linalg.norm(px - ref, axis=-1)


def in_box(px, shrink=0.0):
    return ((px[..., 1] >= BOX_Y[0] + shrink) & (px[..., 1] < BOX_Y[1] - shrink)
            & (px[..., 0] >= BOX_X[0] + shrink) & (px[..., 0] < BOX_X[1] - shrink))


# ---------------------------------------------------------------------------------
# The demo recording


def test_demo_files(demo):
    """Frames and gyro log as documented: 76 frames round-trip from the FFV1 file; the
    gyro reads ω(s - offset) + bias + noise at its own 200 Hz stamps s."""
    cap = cv2.VideoCapture(demo.video_path)
    assert cap.get(cv2.CAP_PROP_FPS) == FPS and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES
    cap.release()
    t, gyro = _gyro_log.read_gyro_csv(demo.gyro_path)
    np.testing.assert_allclose(np.diff(t), 1 / 200, atol=1e-12)
    assert t[0] <= demo.ts[0] - 0.2 and t[-1] >= demo.ts[-1] + 0.2
    om = motion()
    true_at = lambda s: np.asarray(jax.vmap(om)(jnp.asarray(s)))  # noqa: E731
    noise = gyro - demo.gyro_bias - true_at(t - demo.clock_offset)
    assert abs(noise.std() / demo.gyro_noise_std - 1) < 0.1 and np.all(np.abs(noise.mean(0)) < 5e-4)
    np.testing.assert_allclose(gyro - demo.gyro_bias - noise, demo.gyro_true, atol=1e-12)
    # The offset matters: the other sign of the convention leaves a far larger residual.
    wrong = gyro - demo.gyro_bias - true_at(t + demo.clock_offset)
    assert wrong.std() > 1.5 * noise.std()


def test_lossless_codec_round_trip(tmp_path):
    """The demo's FFV1/AVI video decodes to exactly the frames written."""
    frames = np.random.default_rng(0).integers(0, 256, (12, 48, 64), dtype=np.uint8)
    assert cjv.write_frames(tmp_path / "x.avi", frames, 25.0) == 12
    cap = cv2.VideoCapture(str(tmp_path / "x.avi"))
    back = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        back.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    np.testing.assert_array_equal(np.stack(back), frames)


@pytest.mark.parametrize("suffix", [".avi", ".mkv"])
def test_frame_times_from_the_container(tmp_path, suffix):
    """AVI stamps k / fps exactly, Matroska rounds them to whole ms: both give t = k / 25."""
    frames = np.random.default_rng(1).integers(0, 256, (12, 48, 64), dtype=np.uint8)
    cjv.write_frames(tmp_path / f"x{suffix}", frames, 25.0)
    src = _Frames(cv2, str(tmp_path / f"x{suffix}"), None)
    n = sum(1 for _ in src)
    t, source, rate = src.times(n)
    assert n == 12 and source == "container frame rate" and rate == 25.0
    np.testing.assert_allclose(t, np.arange(12) / 25.0, atol=1e-12)
    src = _Frames(cv2, str(tmp_path / f"x{suffix}"), 10.0)
    assert src.times(sum(1 for _ in src))[1] == "fps argument"


def test_frame_time_rules():
    """Stamps that stray from the container rate (variable frame rate) are kept as
    they are; without stamps the container rate is used; with neither, fps is needed."""
    src = object.__new__(_Frames)
    src.fps, src.source, src.container_fps = None, "clip.mp4", 30.0
    src.msec = [0.0, 33.3, 70.0, 100.0]
    t, source, rate = src.times(4)
    assert source == "container timestamps" and rate is None
    np.testing.assert_allclose(t, [0.0, 0.0333, 0.07, 0.1])
    src.msec = [0.0, 0.0, 0.0, 0.0]
    t, source, _ = src.times(4)
    assert source == "container frame rate"
    np.testing.assert_allclose(t, np.arange(4) / 30.0)
    src.container_fps = None
    with pytest.raises(cj.CamobsInputError, match="clip.mp4: the container has no usable frame times"):
        src.times(4)


def test_tracks_match_the_true_motion(demo, result):
    """Static-scene tracks (never within 8 px of the moving object) follow the true
    homography A Q A⁻¹ to sub-pixel accuracy; times and sizes are the container's."""
    np.testing.assert_allclose(result.t, demo.ts, atol=1e-9)
    assert result.image_size == (640, 480) and result.stats.time_source == "container frame rate"
    near_object = demo.on_object(result.pixels, margin=8.0).any(axis=0)
    err = static_errors(demo, result)[:, ~near_object]
    rms, p99 = np.sqrt(np.nanmean(err**2)), np.nanpercentile(err, 99)
    print(f"\ndemo: {result.stats.summary()}\n  static tracks {int((~near_object).sum())}: rms {rms:.3f} px, "
          f"p99 {p99:.3f} px, max {np.nanmax(err):.3f} px")
    assert (~near_object).sum() >= 30
    assert rms < 0.3 and p99 < 1.0
    assert np.isfinite(result.pixels[..., 0]).sum(axis=1).min() >= 15


def test_tracks_start_late_end_early_and_keep_their_spacing(demo, result):
    """One contiguous run per track matching the diagnostics; re-detection adds late
    tracks, the motion pushes others out (lost early); no track is shorter than
    min_track_length, and no two are ever closer than min_distance / 2."""
    px = result.pixels
    obs = np.isfinite(px[..., 0])
    assert np.array_equal(obs, np.isfinite(px[..., 1]))
    first = np.argmax(obs, axis=0)
    last = obs.shape[0] - 1 - np.argmax(obs[::-1], axis=0)
    np.testing.assert_array_equal(first, result.track_start)
    np.testing.assert_array_equal(obs.sum(axis=0), result.track_length)
    np.testing.assert_array_equal(last - first + 1, result.track_length)
    assert result.track_length.min() >= 10
    stats = result.stats
    assert len(stats.redetect_frames) >= 1 and stats.n_redetected > 0
    assert np.sum(first > 0) >= 5 and set(first[first > 0]) <= set(stats.redetect_frames)
    early = last < obs.shape[0] - 1
    assert np.sum(early) >= 5
    assert set(result.track_end_reason[early]) <= {"lost", "forward_backward", "border", "merged"}
    assert np.all(result.track_end_reason[~early] == "end")
    assert stats.ended["border"] >= 5
    assert stats.n_kept == px.shape[1] and stats.n_detected == stats.n_kept + stats.n_short + stats.n_over_cap
    assert sum(stats.ended.values()) == stats.n_detected
    for k in range(obs.shape[0]):
        p = px[k, obs[k]]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        assert d[np.triu_indices(len(p), 1)].min() >= 10.0
    # At most max_tracks (60) live at once.
    assert obs.sum(axis=1).max() <= 60


def test_outlier_tracks_on_the_moving_object_are_in_the_output(demo, result):
    """Tracks on the independently moving object pass the tracker's checks (they are
    good image tracks) and break the static-scene model; flagging them is the batch
    fit's job."""
    on = demo.on_object(result.pixels)
    obs = np.isfinite(result.pixels[..., 0])
    frac = on.sum(axis=0) / obs.sum(axis=0)
    outliers = np.nonzero(frac > 0.9)[0]
    err = static_errors(demo, result)
    px = result.pixels[:, outliers]
    first = result.track_start[outliers]
    on_obj = demo.object_pixels(px[first, np.arange(len(outliers))], first)
    obj_err = np.linalg.norm(px - on_obj, axis=-1)
    print(f"\n{len(outliers)} of {result.n_points} tracks on the moving object: static-model error up to "
          f"{np.nanmax(err[:, outliers], axis=0).round(1)} px; object-motion error rms "
          f"{np.sqrt(np.nanmean(obj_err**2)):.3f} px")
    assert len(outliers) >= 3
    assert np.all(np.nanmax(err[:, outliers], axis=0) > 5.0)
    assert np.sqrt(np.nanmean(obj_err**2)) < 1.0


def test_image_folder_gives_the_same_tracks(demo, result, tmp_path):
    """The same frames as PNGs in a folder (with fps): bit-identical tracks, since both
    the FFV1 video and PNG are lossless."""
    cap = cv2.VideoCapture(demo.video_path)
    n = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        cv2.imwrite(str(tmp_path / f"img{n}.png"), cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))  # natural order
        n += 1
    (tmp_path / "notes.txt").write_text("not an image")
    res = cjv.track_video(tmp_path, demo.gyro_path, fps=FPS, progress=False)
    assert res.stats.time_source == "fps argument"
    np.testing.assert_allclose(res.t, result.t, atol=1e-12)
    np.testing.assert_array_equal(res.pixels, result.pixels)
    np.testing.assert_array_equal(res.omega, result.omega)


def test_tracks_file_round_trip(demo, result, tmp_path):
    """The written NPZ is the recorded-tracks format plus the raw gyro stream; it loads
    with load_tracks, as do files without the gyro arrays."""
    path = tmp_path / "TRACKS.NPZ"
    cjv.write_tracks_npz(path, result)
    with np.load(path) as data:
        assert set(data.files) == {"t", "omega", "pixels", "image_size", "gyro_t", "gyro", "meta"}
        np.testing.assert_array_equal(data["pixels"], result.pixels)
        np.testing.assert_array_equal(data["image_size"], [640, 480])
        raw_t, raw = _gyro_log.read_gyro_csv(demo.gyro_path)
        np.testing.assert_array_equal(data["gyro_t"], raw_t)
        np.testing.assert_array_equal(data["gyro"], raw)
        assert data["omega"].shape == (N_FRAMES, 3)
    meta = tracks_metadata(path)   # where the gyro came from, kept beside the tracks
    assert meta["gyro_source"] == "csv" and meta["gyro_file"].endswith(".csv") and meta["video"]
    back = load_tracks(path)
    assert back.n_points == result.n_points and back.has_omega_z and back.image_size == (640, 480)
    np.testing.assert_array_equal(np.asarray(back.mask), np.isfinite(result.pixels[..., 0]))
    np.testing.assert_array_equal(np.asarray(back.ts), result.t)
    np.testing.assert_array_equal(np.asarray(back.gyro), result.gyro)      # the raw stream is loaded too
    old = tmp_path / "old.npz"                                           # a file without the raw gyro
    with np.load(path) as data:
        np.savez(old, **{k: data[k] for k in ("t", "omega", "pixels", "image_size")})
    assert load_tracks(old).n_points == back.n_points and load_tracks(old).gyro is None
    save_tracks(tmp_path / "again.npz", back)                            # the one writer keeps the stream
    with np.load(tmp_path / "again.npz") as data:
        np.testing.assert_array_equal(data["gyro_t"], result.gyro_t)
    with pytest.raises(cj.CamobsInputError, match="must end in .npz"):
        cjv.write_tracks_npz(tmp_path / "tracks.npy", result)


def test_omega_is_the_gyro_at_the_frame_times(clean):
    """Clean clip (no offset, no bias): ω at the frame times is the true rate up to the
    gyro's white noise."""
    res = cjv.track_video(clean.video_path, clean.gyro_path, progress=False, max_tracks=20)
    err = res.omega - clean.omega
    assert np.abs(err).max() < 5 * clean.gyro_noise_std
    assert abs(err.std() / clean.gyro_noise_std - 1) < 0.3


def test_calibrate_batch_on_clean_clip(clean, tmp_path):
    """Video file -> track_video -> NPZ -> load_tracks -> calibrate_batch: fx, fy within 1 %.
    The 24 longest tracks keep the dense fit fast."""
    res = cjv.track_video(clean.video_path, clean.gyro_path, progress=False, max_output_tracks=24)
    assert res.n_points == 24 and res.stats.n_over_cap > 0
    path = tmp_path / "clean.npz"
    cjv.write_tracks_npz(path, res)
    fit = cj.calibrate_batch(load_tracks(path))
    assert bool(fit.successful)
    est = np.asarray(fit.intrinsics)
    rel = (est - K_TRUE) / K_TRUE
    print(f"\nclean clip batch: {est.round(2)}, relative error {rel.round(5)}, std {np.asarray(fit.std).round(2)}")
    assert np.all(np.abs(rel[:2]) < 0.01)
    assert np.all(np.abs(est[2:] - K_TRUE[2:]) < 10.0)


# slow (98 s of the default run on CI, 2026-12-20): its parts are in the default run, the video to tracks
# to a batch fit (test_calibrate_batch_on_clean_clip) and the offset and bias from a raw gyro through the
# CLI's defaults (test_batch_gyro.py::test_estimate_cli_gyro_noise_time_offset_and_bias).
@pytest.mark.slow
def test_offset_and_bias_recovered_from_a_tracked_clip(tmp_path_factory, tmp_path):
    """Video file with a 15 ms camera-gyro clock offset and a gyro bias of ~0.01 rad/s
    (no moving object) -> ``camobs-jax track`` -> ``estimate --method batch --bias
    --time-offset`` on the raw 200 Hz stream: offset within 2 ms, bias within 1e-3
    rad/s, fx and fy within 1 %; without ``--time-offset`` and ``--bias`` the fit is
    visibly worse (so the check can fail)."""
    import json

    from camobs_jax.cli import main

    demo = cjv.render_demo(tmp_path_factory.mktemp("offset") / "offset.avi", K_TRUE, motion(),
                              duration=DURATION, fps=FPS, moving_object=False, gyro_noise_std=0.001, seed=9)
    tracks = str(tmp_path / "tracks.npz")
    assert main(["track", demo.video_path, "--gyro", demo.gyro_path, "--out", tracks, "--no-progress",
                 "--max-output-tracks", "24"]) == 0
    out = {}
    # the linear loss: no moving object here, and robustness is test_robust's and test_trust_video's
    for name, extra in (("full", ["--bias", "--time-offset"]), ("default", []), ("none", ["--no-bias", "--no-time-offset"])):
        path = tmp_path / f"{name}.json"
        main(["estimate", tracks, "--method", "batch", "--loss", "linear", "--out", str(path), *extra])
        out[name] = json.loads(path.read_text())
    full, none = out["full"], out["none"]
    assert full["status"] == "successful"
    # A raw gyro stream turns both on by default (issue 16): within 0.2 %, successful.
    assert out["default"]["status"] == "successful" and out["default"]["fx"] == full["fx"]
    k_default = np.array([out["default"][n] for n in cj.INTRINSIC_NAMES])
    assert np.all(np.abs(k_default[:2] - K_TRUE[:2]) / K_TRUE[:2] < 0.002)
    # Without them the fit does not explain the tracks, and says why (bias first).
    assert none["status"] == "model_mismatch" and none["likely_causes"][0]["name"] == "gyro bias"
    assert abs(full["time_offset"] - demo.clock_offset) < 2e-3 and full["time_offset_std"] < 2e-3
    assert np.abs(np.asarray(full["gyro_bias"]) - demo.gyro_bias).max() < 1e-3
    k = np.array([full[n] for n in cj.INTRINSIC_NAMES])
    assert np.all(np.abs(k[:2] - K_TRUE[:2]) / K_TRUE[:2] < 0.01)
    k_none = np.array([none[n] for n in cj.INTRINSIC_NAMES])
    assert none["residual_rms"] > 2 * full["residual_rms"]
    assert np.abs(k_none[:2] - K_TRUE[:2]).max() > 3 * np.abs(k[:2] - K_TRUE[:2]).max()


# ---------------------------------------------------------------------------------
# Forward-backward rejection


def test_forward_backward_check_drops_occluded_tracks(flicker):
    """Tracks in the box when it turns to static end there, by the forward-backward
    check (or an LK failure); corners detected on the static die at once and are
    dropped as short. With the check disabled the same tracks run on into the noise."""
    video, folder, gyro = flicker
    res = cjv.track_video(folder, gyro, fps=FPS, progress=False)
    px = res.pixels
    hit = in_box(px[BOX_FRAME - 1])
    end = res.track_start + res.track_length - 1
    print(f"\nflicker: {res.stats.summary()}")
    assert hit.sum() >= 3
    assert np.all(end[hit] == BOX_FRAME - 1)
    assert np.sum(res.track_end_reason[hit] == "forward_backward") >= 2
    assert set(res.track_end_reason[hit]) <= {"forward_backward", "lost"}
    assert res.stats.ended["forward_backward"] > 50 and res.stats.n_short > 50
    # Nothing tracked inside the static (beyond half an LK window from its edge).
    assert not np.any(in_box(px[BOX_FRAME:], shrink=10.0))
    err = static_errors(video, res)
    assert np.nanpercentile(err, 99) < 1.0

    off = cjv.track_video(folder, gyro, fps=FPS, progress=False, fb_threshold=np.inf)
    assert off.stats.ended["forward_backward"] == 0
    assert np.sum(in_box(off.pixels[BOX_FRAME:], shrink=10.0)) > 50
    err_off = static_errors(video, off)
    print(f"  static-model error: p99 {np.nanpercentile(err, 99):.3f} px with the check, max "
          f"{np.nanmax(err_off):.1f} px without")
    assert np.nanmax(err_off) > 10.0
    # Tracks running into the static also collapse onto one another: the spacing rule
    # ends the younger of two that come within min_distance / 2 = 10 px.
    assert off.stats.ended["merged"] > 0
    obs = np.isfinite(off.pixels[..., 0])
    for k in range(obs.shape[0]):
        p = off.pixels[k, obs[k]]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        assert d[np.triu_indices(len(p), 1)].min() >= 10.0


# ---------------------------------------------------------------------------------
# Gyro log


def interpolation_weights(gyro_t, t):
    """(T, G): ω(t) = weights @ samples, from interpolating unit impulses."""
    g = len(gyro_t)
    return np.stack([_gyro_log.interpolate_gyro(gyro_t, np.repeat(np.eye(g)[:, [j]], 3, axis=1), t)[:, 0]
                     for j in range(g)], axis=1)


def test_gyro_interpolation_beats_linear_on_a_sparse_gyro():
    """20 Hz gyro with jittered stamps against 30 fps frames: the local quintic is exact
    on a degree-5 polynomial and > 20x closer than linear on a multisine; its weights
    do not amplify white noise (sum of squares <= 1 for even stamps, <= 1.2 with
    ±20 % jitter) and sum to 1."""
    rng = np.random.default_rng(3)
    gt = np.arange(0, 3.01, 0.05) + rng.uniform(-0.01, 0.01, 61)
    t = np.arange(0.02, 2.95, 1 / 30)
    poly = lambda x: np.stack([1 + x - 2 * x**3 + 0.3 * x**5, x**2, -x**4], axis=1)  # noqa: E731
    np.testing.assert_allclose(_gyro_log.interpolate_gyro(gt, poly(gt), t), poly(t), rtol=1e-9, atol=1e-9)
    sig = lambda x: np.stack([0.5 * np.sin(2 * np.pi * x), 0.3 * np.cos(2 * np.pi * 1.3 * x), 0 * x], 1)  # noqa: E731
    quintic = np.abs(_gyro_log.interpolate_gyro(gt, sig(gt), t) - sig(t)).max()
    linear = np.abs(np.stack([np.interp(t, gt, sig(gt)[:, a]) for a in range(3)], 1) - sig(t)).max()
    print(f"\nsparse gyro: max error quintic {quintic:.2e}, linear {linear:.2e} rad/s")
    assert quintic < linear / 20
    even = np.arange(0, 3.01, 0.05)
    for stamps, bound in ((even, 1.0), (gt, 1.2)):
        tt = np.linspace(stamps[2], stamps[-3], 700)
        w = interpolation_weights(stamps, tt)
        assert np.all((w**2).sum(axis=1) <= bound + 1e-9)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)


def write_csv(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,omega_x,omega_y\n0,0,0\n1,0,0\n", r"missing column\(s\) omega_z"),
        ("time,wx,wy,wz\n0,0,0,0\n1,0,0,0\n", r"missing column\(s\) t, omega_x, omega_y, omega_z"),
        ("t,omega_x,omega_y,omega_z\n0,0,0,0\n0.5,0,0,0\n0.5,0,0,0\n1,0,0,0\n",
         r"row 4, column t: times must strictly increase, but t = 0.5 s follows t = 0.5 s \(row 3\)"),
        ("t,omega_x,omega_y,omega_z\n0,0,0,0\n1,0,abc,0\n", r"row 3, column omega_y: not a number: 'abc'"),
        ("t,omega_x,omega_y,omega_z\n0,0,0,0\n1,0,0,inf\n", r"row 3, column omega_z: not finite"),
        ("t,omega_x,omega_y,omega_z\n0,0,0,0\n1,0,,0\n", r"row 3, column omega_y: empty cell"),
        ("t,omega_x,omega_y,omega_z\n0,0,0,0\n1,0,0\n", r"row 3 has 3 cells, the header has 4"),
        ("t,omega_x,omega_y,omega_z\n0,0,0,0\n", r"1 sample\(s\); need at least 2"),
        ("", "empty gyro log"),
    ],
)
def test_bad_gyro_csv(tmp_path, text, message):
    path = write_csv(tmp_path / "gyro.csv", text)
    with pytest.raises(cj.CamobsInputError, match=message) as err:
        _gyro_log.read_gyro_csv(path)
    assert str(path) in str(err.value)


def test_gyro_columns_in_any_order_extra_columns_ignored(tmp_path):
    path = write_csv(tmp_path / "g.csv", "temp,omega_z,t,omega_y,omega_x\n20,3,0,2,1\n21,6,1,5,4\n\n")
    t, w = _gyro_log.read_gyro_csv(path)
    np.testing.assert_array_equal(t, [0, 1])
    np.testing.assert_array_equal(w, [[1, 2, 3], [4, 5, 6]])


def test_gyro_log_must_cover_the_video(clean, tmp_path, monkeypatch):
    """A log starting after the first frame fails before any tracking; one ending a
    fraction of a frame before the last frame fails after it, exactly."""
    t, w = _gyro_log.read_gyro_csv(clean.gyro_path)
    late = tmp_path / "late.csv"
    _gyro_log.write_gyro_csv(late, t[t > 0.1], w[t > 0.1])
    short = tmp_path / "short.csv"
    cut = clean.ts[-1] - 0.5 / FPS
    _gyro_log.write_gyro_csv(short, t[t < cut], w[t < cut])

    def no_tracking(self, frame):
        raise AssertionError("tracking started")

    with monkeypatch.context() as m:
        m.setattr(cjv.LKTracker, "update", no_tracking)
        with pytest.raises(cj.CamobsInputError, match=r"late.csv: the gyro log does not cover the video"):
            cjv.track_video(clean.video_path, late, progress=False)
    with pytest.raises(cj.CamobsInputError, match=r"short.csv: the gyro log does not cover the video.*"
                       r"the frames 0 .. 2.5 s"):
        cjv.track_video(clean.video_path, short, progress=False)
    gap = tmp_path / "gap.csv"
    drop = (t > 1.0) & (t < 1.2)  # 40 samples lost
    _gyro_log.write_gyro_csv(gap, t[~drop], w[~drop])
    with pytest.raises(cj.CamobsInputError, match=r"gap.csv: the gyro log has a gap of 0.2 s between t = 1 and 1.2 s"):
        cjv.track_video(clean.video_path, gap, progress=False)


# ---------------------------------------------------------------------------------
# Bad video input


@pytest.fixture
def gyro_csv(tmp_path):
    path = tmp_path / "gyro.csv"
    _gyro_log.write_gyro_csv(path, np.linspace(-1, 10, 200), np.zeros((200, 3)))
    return path


def test_unreadable_or_missing_video(tmp_path, gyro_csv):
    bad = tmp_path / "clip.avi"
    bad.write_text("this is not a video")
    with pytest.raises(cj.CamobsInputError, match=r"clip.avi: not a video OpenCV can decode"):
        cjv.track_video(bad, gyro_csv, progress=False)
    with pytest.raises(cj.CamobsInputError, match=r"video not found: .*nothere.mp4"):
        cjv.track_video(tmp_path / "nothere.mp4", gyro_csv, progress=False)


def test_bad_image_folders(tmp_path, gyro_csv):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no frames here")
    with pytest.raises(cj.CamobsInputError, match=r"empty: empty folder: no images"):
        cjv.track_video(empty, gyro_csv, fps=30, progress=False)
    few = tmp_path / "few"
    cjv.write_frames(few, np.random.default_rng(0).integers(0, 256, (5, 64, 64), dtype=np.uint8), 30)
    with pytest.raises(cj.CamobsInputError, match=r"few is a folder of images: give its frame rate"):
        cjv.track_video(few, gyro_csv, progress=False)
    with pytest.raises(cj.CamobsInputError, match=r"too few frames: 5, need at least 10"):
        cjv.track_video(few, gyro_csv, fps=30, progress=False)
    flat = tmp_path / "flat"
    cjv.write_frames(flat, np.full((12, 64, 64), 128, np.uint8), 30)
    with pytest.raises(cj.CamobsInputError, match=r"flat: no trackable corners in any of its 12 frames"):
        cjv.track_video(flat, gyro_csv, fps=30, progress=False)
    with pytest.raises(cj.CamobsInputError, match=r"fps must be a positive"):
        cjv.track_video(flat, gyro_csv, fps=0.0, progress=False)
    (flat / "frame_00005.png").write_text("a broken image")
    with pytest.raises(cj.CamobsInputError, match=r"frame_00005.png: not an image OpenCV can read"):
        cjv.track_video(flat, gyro_csv, fps=30, progress=False)
    cv2.imwrite(str(flat / "frame_00005.png"), np.full((32, 64), 128, np.uint8))
    with pytest.raises(cj.CamobsInputError, match=r"flat: frame 5 is 64x32 px, the previous ones 64x64"):
        cjv.track_video(flat, gyro_csv, fps=30, progress=False)


def test_without_opencv_says_how_to_install(monkeypatch, tmp_path, gyro_csv):
    monkeypatch.setitem(sys.modules, "cv2", None)  # `import cv2` now raises ImportError
    with pytest.raises(ImportError, match=r"pip install camobs-jax\[video\]"):
        cjv.track_video(tmp_path, gyro_csv, fps=30, progress=False)


def test_progress_bar(flicker, capsys):
    pytest.importorskip("tqdm")
    _, folder, gyro = flicker
    cjv.track_video(folder, gyro, fps=FPS, progress=True)
    assert f"{N_FRAMES}/{N_FRAMES}" in capsys.readouterr().err
    cjv.track_video(folder, gyro, fps=FPS, progress=False)
    assert capsys.readouterr().err == ""
