"""Two guards for clips the paper's model does not cover: tracks cut into pieces with
bearings of their own (a camera that also moves slowly), and a fitted rolling-shutter
readout that no sensor can have."""

import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._errors import CamobsInputError
from camobs_jax._estimate import readout_problem
from camobs_jax._recording import split_tracks


def _rec(n_frames=90, n=5, fps=30.0):
    ts = np.arange(n_frames) / fps
    rng = np.random.default_rng(0)
    px = 50 + np.array([700.0, 350.0]) * rng.random((n_frames, n, 2))
    px[:20, 3] = np.nan              # a track that starts late
    px[50:, 4] = np.nan              # and one that ends early
    omega = 0.1 * np.stack([np.sin(ts), np.cos(ts)], axis=1)
    return cj.recording_from_arrays(ts, omega, px, (854, 480))


def test_pieces_hold_the_same_observations_within_their_duration():
    rec = _rec()
    sp = split_tracks(rec, 1.0)
    ts, m0, m1 = np.asarray(rec.ts), np.asarray(rec.mask), np.asarray(sp.mask)
    ids = np.asarray(sp.track_ids)
    # Every observation is in exactly one piece of its own track (pieces of >= 3 frames).
    for j in range(rec.n_points):
        cols = np.nonzero(ids == np.asarray(rec.track_ids)[j])[0]
        np.testing.assert_array_equal(m1[:, cols].sum(axis=1), m0[:, j].astype(int))
        for c in cols:
            seen = np.nonzero(m1[:, c])[0]
            assert ts[seen[-1]] - ts[seen[0]] < 1.0
            np.testing.assert_array_equal(np.asarray(sp.pixels)[seen, c], np.asarray(rec.pixels)[seen, j])
    # 90 frames at 30 fps = 3 s: three pieces for whole tracks, fewer for the short ones.
    assert [int(np.sum(ids == i)) for i in np.asarray(rec.track_ids)] == [3, 3, 3, 3, 2]


def test_bad_durations_are_refused():
    rec = _rec()
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(CamobsInputError, match="max_track_duration"):
            split_tracks(rec, bad)
    with pytest.raises(CamobsInputError, match="no track has 3 frames"):
        split_tracks(rec, 0.05)
    with pytest.raises(CamobsInputError, match="method='batch' only"):
        cj.estimate(rec, "linear", max_track_duration=1.0)


def test_a_readout_longer_than_the_frame_interval_is_named():
    ts = np.arange(10) / 29.97
    assert readout_problem({"readout": 0.020, "readout_std": 0.001}, ts) == ""
    assert readout_problem({"readout": 0.0335, "readout_std": 0.001}, ts) == ""     # within 3 std of 33.4 ms
    msg = readout_problem({"readout": 0.277, "readout_std": 0.0007}, ts)
    assert "readout = 277 ± 0.7 ms is outside 0 to the frame interval (33.4 ms)" in msg
    assert "outside" in readout_problem({"readout": -0.01, "readout_std": 0.001}, ts)
    assert readout_problem({}, ts) == ""
