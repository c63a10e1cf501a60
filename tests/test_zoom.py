"""Zoom (issue 18, item 5): a simulated zoom from the config, and the batch fit of a
piecewise-constant fx(t), fy(t) by calibrate_batch on each constant segment."""

import copy

import equinox as eqx
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._run import build_intrinsics_schedule, build_recording, build_scenario, config_keys

# The must-show: fx from 700 to 900 px in a 4 s recording (a 0.4 s smootherstep from
# 2.0 s), 8 points, sigma = 0.3 px, the paper's motion (eq 27).
RAMP = (2.0, 2.4)
CONFIG = {
    "camera": {"fx": 700.0, "fy": 700.0, "u0": 390.0, "v0": 290.0,
               "zoom": {"times": [RAMP[0]], "fx": [900.0], "transition": RAMP[1] - RAMP[0]}},
    "motion": {"duration": 4.0},
    "scene": {"n_points": 8, "seed": 1},
    "noise": {"kind": "gaussian", "std": 0.3, "seed": 2},
}
TOL = 0.005   # relative, the 0.5 %


def simulate(doc):
    cfg = cj.parse_config(doc)
    truth, rec, ok = build_recording(cfg, *config_keys(cfg))
    assert bool(ok), "the random scene left the image"
    return truth, rec


@pytest.fixture(scope="module")
def zoom():
    return simulate(CONFIG)


@pytest.fixture(scope="module")
def detected(zoom):
    return cj.calibrate_zoom(zoom[1])


def outside(ts, intervals):
    keep = np.ones(ts.shape, bool)
    for a, b in intervals:
        keep &= ~((ts > a) & (ts < b))
    return keep


def test_zoom_schedule_steps_fx_and_fy_together():
    k0 = np.array([700.0, 690.0, 390.0, 290.0])
    z = cj.ZoomIntrinsics(k0, [1.0, 3.0], [900.0, 800.0], 0.5)
    at = {t: np.asarray(z(t)) for t in (0.0, 1.0, 1.25, 1.5, 2.0, 3.0, 3.5, 5.0)}
    np.testing.assert_allclose(at[0.0], k0)
    np.testing.assert_allclose(at[1.0], k0)   # a transition starts at its time
    np.testing.assert_allclose(at[1.25][0], 800.0)   # smootherstep(1/2) = 1/2
    np.testing.assert_allclose(at[2.0][0], 900.0)
    np.testing.assert_allclose(at[3.5][0], 800.0)
    for k in at.values():   # fy keeps its ratio to fx; the principal point stays
        np.testing.assert_allclose(k[1] / k[0], 690.0 / 700.0, rtol=1e-12)
        np.testing.assert_allclose(k[2:], k0[2:])
    # Smooth: the rate is 0 at both ends of a transition (C1), by central differences.
    h = 1e-6
    for t in (1.0, 1.5):
        rate = (float(z(t + h)[0]) - float(z(t - h)[0])) / (2 * h)
        assert abs(rate) < 1e-3, rate


def test_config_zoom_is_the_schedule():
    cfg = cj.parse_config(CONFIG)
    sched = build_intrinsics_schedule(cfg)
    assert isinstance(sched, cj.ZoomIntrinsics)
    np.testing.assert_allclose(np.asarray(sched(RAMP[1]))[:2], [900.0, 900.0])
    np.testing.assert_allclose(np.asarray(sched(RAMP[0]))[:2], [700.0, 700.0])


@pytest.mark.parametrize("change, message", [
    (lambda z: z.update(fx=[900.0, 800.0]), "one focal length per time"),
    (lambda z: z.update(times=[2.0, 2.1], fx=[900.0, 800.0]), "must not overlap"),
    (lambda z: z.update(times=[3.8]), "ends after the recording"),
    (lambda z: z.update(times=[-1.0]), "must be >= 0"),
    (lambda z: z.update(fx=[-5.0]), "must be > 0"),
    (lambda z: z.update(transition=0.0), "transition"),
    (lambda z: z.update(times=[], fx=[]), "at least one transition"),
    (lambda z: z.update(speed=1.0), "unknown key"),
])
def test_config_zoom_bad_values(change, message):
    doc = copy.deepcopy(CONFIG)
    change(doc["camera"]["zoom"])
    with pytest.raises(cj.CamobsInputError, match=message):
        cj.parse_config(doc)


def test_config_zoom_and_ramp_exclusive():
    doc = copy.deepcopy(CONFIG)
    doc["camera"]["ramp"] = {"rate": 1.0}
    with pytest.raises(cj.CamobsInputError, match="not both"):
        cj.parse_config(doc)


def test_simulated_zoom_moves_the_pixels(zoom):
    truth, _ = zoom
    fx = np.asarray(truth.intrinsics[:, 0])
    ts = np.asarray(truth.ts)
    np.testing.assert_allclose(fx[ts <= RAMP[0]], 700.0)
    np.testing.assert_allclose(fx[ts >= RAMP[1]], 900.0)
    # The zoom spreads the image about the principal point by 900/700 at fixed bearings:
    # the simulated pixels follow A(t), not A(0).
    cfg = cj.parse_config(CONFIG)
    sc, _ = build_scenario(cfg, config_keys(cfg)[0])
    const = cj.simulate_truth(eqx.tree_at(lambda s: s.intrinsics, sc, cj.ConstantIntrinsics(cfg.camera.intrinsics())))
    late = ts >= RAMP[1]
    c = np.array([390.0, 290.0])
    ratio = (np.asarray(truth.pixels)[late] - c) / (np.asarray(const.pixels)[late] - c)
    np.testing.assert_allclose(ratio, 900.0 / 700.0, rtol=1e-9)


def test_must_show_detected_zoom_within_half_a_percent(zoom, detected):
    """The must-show, nothing given: fx(t) within 0.5 % at every frame outside the
    detected transitions, the transition found where it is, and no wider than a
    window and the ramp."""
    truth, _ = zoom
    z = detected
    assert z.successful, z.reasons
    assert len(z.transitions) == 1
    a, b = z.transitions[0]
    assert a <= RAMP[0] + 1e-9 and b >= RAMP[1] - 1e-9, z.transitions   # it holds the ramp
    assert b - a <= 1.0 + (RAMP[1] - RAMP[0]), z.transitions
    assert RAMP[0] <= z.transition_times[0] <= RAMP[1] + 0.5
    k = np.asarray(truth.intrinsics)
    out = ~z.in_transition
    np.testing.assert_array_equal(out, outside(z.ts, z.transitions))
    for i in (0, 1):   # fx, and fy with it
        err = np.abs(z.intrinsics[out, i] - k[out, i]) / k[out, i]
        assert err.max() < TOL, (i, err.max())
    # The std is honest: each segment's error is within 4 std.
    for s in z.segments:
        frames = (z.ts >= s.start) & (z.ts <= s.stop)
        assert np.all(np.abs(s.intrinsics - k[frames][0]) < 4 * s.std), (s.intrinsics, k[frames][0], s.std)
    assert [s.after_transition for s in z.segments] == [False, True]
    assert [s.before_transition for s in z.segments] == [True, False]
    # The windows across the ramp are the ones reported as holding it.
    for w in z.windows:
        assert w.transition == (w.stop > RAMP[0] + 1e-9 and w.start < RAMP[1] - 1e-9), w


def test_must_show_given_breakpoint_within_half_a_percent(zoom):
    truth, rec = zoom
    half = (RAMP[1] - RAMP[0]) / 2
    z = cj.calibrate_zoom(rec, breakpoints=[RAMP[0] + half], guard=half)
    assert z.successful, z.reasons
    np.testing.assert_allclose(z.transitions, [RAMP])
    out = outside(z.ts, [RAMP])
    np.testing.assert_array_equal(~z.in_transition, out)
    k = np.asarray(truth.intrinsics)
    err = np.abs(z.fx[out] - k[out, 0]) / k[out, 0]
    assert err.max() < TOL, err.max()
    # u0, v0 (fixed by the zoom) with their std, from each segment.
    for s in z.segments:
        assert np.all(np.abs(s.intrinsics[2:] - [390.0, 290.0]) < 4 * s.std[2:])
    # Across the transition the estimate is interpolated between the segments.
    lo, hi = z.segments[0].intrinsics[0], z.segments[1].intrinsics[0]
    assert np.all((z.fx[~out] > lo) & (z.fx[~out] < hi)) and np.all(np.diff(z.fx[~out]) > 0)


def test_zoom_as_one_segment_is_not_successful(zoom):
    """Wrong on purpose: the zoom fitted with constant intrinsics throughout."""
    _, rec = zoom
    z = cj.calibrate_zoom(rec, breakpoints=[])
    assert len(z.segments) == 1 and len(z.transitions) == 0
    assert z.status == "model_mismatch", z.status
    assert not z.successful and "do not explain" in z.reasons[0]


def test_misplaced_breakpoint_is_not_successful(zoom):
    """Wrong on purpose: the breakpoint a second before the zoom leaves the ramp in a segment."""
    _, rec = zoom
    z = cj.calibrate_zoom(rec, breakpoints=[1.0], guard=0.2)
    assert [s.status for s in z.segments] == ["successful", "model_mismatch"]
    assert z.status == "model_mismatch"


def test_no_zoom_detects_no_transition():
    doc = copy.deepcopy(CONFIG)
    del doc["camera"]["zoom"]
    truth, rec = simulate(doc)
    z = cj.calibrate_zoom(rec)
    assert z.successful, z.reasons
    assert len(z.transitions) == 0 and len(z.segments) == 1 and not z.in_transition.any()
    np.testing.assert_allclose(z.fx, 700.0, rtol=TOL)


def test_gyro_in_wrong_units_is_not_successful(zoom):
    """Wrong on purpose: a gyro logged in deg/s (57x) explains no segment."""
    _, rec = zoom
    bad = cj.Recording(rec.ts, rec.pixels, np.degrees(np.asarray(rec.omega)), rec.mask, image_size=rec.image_size)
    z = cj.calibrate_zoom(bad, breakpoints=[2.2], guard=0.2)
    assert not z.successful
    assert all(s.status != "successful" for s in z.segments)


def test_unmodelled_gyro_bias_is_not_successful_and_modelled_is(zoom):
    """Wrong on purpose: a gyro bias of (10, -8) mrad/s leaves a misfit in every segment,
    unless estimate_gyro_bias models it."""
    _, rec = zoom
    biased = cj.Recording(rec.ts, rec.pixels, np.asarray(rec.omega) + np.array([0.010, -0.008, 0.0]), rec.mask,
                          image_size=rec.image_size)
    plain = cj.calibrate_zoom(biased, breakpoints=[2.2], guard=0.2)
    assert plain.status == "model_mismatch" and all(s.status == "model_mismatch" for s in plain.segments)
    fitted = cj.calibrate_zoom(biased, breakpoints=[2.2], guard=0.2, estimate_gyro_bias=True)
    assert fitted.successful, fitted.reasons
    np.testing.assert_allclose(fitted.segments[1].batch.gyro_bias[:2], [0.010, -0.008], atol=5e-4)


@pytest.mark.parametrize("kwargs, message", [
    ({"breakpoints": [5.0]}, "outside the recording"),
    ({"breakpoints": [0.0]}, "outside the recording"),
    ({"breakpoints": [2.5, 1.5]}, "strictly increasing"),
    ({"breakpoints": [1.5, 1.5]}, "strictly increasing"),
    ({"breakpoints": [1.5, 1.7], "guard": 0.05}, "segment 2 .* frames"),
    ({"breakpoints": [0.3], "guard": 0.1}, "segment 1 .* frames"),
    ({"breakpoints": [2.0], "guard": -0.1}, "guard"),
    ({"breakpoints": [float("nan")]}, "finite"),
    ({"window": 0.2}, "frames"),
    ({"window": 10.0}, "longer than the recording"),
    ({"window": 1.0, "stride": 2.0}, "stride"),
    ({"window": -1.0}, "window"),
    ({"change_z": 0.0}, "change_z"),
    ({"gyro_std": 0.01}, "passes only"),
])
def test_calibrate_zoom_bad_input(zoom, kwargs, message):
    with pytest.raises(cj.CamobsInputError, match=message):
        cj.calibrate_zoom(zoom[1], **kwargs)


@pytest.mark.slow   # a second recording shape (8 s, two steps): one more compilation
def test_two_steps_up_and_back():
    doc = copy.deepcopy(CONFIG)
    doc["motion"]["duration"] = 8.0
    doc["camera"]["zoom"] = {"times": [2.5, 5.5], "fx": [900.0, 800.0], "transition": 0.3}
    truth, rec = simulate(doc)
    z = cj.calibrate_zoom(rec)
    assert z.successful, z.reasons
    assert len(z.transitions) == 2
    k = np.asarray(truth.intrinsics)
    out = ~z.in_transition
    assert np.max(np.abs(z.fx[out] - k[out, 0]) / k[out, 0]) < TOL
    for (a, b), t0 in zip(z.transitions, (2.5, 5.5)):
        assert a <= t0 + 1e-9 and b >= t0 + 0.3 - 1e-9


def test_zoom_result_to_dict(detected):
    import json

    doc = json.loads(json.dumps(detected.to_dict()))
    assert doc["status"] == detected.status
    assert len(doc["segments"]) == len(detected.segments)
    assert np.allclose(doc["intrinsics"], detected.intrinsics)



def test_cli_zoom(zoom, tmp_path, capsys):
    import json

    from camobs_jax._tracks import save_tracks
    from camobs_jax.cli import main

    tracks, out = str(tmp_path / "T.npz"), str(tmp_path / "Z.json")

    def read():
        with open(out) as fh:
            return json.load(fh)

    save_tracks(tracks, zoom[1])
    assert main(["zoom", tracks, "--out", out]) == 0
    doc = read()
    assert doc["status"] == "successful" and len(doc["transitions"]) == 1
    a, b = doc["transitions"][0]
    assert a <= RAMP[0] + 1e-9 and b >= RAMP[1] - 1e-9
    assert abs(doc["segments"][1]["intrinsics"][0] - 900.0) < TOL * 900.0
    # One constant segment: written, and exit 1 (ran, not to be trusted).
    assert main(["zoom", tracks, "--breakpoints", "", "--out", out]) == 1
    assert read()["status"] == "model_mismatch"
    # Bad input: exit 2 with one line naming the problem.
    assert main(["zoom", tracks, "--breakpoints", "2.2,1", "--out", out]) == 2
    assert "strictly increasing" in capsys.readouterr().err
