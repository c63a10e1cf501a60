"""A synthetic rotating-camera video (a scikit-image picture warped by A Q A⁻¹),
tracked with OpenCV's pyramidal Lucas-Kanade, then calibrated from the tracks by
``camobs-jax estimate --method batch``."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj

cv2 = pytest.importorskip("cv2")
pytest.importorskip("skimage")

import camobs_jax.video as cjv  # noqa: E402
from camobs_jax._simulate import frame_rotations  # noqa: E402
from camobs_jax._tracks import load_tracks, save_tracks  # noqa: E402

# Deliberately not the paper's camera (eq 26): another size, focal ratio and principal point.
K_TRUE = np.array([600.0, 590.0, 330.0, 235.0])
IMAGE_SIZE = (640, 480)


def pan_tilt_profile():
    """Zero-mean pan and tilt angles of about ±6° and ±8°, two tones per axis, ωz = 0."""
    return cj.MultisineAngularVelocity(
        jnp.array([[0.20, 0.08], [0.25, 0.10], [0.0, 0.0]]),
        jnp.array([[0.35, 0.8], [0.3, 0.65], [0.1, 0.1]]),
        jnp.array([[np.pi / 2, 1.0], [np.pi / 2, 2.0], [0.0, 0.0]]),
    )


@pytest.fixture(scope="module")
def video():
    return cjv.synthesize_video(K_TRUE, pan_tilt_profile(), image_size=IMAGE_SIZE, fps=30.0,
                                   duration=4.0, noise_std=1.0, seed=3)


@pytest.fixture(scope="module")
def tracks(video):
    return cjv.track_features(video.frames, max_tracks=60)


def track_errors(video, pixels):
    """Tracked minus true pixels, the truth taken from each track's first position."""
    obs = np.isfinite(pixels[..., 0])
    first = np.argmax(obs, axis=0)
    truth = video.true_pixels(pixels[first, np.arange(pixels.shape[1])], first)
    return np.where(obs[..., None], pixels - truth, np.nan)


def test_rotation_homography_matches_simulated_projection():
    """The warp A Q A⁻¹ moves frame-0 pixels exactly where the simulator's rotated
    3-D points project (convention m(t) = Q(t) m0), whatever their depth."""
    pts = np.array([[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5], [0.1, 0.35, 40.0], [-0.2, -0.3, 0.8]])
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K_TRUE)), pan_tilt_profile(), jnp.asarray(pts),
                     IMAGE_SIZE, 30.0, 2.0)
    truth = cj.simulate_truth(sc)
    rot = np.asarray(frame_rotations(sc.omega, sc.frame_times()))
    hom = cjv.rotation_homography(K_TRUE, rot)
    mapped = cjv.apply_homography(hom, np.broadcast_to(np.asarray(truth.pixels[0]), truth.pixels.shape))
    assert np.max(np.abs(mapped - np.asarray(truth.pixels))) < 1e-8
    # ... and the motion is large enough to matter (tens of px).
    assert np.max(np.abs(mapped - mapped[:1])) > 30


def test_video_frames(video):
    t, h, w = video.frames.shape
    assert (w, h) == IMAGE_SIZE and t == 121 and video.frames.dtype == np.uint8
    assert video.omega.shape == (121, 3) and np.allclose(video.ts[1] - video.ts[0], 1 / 30)
    # The view stays filled with picture: no constant border anywhere in any frame.
    assert video.frames.std(axis=(1, 2)).min() > 20
    # Frame k is frame 0 warped by H(t_k): compare them where both are defined.
    k = 60
    warped = cv2.warpPerspective(video.frames[0].astype(np.float32), video.homographies[k], (w, h),
                                 flags=cv2.INTER_LINEAR, borderValue=np.nan)
    core = np.isfinite(warped)
    core[:20], core[-20:], core[:, :20], core[:, -20:] = False, False, False, False
    diff = warped[core] - video.frames[k][core]
    assert core.sum() > 0.5 * w * h
    assert np.sqrt(np.mean(diff**2)) < 0.15 * video.frames[k].std()


def test_tracks_follow_the_true_motion(video, tracks):
    """Lucas-Kanade tracks against the exact image motion of their first position."""
    err = np.linalg.norm(track_errors(video, tracks), axis=-1)
    rms, p99 = np.sqrt(np.nanmean(err**2)), np.nanpercentile(err, 99)
    print(f"tracking error: rms {rms:.3f} px, median {np.nanmedian(err):.3f} px, 99% {p99:.3f} px, "
          f"{tracks.shape[1]} tracks")
    assert rms < 0.3 and p99 < 1.0
    # Plenty of tracks in every frame.
    assert np.isfinite(tracks[..., 0]).sum(axis=1).min() >= 20


def test_lost_tracks_stay_lost(video, tracks):
    """A track is one contiguous run of frames, NaN elsewhere; the motion pushes some
    out of the image (they end early) and replacements start late."""
    obs = np.isfinite(tracks[..., 0])
    assert np.array_equal(obs, np.isfinite(tracks[..., 1]))
    first = np.argmax(obs, axis=0)
    last = obs.shape[0] - 1 - np.argmax(obs[::-1], axis=0)
    assert np.array_equal(obs.sum(axis=0), last - first + 1)
    assert np.any(last < obs.shape[0] - 1) and np.any(first > 0)
    assert np.all(tracks[obs] >= 0) and np.all(tracks[obs][:, 0] <= IMAGE_SIZE[0] - 1)


def test_tracks_file_format(video, tracks, tmp_path):
    """The NPZ written for ``camobs-jax estimate``: t, omega (T, 3) rad/s, pixels with
    NaN where missing, image_size [w, h]; it loads back unchanged."""
    path = tmp_path / "tracks.npz"
    tr = cjv.tracks_from_video(video, tracks)
    save_tracks(path, tr)
    data = np.load(path)
    assert set(data.files) == {"t", "omega", "pixels", "image_size"}
    assert data["omega"].shape == (121, 3) and data["image_size"].tolist() == list(IMAGE_SIZE)
    np.testing.assert_array_equal(data["t"], video.ts)
    np.testing.assert_allclose(data["omega"], video.omega)
    # Only tracks seen in fewer than 2 frames are dropped; the rest is bit-identical.
    kept = np.isfinite(tracks[..., 0]).sum(axis=0) >= 2
    np.testing.assert_array_equal(data["pixels"], tracks[:, kept])
    back = load_tracks(path)
    assert back.n_points == kept.sum() and back.has_omega_z and back.image_size == IMAGE_SIZE
    np.testing.assert_array_equal(np.asarray(back.mask), np.isfinite(tracks[:, kept, 0]))
    pan_tilt = cjv.tracks_from_video(video, tracks, with_omega_z=False)
    assert not pan_tilt.has_omega_z and np.all(np.asarray(pan_tilt.omega[:, 2]) == 0)


def test_bad_video_input():
    with pytest.raises(cj.CamobsInputError, match="uint8"):
        cjv.track_features(np.zeros((3, 40, 40)))
    with pytest.raises(cj.CamobsInputError, match="shape"):
        cjv.track_features(np.zeros((40, 40), np.uint8))
    with pytest.raises(cj.CamobsInputError, match="intrinsics"):
        cjv.synthesize_video(np.array([600.0, -1.0, 320.0, 240.0]), pan_tilt_profile())


def _estimate_on_points(video, pixels, tmp_path, capsys):
    from camobs_jax import cli

    path, out = tmp_path / "tracks.npz", tmp_path / "result.json"
    save_tracks(path, cjv.tracks_from_video(video, pixels))
    rc = cli.main(["estimate", str(path), "--method", "batch", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    est = np.array([res[n] for n in cj.INTRINSIC_NAMES])
    rel = (est - K_TRUE) / K_TRUE
    print("batch estimate", est, "relative error", rel)
    assert abs(rel[0]) < 5e-3 and abs(rel[1]) < 5e-3
    # The principal point is a few px off at most.
    assert np.all(np.abs(est[2:] - K_TRUE[2:]) < 5.0)


def test_estimate_batch_on_tracked_video(video, tracks, tmp_path, capsys):
    """The whole chain a user would run: video -> LK tracks -> tracks file ->
    ``camobs-jax estimate --method batch``; fx and fy within 0.5 %. The 24 longest
    of the ~110 tracks keep it fast (the dense LM costs ~P² per row, P = 4 + 2N)."""
    obs = np.isfinite(tracks[..., 0]).sum(axis=0)
    keep = np.sort(np.argsort(-obs, kind="stable")[:24])
    _estimate_on_points(video, tracks[:, keep], tmp_path, capsys)


@pytest.mark.slow
def test_estimate_batch_on_all_tracks_of_video(video, tracks, tmp_path, capsys):
    """As above with every track (~110 tracks, 226 unknowns; 10-60 s on 2 cores, load-dependent)."""
    _estimate_on_points(video, tracks, tmp_path, capsys)
