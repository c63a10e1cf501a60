"""Tracks files (NPZ/CSV): round trips, each malformed file's own message, and the
``estimate`` command end to end on small files with dropouts."""

import argparse
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._estimate import estimate
from camobs_jax._motion import ConstantIntrinsics
from camobs_jax._recording import MIN_FRAMES, Recording
from camobs_jax._recording import recording_from_arrays as tracks_from_arrays
from camobs_jax._simulate import Scenario
from camobs_jax._tracks import load_tracks, save_tracks
from camobs_jax.cli import _estimate as cli_estimate

from .helpers import PAPER_K, PAPER_POINTS

PAPER5 = PAPER_POINTS + [[0.25, 0.25, 3.0]]


def scene_arrays(points=PAPER_POINTS, k=PAPER_K, image_size=(780, 582), duration=5.0, omega=None,
                 key=0, pixel_std=0.0, gyro_std=0.0):
    """(t, omega (T, 3), pixels (T, N, 2)) of a simulated pan-tilt run, as numpy."""
    sc = Scenario(ConstantIntrinsics(jnp.asarray(k, float)), omega or cj.PaperAngularVelocity(),
                  jnp.asarray(points, float), image_size, 30.0, duration)
    truth = cj.check_scenario(sc)
    meas = cj.measure(truth, jax.random.PRNGKey(key), pixel_noise=cj.GaussianNoise(pixel_std),
                      gyro_std=gyro_std)
    om = np.asarray(truth.omega).copy()
    om[:, :2] = np.asarray(meas.omega)[:, :2]
    return np.asarray(truth.ts), om, np.asarray(meas.pixels)


@pytest.fixture(scope="module")
def arrays():
    return scene_arrays(PAPER5)


def with_dropouts(pixels, ts):
    px = pixels.copy()
    px[ts > 3.0, 0] = np.nan  # reference point 1 ends early
    px[ts < 1.0, 2] = np.nan  # track 3 starts late
    px[(ts > 2.0) & (ts < 2.5), 4] = np.nan  # track 5 has a gap
    px[(ts > 4.0) & (ts < 4.2), 1, 1] = np.nan  # half a position missing = missing
    return px


def test_roundtrip_npz_and_csv(tmp_path, arrays):
    t, om, px = arrays
    px = with_dropouts(px, t)
    for omega in (om, om[:, :2]):
        tr = tracks_from_arrays(t, omega, px, (780, 582))
        assert tr.has_omega_z == (omega.shape[1] == 3)
        for name in ("tracks.npz", "tracks.csv"):
            save_tracks(tmp_path / name, tr)
            back = load_tracks(tmp_path / name, image_size=None if name.endswith("npz") else (780, 582))
            assert back.image_size == (780, 582)
            assert back.has_omega_z == tr.has_omega_z
            np.testing.assert_array_equal(np.asarray(back.mask), np.asarray(tr.mask))
            np.testing.assert_array_equal(np.asarray(back.pixels), np.asarray(tr.pixels))
            np.testing.assert_array_equal(np.asarray(back.omega), np.asarray(tr.omega))
    mask = np.asarray(tr.mask)
    assert not mask[t > 3.0, 0].any() and mask[t <= 3.0, 0].all()
    assert not mask[(t > 4.0) & (t < 4.2), 1].any()
    assert np.all(np.asarray(tr.pixels)[~mask] == 0.0)  # NaN never enters the arrays
    if om.shape[1] == 2:
        assert np.all(np.asarray(tr.omega)[:, 2] == 0)


def test_short_tracks_dropped_and_one_recording_type(arrays):
    t, om, px = arrays
    px = np.concatenate([px, np.full_like(px[:, :1], np.nan)], axis=1)
    px[5, -1] = [100.0, 100.0]  # seen in one frame only: constrains nothing
    tr = tracks_from_arrays(t, om, px, (780, 582))
    assert tr.n_points == 5
    np.testing.assert_array_equal(np.asarray(tr.track_ids), np.arange(5))
    cj.validate_recording(tr)
    # Simulated measurements are the same type, with the same field names and shapes.
    meas = cj.measure(cj.simulate_truth(cj.paper_scenario(PAPER5, n_points=5, duration=5.0)))
    assert isinstance(tr, Recording) and isinstance(meas, Recording)
    assert meas.omega.shape == tr.omega.shape == (t.shape[0], 3) and meas.mask.shape == tr.mask.shape
    assert meas.n_points == tr.n_points and not meas.has_omega_z


def _write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def _bad_cases(t, om, px):
    """name -> (writer(tmp_path) -> (path, image_size), regex of its own message)."""
    size = np.array([780, 582])

    def npz(**over):
        def write(tmp):
            d = {"t": t, "omega": om, "pixels": px, "image_size": size}
            d.update(over)
            d = {k: v for k, v in d.items() if v is not None}
            return _write_npz(tmp / "bad.npz", **d), None
        return write

    def csv_text(text):
        def write(tmp):
            p = tmp / "bad.csv"
            p.write_text(text)
            return p, (780, 582)
        return write

    header = "t,omega_x,omega_y," + ",".join(f"u{i},v{i}" for i in range(1, 5))
    good_row = lambda k: ",".join(str(v) for v in [t[k], om[k, 0], om[k, 1], *px[k, :4].reshape(-1)])
    body = "\n".join(good_row(k) for k in range(12))
    collinear = px.copy()
    collinear[:, :, 1] = 0.5 * collinear[:, :, 0] + 10.0
    few = px.copy()
    few[:, 3:] = np.nan
    apart = px.copy()  # 5 tracks, but never 4 at once
    apart[: len(t) // 2, :2] = np.nan
    apart[len(t) // 2 :, 2:] = np.nan
    nonfinite_w = om.copy()
    nonfinite_w[7, 1] = np.nan
    t_back = t.copy()
    t_back[9] = t_back[8]
    inf_px = px.copy()
    inf_px[3, 1, 0] = np.inf
    return {
        "missing array": (npz(pixels=None), r"missing array\(s\) \['pixels'\]"),
        "t shape": (npz(t=t[:, None]), r"wrong shape: t must be 1-D"),
        "omega shape": (npz(omega=om[:, :1]), r"wrong shape: omega must have shape"),
        "omega length": (npz(omega=om[:-1]), r"wrong shape: omega must have shape"),
        "pixels shape": (npz(pixels=px[..., :1]), r"wrong shape: pixels must have shape"),
        "image size": (npz(image_size=np.array([780.0, -1.0])), r"image_size must be two positive numbers"),
        "no image size": (npz(image_size=None), r"no 'image_size' array"),
        "csv header": (csv_text("t,wx,wy,u1,v1\n0,0,0,1,1\n"), r"CSV header must be"),
        "csv ragged": (csv_text(header + "\n" + body + "\n1,2,3\n"), r"CSV row 14 has 3 cells"),
        "csv text": (csv_text(header + "\n" + body.replace(str(px[2, 1, 0]), "abc", 1) + "\n"),
                     r"not a number: 'abc'"),
        "non-finite omega": (npz(omega=nonfinite_w), r"omega is not finite at frame 7"),
        "t not increasing": (npz(t=t_back), r"t is not strictly increasing: t\[9\]"),
        "too few frames": (npz(t=t[:5], omega=om[:5], pixels=px[:5]), rf"too few frames: 5, need at least {MIN_FRAMES}"),
        "too few tracks": (npz(pixels=few), r"fewer than 4 usable tracks: 3 of 5"),
        "never 4 together": (npz(pixels=apart), r"fewer than 4 usable tracks in any one frame"),
        "collinear": (npz(pixels=collinear), r"Assumption 1 violated: all 5 tracks seen in frame \d+ are collinear"),
        "inf pixels": (npz(pixels=inf_px), r"pixels contain inf \(frame 3, track 2\)"),
        "no rotation": (npz(omega=np.zeros_like(om)), r"no excitation: .* about x \(tilt\).* fy is unobservable"),
        "tilt only": (npz(omega=om * np.array([1.0, 0.0])), r"no excitation: .* about y \(pan\).* fx is unobservable"),
    }


def test_each_malformed_file_has_its_own_message(tmp_path, arrays):
    t, om, px = arrays
    cases = _bad_cases(t, om[:, :2], px)
    messages = {}
    for name, (write, pattern) in cases.items():
        path, size = write(tmp_path)
        with pytest.raises(cj.CamobsInputError, match=pattern) as info:
            load_tracks(path, image_size=size)
        messages[name] = str(info.value)
    assert len(set(messages.values())) == len(messages)


def test_csv_needs_image_size_and_unknown_type(tmp_path, arrays):
    t, om, px = arrays
    tr = tracks_from_arrays(t, om, px, (780, 582))
    save_tracks(tmp_path / "a.csv", tr)
    with pytest.raises(cj.CamobsInputError, match="CSV tracks need the image size"):
        load_tracks(tmp_path / "a.csv")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(cj.CamobsInputError, match="unknown tracks file type '.txt'"):
        load_tracks(tmp_path / "a.txt")
    with pytest.raises(cj.CamobsInputError, match="not found"):
        load_tracks(tmp_path / "nope.npz")


# --- the estimate command, end to end ---------------------------------------------


def run_estimate(argv):
    parser = argparse.ArgumentParser()
    cli_estimate.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["estimate", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def dropout_files(tmp_path_factory):
    t, om, px = scene_arrays(PAPER5)
    px = with_dropouts(px, t)
    d = tmp_path_factory.mktemp("tracks")
    tr = tracks_from_arrays(t, om[:, :2], px, (780, 582))
    save_tracks(d / "tracks.npz", tr)
    save_tracks(d / "tracks.csv", tr)
    return d


def _read(path):
    with open(path) as fh:
        return json.load(fh)


def test_estimate_batch_npz(dropout_files, tmp_path, capsys):
    out = tmp_path / "batch.json"
    assert run_estimate([str(dropout_files / "tracks.npz"), "--method", "batch", "--out", str(out)]) == 0
    res = _read(out)
    assert res["method"] == "batch" and res["status"] == "successful"
    np.testing.assert_allclose([res[n] for n in ("fx", "fy", "u0", "v0")], PAPER_K, rtol=1e-6)
    assert all(res[f"{n}_std"] is not None for n in ("fx", "fy", "u0", "v0"))
    assert res["iterations"] > 0 and res["residual_rms"] < 1e-4
    assert res["n_points"] == 5 and res["image_size"] == [780, 582]
    assert "batch: fx=" in capsys.readouterr().out


def test_estimate_linear_csv(dropout_files, tmp_path):
    out = tmp_path / "linear.json"
    rc = run_estimate([str(dropout_files / "tracks.csv"), "--method", "linear", "--image-size", "780", "582",
                       "--out", str(out)])
    res = _read(out)
    assert rc == 0 and res["status"] == "successful" and res["fx_std"] is None
    np.testing.assert_allclose([res[n] for n in ("fx", "fy", "u0", "v0")], PAPER_K, rtol=1e-4)


@pytest.mark.parametrize("method", ["fang2011", "observer"])
def test_estimate_observer_survives_loss_of_point_1(tmp_path, method):
    t, om, px = scene_arrays(PAPER5, duration=8.0)
    save_tracks(tmp_path / "long.csv", tracks_from_arrays(t, om[:, :2], with_dropouts(px, t), (780, 582)))
    out = tmp_path / "observer.json"
    rc = run_estimate([str(tmp_path / "long.csv"), "--method", method, "--image-size", "780", "582",
                       "--initial", "500", "510", "400", "300", "--out", str(out)])
    res = _read(out)
    if method == "fang2011":
        # Noise-free tracks, and the paper's observer still 0.5-0.8 % off at 8 s: its
        # estimate does not explain them, and the diagnosis says the estimate is the cause.
        assert rc == 1 and res["status"] == "model_mismatch"
        assert res["likely_causes"][0]["name"] == "the estimate itself"
    else:
        assert rc == 0 and res["status"] == "successful"
    # track 3 starts late: the paper's observer leaves it out, the EKF (what
    # "observer" means) lets it join when it appears
    assert res["tracks_used"] == ([1, 2, 4, 5] if method == "fang2011" else [1, 2, 3, 4, 5])
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    assert np.all(np.isfinite(k))
    # Point 1 is gone after 3 s of 8 (fy is still ~50 px off then); the estimate keeps
    # converging from (500, 510, 400, 300) instead of freezing.
    np.testing.assert_allclose(k[:2], PAPER_K[:2], rtol=0.02)
    np.testing.assert_allclose(k[2:], PAPER_K[2:], atol=5.0)


def test_estimate_rejects_bad_options(dropout_files, tmp_path):
    with pytest.raises(cj.CamobsInputError, match="bias=True .*estimated by method='batch' or 'ekf'"):
        run_estimate([str(dropout_files / "tracks.npz"), "--method", "linear", "--bias", "--out",
                      str(tmp_path / "x.json")])
    with pytest.raises(cj.CamobsInputError, match="CSV tracks need the image size"):
        run_estimate([str(dropout_files / "tracks.csv"), "--out", str(tmp_path / "x.json")])
    npz = str(dropout_files / "tracks.npz")
    for bad in ("-1", "0", "nan"):   # a negative λ makes the filter unstable: a wrong "success"
        with pytest.raises(cj.CamobsInputError, match="bandwidth= must be a finite number > 0"):
            run_estimate([npz, "--method", "linear", "--bandwidth", bad, "--out", str(tmp_path / "x.json")])
    with pytest.raises(cj.CamobsInputError, match="bandwidth= is only available with method='linear'"):
        run_estimate([npz, "--method", "batch", "--bandwidth", "3", "--out", str(tmp_path / "x.json")])


def test_header_only_csv_and_uppercase_npz(tmp_path, arrays):
    (tmp_path / "empty.csv").write_text("t,omega_x,omega_y,u1,v1,u2,v2,u3,v3,u4,v4\n")
    with pytest.raises(cj.CamobsInputError, match="too few frames: the CSV has a header and no data rows"):
        load_tracks(tmp_path / "empty.csv", image_size=(780, 582))
    t, om, px = arrays
    tracks = tracks_from_arrays(t, om[:, :2], px, (780, 582))
    save_tracks(tmp_path / "x.NPZ", tracks)           # not "x.NPZ.npz"
    back = load_tracks(tmp_path / "x.NPZ")
    np.testing.assert_array_equal(np.asarray(back.pixels), np.asarray(tracks.pixels))


def test_observer_starts_where_assumption_1_holds(tmp_path):
    """4 collinear tracks (Y = 0) from frame 0 and a 5th from frame 5: the observer
    must not start on the collinear frames (it used to, and return fy < 0 as a success)."""
    pts = [[-0.3, 0.0, 3.0], [0.4, 0.0, 2.5], [0.1, 0.0, 4.0], [-0.2, 0.0, 3.5], [0.1, 0.3, 3.0]]
    truth = cj.simulate_truth(cj.paper_scenario(pts))
    px = np.array(truth.pixels)
    px[:5, 4] = np.nan
    tracks = tracks_from_arrays(truth.ts, np.asarray(truth.omega[:, :2]), px, (780, 582))
    res = estimate(tracks, "observer")
    assert res.details["start_time"] == pytest.approx(float(truth.ts[5]))
    assert res.details["tracks_used"] == [1, 2, 3, 4, 5]
    assert res.status in ("successful", "implausible", "not_converged")
    if res.successful:
        assert np.all(res.intrinsics[:2] > 0)


# --- a camera unlike the paper's: 1280×720, far intrinsics, dropouts, gyro noise ---

HD_K = np.array([1500.0, 1480.0, 660.0, 350.0])
HD_SIZE = (1280, 720)


def hd_tracks(duration, pixel_std, gyro_std):
    """8 tracks of a 1280×720 run (track 1 ends at 2 s, track 4 starts at 1.5 s,
    track 6 has a 2 s gap, track 7 ends at 4 s), gyro (ωx, ωy) with white noise."""
    sc = Scenario(ConstantIntrinsics(jnp.asarray(HD_K)), cj.PaperAngularVelocity(), jnp.zeros((8, 3)),
                  HD_SIZE, 30.0, duration)
    pts, ok = cj.random_scene(jax.random.PRNGKey(1), sc, 8, region=0.6)
    assert bool(ok)
    t, om, px = scene_arrays(np.asarray(pts), HD_K, HD_SIZE, duration=duration, key=3, pixel_std=pixel_std,
                             gyro_std=gyro_std)
    px = px.copy()
    px[t > 2.0, 0] = np.nan
    px[t < 1.5, 3] = np.nan
    px[(t > 1.0) & (t < 3.0), 5] = np.nan
    px[t > 4.0, 6] = np.nan
    return tracks_from_arrays(t, om[:, :2], px, HD_SIZE)


@pytest.fixture(scope="module")
def hd_file(tmp_path_factory):
    """5 s, pixel noise 0.3 px, gyro noise 1e-3 rad/s, as CSV and NPZ."""
    d = tmp_path_factory.mktemp("hd")
    tr = hd_tracks(5.0, 0.3, 1e-3)
    save_tracks(d / "hd.csv", tr)
    save_tracks(d / "hd.npz", tr)
    return d


def test_estimate_hd_camera_far_intrinsics_dropouts_gyro_noise(hd_file, tmp_path):
    out = tmp_path / "batch.json"
    assert run_estimate([str(hd_file / "hd.csv"), "--method", "batch", "--image-size", "1280", "720",
                         "--out", str(out)]) == 0
    res = _read(out)
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    assert res["status"] == "successful" and res["n_points"] == 8 and res["image_size"] == [1280, 720]
    # The start is closed form from the data (image centre, first-order f), not the paper's.
    assert res["initial"][2:] == [640.0, 360.0]
    # Gyro noise is not in the model, so the error can exceed the reported std.
    np.testing.assert_allclose(k[:2], HD_K[:2], rtol=0.005)
    np.testing.assert_allclose(k[2:], HD_K[2:], atol=10.0)
    assert 0.25 < res["noise_std"] < 0.4

    out = tmp_path / "linear.json"
    # The closed form is biased by the noise (0.6 % on fx, 1.7 % on fy here): its
    # intrinsics do not explain the tracks, and the adequacy check says so.
    assert run_estimate([str(hd_file / "hd.npz"), "--method", "linear", "--out", str(out)]) == 1
    lin = _read(out)
    assert lin["status"] == "model_mismatch" and lin["image_size"] == [1280, 720]
    assert lin["likely_causes"][0]["name"] == "the estimate itself"
    # Closed form, biased by the noise (W is built from noisy pixels): a few %.
    np.testing.assert_allclose([lin[n] for n in ("fx", "fy")], HD_K[:2], rtol=0.05)
    np.testing.assert_allclose([lin[n] for n in ("u0", "v0")], HD_K[2:], atol=10.0)


def test_estimate_observer_hd_camera_survives_loss_of_track_1(tmp_path):
    """8 s, exact pixels, gyro noise 1e-3 rad/s; the observer starts 15 % off (f =
    image width) and its point 1 is lost at 2 s."""
    save_tracks(tmp_path / "hd8.npz", hd_tracks(8.0, 0.0, 1e-3))
    out = tmp_path / "observer.json"
    # the EKF is told the gyro noise (without it, it takes the gyro as exact and its
    # estimate of v0 ends 6.3 px off, measured)
    rc = run_estimate([str(tmp_path / "hd8.npz"), "--method", "observer", "--initial", "1280", "1280", "640", "360",
                       "--gyro-std", "1e-3", "--out", str(out)])
    res = _read(out)
    assert rc == 0 and res["status"] == "successful" and res["image_size"] == [1280, 720]
    assert res["tracks_used"] == [1, 2, 3, 4, 5, 6, 7, 8]  # track 4 starts late, and joins the EKF
    assert res["kind"] == "ekf" and res["fx_std"] is not None and len(res["history"]["t"]) > 100
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    np.testing.assert_allclose(k[:2], HD_K[:2], rtol=0.015)
    np.testing.assert_allclose(k[2:], HD_K[2:], atol=5.0)


def test_repeated_batch_estimate_runs_its_kept_program_without_solver_imports(dropout_files, tmp_path):
    """The command line keeps the batch fit as an exported program (``_aot``): a
    second ``estimate --method batch`` on same-shaped tracks runs it without importing
    diffrax, optimistix, lineax, xarray or matplotlib (what makes it fast), and gives
    the numbers of the in-process fit."""
    env = dict(os.environ, CAMOBS_JAX_CACHE_DIR=str(tmp_path / "cache"))
    heavy = ("diffrax", "optimistix", "lineax", "xarray", "matplotlib")
    code = ("import sys, json; from camobs_jax.cli import main; "
            f"rc = main(['estimate', {str(dropout_files / 'tracks.npz')!r}, '--method', 'batch', '--out', sys.argv[1]]); "
            f"print(json.dumps([rc, sorted(m for m in {heavy!r} if m in sys.modules)]))")
    runs = []
    for name in ("first.json", "second.json"):
        out = subprocess.run([sys.executable, "-c", code, str(tmp_path / name)], env=env, capture_output=True,
                             text=True, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert runs[0][0] == 0 and "diffrax" in runs[0][1]     # the first one traces the fit (via _results)
    assert runs[1] == [0, []], runs[1]
    assert len(list((tmp_path / "aot").glob("calibrate_batch-*.jaxexport"))) == 1
    inproc = tmp_path / "inproc.json"
    assert run_estimate([str(dropout_files / "tracks.npz"), "--method", "batch", "--out", str(inproc)]) == 0
    a, b = _read(tmp_path / "second.json"), _read(inproc)
    np.testing.assert_allclose([a[n] for n in ("fx", "fy", "u0", "v0", "fx_std")],
                               [b[n] for n in ("fx", "fy", "u0", "v0", "fx_std")], rtol=1e-12)
    assert a["status"] == b["status"] == "successful"
