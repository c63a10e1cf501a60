"""A moving object that carries over a third of the observations (issue 16, "a robust
start"): rendered rotating-camera clips (``tests/_clips.py``) with a textured square
crossing the view, a 200 Hz gyro with a bias of 0.008 rad/s per axis, white noise
0.002 rad/s and a 15 ms clock offset, tracked by ``camobs-jax track`` and calibrated
by the default ``camobs-jax estimate`` (robust fit from a consensus start, bias and
offset on for a raw gyro stream). Two scenes, so that nothing is tuned to one: focal
lengths within 0.3 %, principal point within 3 px, every object track rejected and
the static ones kept, and the status ``successful``. The 960×540 crossing scene runs
by default; the other scene and the 1280×720 size are ``slow``."""

import json

import numpy as np
import pytest

pytest.importorskip("cv2")
pytest.importorskip("skimage")

from camobs_jax.cli import main  # noqa: E402

from . import _clips  # noqa: E402

CASES = [
    pytest.param("crossing", _clips.SMALL_SIZE, id="crossing-960x540"),
    pytest.param("diagonal", _clips.SMALL_SIZE, id="diagonal-960x540", marks=pytest.mark.slow),
    pytest.param("crossing", _clips.REFERENCE_SIZE, id="crossing-1280x720", marks=pytest.mark.slow),
    pytest.param("diagonal", _clips.REFERENCE_SIZE, id="diagonal-1280x720", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("scene,size", CASES)
def test_moving_object_tracks_are_rejected_and_the_rest_calibrate(scene, size, tmp_path):
    clip = _clips.moving_object_clip(tmp_path / "clip", scene=scene, image_size=size)
    assert clip.stats.object_observation_fraction >= 0.35, clip.stats.summary()
    out = tmp_path / "result.json"
    rc = main(["estimate", clip.tracks, "--out", str(out)])
    res = json.loads(out.read_text())
    assert rc == 0 and res["status"] == "successful", res.get("message")
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    truth = clip.truth.intrinsics
    assert np.all(np.abs(k[:2] - truth[:2]) / truth[:2] < 0.003), k
    assert np.all(np.abs(k[2:] - truth[2:]) < 3.0), k
    # Track columns are 1-based in RESULT.json; object_tracks is per file column.
    rejected = np.zeros(clip.stats.n_tracks, bool)
    rejected[np.asarray(res["rejected_tracks"], int) - 1] = True
    used = np.asarray(res["track_columns"], int) - 1
    on_object = clip.stats.object_tracks[used]
    assert np.all(rejected[used][on_object]), "an object track was kept"
    assert rejected[used][~on_object].mean() < 0.05, "static tracks rejected"
    assert abs(res["time_offset"] - _clips.CLOCK_OFFSET) < 2e-3
    assert np.max(np.abs(np.asarray(res["gyro_bias"]) - np.asarray(clip.truth.gyro_bias))) < 1e-3
