"""Motion logs from camera files (telemetry, Gyroflow .gcsv, CSV) and the coarse
camera-gyro sync, on synthetic logs and on the real GoPro HERO5 clip in tests/data."""

import json
import pathlib
import sys

import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._errors import CamobsInputError
from camobs_jax._sync import coarse_offset
from camobs_jax._telemetry import read_motion

from ._lens_data import lens_clip

KARMA = pathlib.Path(__file__).parent / "data" / "gopro-karma" / "karma.mp4"


def _gcsv(path, rows, meta=("tscale,0.001", "gscale,0.00122173047", "orientation,YxZ", "vendor,potatocam",
                            "lens_info,wide")):
    text = ["GYROFLOW IMU LOG", "version,1.3", *meta, "t,gx,gy,gz,ax,ay,az"]
    text += [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(text) + "\n")
    return path


def test_gcsv_is_read_in_seconds_and_rad_per_second(tmp_path):
    rows = [[5 * i, 100 + i, -200, 300, 0, 0, 0] for i in range(50)]
    log = read_motion(_gcsv(tmp_path / "a.gcsv", rows))
    np.testing.assert_allclose(log.t, 0.005 * np.arange(50))
    np.testing.assert_allclose(log.omega[3], np.array([103, -200, 300]) * 0.00122173047)
    assert log.source == "gcsv" and log.orientation == "YxZ" and log.camera_brand == "potatocam"
    assert log.lens_mode == "wide"
    with pytest.raises(CamobsInputError, match="not a Gyroflow .gcsv"):
        read_motion(tmp_path.joinpath("b.gcsv").write_text("t,gx\n") and tmp_path / "b.gcsv")
    with pytest.raises(CamobsInputError, match="times must strictly increase"):
        read_motion(_gcsv(tmp_path / "c.gcsv", [[0, 1, 1, 1, 0, 0, 0], [0, 1, 1, 1, 0, 0, 0]]))
    with pytest.raises(CamobsInputError, match="above 50 rad/s"):
        read_motion(_gcsv(tmp_path / "d.gcsv", [[i, 1, 1, 1, 0, 0, 0] for i in range(5)],
                          meta=("tscale,0.001", "gscale,100")))


def test_without_telemetry_parser_the_message_says_what_to_do(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "telemetry_parser", None)   # what a 3.13 user has
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\0" * 64)
    with pytest.raises(CamobsInputError, match=r"camobs-jax\[telemetry\].*3\.12 or older.*\.gcsv"):
        read_motion(video)


def test_coarse_sync_finds_a_large_offset():
    """A 300 ms clock offset (the fine fit alone starts at 0): the coarse search finds
    it within 10 ms, with a clear peak."""
    clip = lens_clip(duration=3.0, n_points=40, pixel_std=0.3, offset=0.3, readout=0.0, dist=(0, 0, 0, 0), seed=5)
    s = coarse_offset(clip.rec)
    assert abs(s.offset - 0.3) < 0.01, s.to_dict()
    assert s.correlation > 0.95 and s.second < s.correlation - 0.02
    with pytest.raises(CamobsInputError, match="raw gyro stream"):
        coarse_offset(cj.recording_from_arrays(clip.rec.ts, clip.rec.omega, clip.rec.pixels_nan(),
                                               clip.rec.image_size))


@pytest.mark.skipif(sys.version_info >= (3, 13), reason="telemetry-parser has no wheel for 3.13")
def test_gopro_telemetry_is_read(tmp_path):
    pytest.importorskip("telemetry_parser")
    log = read_motion(KARMA)
    assert log.source == "telemetry" and (log.camera_brand, log.camera_model) == ("GoPro", "HERO5 Black")
    assert log.t.shape == (4795,) and log.omega.shape == (4795, 3)
    assert abs((len(log.t) - 1) / (log.t[-1] - log.t[0]) - 397.5) < 1.0
    # deg/s became rad/s: the clip's rates stay under 2 rad/s.
    assert 0.1 < np.max(np.abs(log.omega)) < 2.0
    assert any("regenerated" in n for n in log.notes) and log.orientation is None


@pytest.mark.skipif(sys.version_info >= (3, 13), reason="telemetry-parser has no wheel for 3.13")
def test_gopro_clip_tracked_from_its_own_telemetry_and_synced(tmp_path):
    """`track karma.mp4` with no --gyro reads the GPMF gyro; the coarse sync puts
    the frames at gyro time t - 37 ms (the README of the data found 32-34 ms by eye)."""
    pytest.importorskip("telemetry_parser")
    from camobs_jax._tracks import tracks_metadata
    from camobs_jax.cli import main

    out = tmp_path / "karma.npz"
    assert main(["track", str(KARMA), "--out", str(out), "--no-progress", "--max-tracks", "100"]) == 0
    meta = tracks_metadata(out)
    assert meta["gyro_source"] == "telemetry" and meta["camera_model"] == "HERO5 Black"
    rec = cj.load_tracks(out)
    assert rec.n_points >= 60 and rec.gyro_t is not None
    s = coarse_offset(rec)
    assert -0.05 < s.offset < -0.025 and s.correlation > 0.99, s.to_dict()
    (tmp_path / "sync.json").write_text(json.dumps(s.to_dict()))
    # Which gyro axis turns the camera: the pan (camera y = -imu x, the data's README)
    # stands out; tilt and roll are too weakly excited to name theirs.
    from camobs_jax._sync import axis_evidence

    ev = axis_evidence(rec, s.offset)
    assert ev.t[0, 1] < -100, ev.t
    assert np.all(np.abs(ev.t[:, [0, 2]]) < 30), ev.t   # camera x and z: no axis named


@pytest.mark.slow
def test_gopro_pipeline_on_the_first_seconds(tmp_path):
    """The pipeline on the clip's first 2 s (the drone hovers: no turn to calibrate
    from): the lens-and-shutter fit runs, is not called successful, names what it
    cannot identify, and exports nothing. Slow: tracking the clip and a lens-and-shutter
    fit, ~3 min on 2 cores (15 GB before the gyro log was cut to the frames' span,
    tests/test_batch_gyro.py::test_a_long_gyro_log_is_cut_to_the_frames)."""
    pytest.importorskip("telemetry_parser")
    from camobs_jax._tracks import save_tracks, tracks_metadata
    from camobs_jax.cli import main

    out = tmp_path / "karma.npz"
    assert main(["track", str(KARMA), "--out", str(out), "--no-progress", "--max-tracks", "100"]) == 0
    meta = tracks_metadata(out)
    rec = cj.load_tracks(out)
    ts = np.asarray(rec.ts)
    keep = ts <= 2.0
    first = cj.recording_from_arrays(ts[keep], np.asarray(rec.omega)[keep], np.asarray(rec.pixels_nan())[keep],
                                     rec.image_size, gyro_t=np.asarray(rec.gyro_t), gyro=np.asarray(rec.gyro))
    save_tracks(tmp_path / "first.npz", first, meta=meta)
    rc = main(["estimate", str(tmp_path / "first.npz"), "--distortion", "kb4", "--rolling-shutter",
               "--out", str(tmp_path / "first.json"), "--export", f"opencv:{tmp_path / 'first.yaml'}"])
    res = json.loads((tmp_path / "first.json").read_text())
    assert rc == 1 and res["status"] != "successful"
    unidentified = [n for n, row in res["identification"].items() if not row["identified"]]
    assert "fx" in unidentified and "fy" in unidentified, res["identification"]
    assert "not identified" in res["message"] and not (tmp_path / "first.yaml").exists()


def test_track_without_a_motion_track_says_so(tmp_path, capsys):
    pytest.importorskip("telemetry_parser")
    from camobs_jax.cli import main

    video = tmp_path / "plain.avi"
    video.write_bytes(b"RIFF" + b"\0" * 60)
    rc = main(["track", str(video), "--out", str(tmp_path / "t.npz"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "no motion track telemetry-parser can read" in err and "--gyro" in err, err


def test_gcsv_written_from_a_simulated_recording_reads_back():
    """A simulated recording's gyro stream written as a .gcsv (1 µs ticks, 1e-6 rad/s
    units) reads back to the same samples within half a tick and half a unit."""
    import tempfile

    from camobs_jax._telemetry import write_gcsv

    clip = lens_clip(duration=1.0, n_points=10, pixel_std=0.0, seed=6)
    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "sim.gcsv"
        write_gcsv(path, clip.gyro_t + 0.25, clip.gyro, orientation="zxY", note="simulated")
        log = read_motion(path)
    assert log.source == "gcsv" and log.orientation == "zxY" and log.t.shape == clip.gyro_t.shape
    assert np.max(np.abs(log.t - (clip.gyro_t + 0.25))) <= 0.5e-6 + 1e-12
    assert np.max(np.abs(log.omega - clip.gyro)) <= 0.5e-6 + 1e-12
