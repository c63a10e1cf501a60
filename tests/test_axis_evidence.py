"""Which gyro axis turns which camera axis, from the image motion alone
(:func:`camobs_jax._sync.axis_evidence`), and what ``--imu-rotation auto`` does with
it: a mapping the motion contradicts is ruled out before the quick fits rank the rest,
and a mounting the motion turns about one axis only is not refined."""

import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax._diagnose import search_axes
from camobs_jax._imu import from_axis_string, signed_permutations
from camobs_jax._sync import axis_evidence, flow_rotations

from .test_trust import ROLLING, recording, regyro

K = np.array([710.0, 700.0, 390.0, 290.0])


def test_flow_rotations_are_the_gyro_increments():
    """On noise-free tracks of a 3-axis motion, the rotation each frame interval shows
    is the gyro's increment, to the small-rotation error (rates ≤ 0.2 rad/s, 30 ms).
    (With σ = 0.3 px on 8 tracks the roll of this motion, 2 mrad a frame, is lost in
    the noise: that is why the regression below weighs evidence by t statistics.)"""
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), ROLLING, jnp.zeros((8, 3)))
    pts, ok = cj.random_scene(jax.random.PRNGKey(2), sc, 8)
    truth = cj.simulate_truth(cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), ROLLING, pts))
    rec = cj.measure(truth, jax.random.PRNGKey(0), pixel_noise=cj.NoNoise(), has_omega_z=True)
    flow = flow_rotations(rec, K)
    om, ts = np.asarray(rec.omega), np.asarray(rec.ts)
    gyro = 0.5 * (om[1:] + om[:-1]) * np.diff(ts)[:, None]
    err = np.sqrt(np.mean((flow - gyro) ** 2, axis=0)) / np.std(gyro, axis=0)
    assert np.all(err < 0.02), err


def test_the_true_mapping_scores_best_of_all_48():
    """A GoPro-like IMU frame (zxY) on a motion that turns about every axis: the true
    signed permutation has the highest image-motion score of the 48, every camera
    axis is identified, and the wrong ones are ruled out before any fit."""
    base = recording(ROLLING, z=True, seed=2)
    r_ci = from_axis_string("zxY")
    rec = regyro(base, base.omega @ r_ci)
    ev = axis_evidence(rec)
    scores = [ev.score(r) for r in signed_permutations()]
    best = signed_permutations()[int(np.argmax(scores))]
    np.testing.assert_array_equal(best, r_ci)
    s = search_axes(rec)
    np.testing.assert_array_equal(s.best, r_ci)
    assert s.identified_axes() == [0, 1, 2]
    assert int(np.sum(~s.flow_kept)) >= 40


def test_a_pan_only_motion_names_the_pan_axis_only():
    """A 3-axis gyro on a motion about camera y alone (the GoPro clip's pan): the pan
    axis is identified, the others are not, the mounting is not refined (it would
    drift about the axes the motion does not turn about) and the result says so."""
    pan = cj.MultisineAngularVelocity(jnp.array([[0.0, 0.0], [0.25, 0.1], [0.0, 0.0]]),
                                      jnp.array([[1.0, 1.0], [1.1, 2.3], [1.0, 1.0]]),
                                      jnp.zeros((3, 2)))
    base = recording(pan, z=True, seed=3, n=12)
    r_ci = from_axis_string("zxY")
    rec = regyro(base, base.omega @ r_ci)
    s = search_axes(rec)
    assert s.identified_axes() == [1]
    np.testing.assert_array_equal(s.best[1], r_ci[1])
    est = cj.estimate(rec, imu_rotation="auto")
    assert "imu_rotation_std" not in est.details           # not refined
    assert est.details["imu_rotation_search"]["identified_camera_axes"] == ["y"]
    assert "The image motion identifies camera y = -imu x" in est.explanation, est.explanation
    assert not est.successful                              # fy is not identified by a pan


def test_no_motion_rules_nothing_out():
    """Without rotation the regression has no evidence: every mapping is kept."""
    still = cj.MultisineAngularVelocity(jnp.zeros((3, 2)), jnp.ones((3, 2)), jnp.zeros((3, 2)))
    rec = recording(still, z=True, seed=4)
    ev = axis_evidence(rec)
    assert np.all(ev.t == 0.0)


def test_a_gopro_like_gcsv_in_deg_per_s_is_recovered(tmp_path):
    """A simulated 3-axis recording whose gyro is written as a .gcsv in the IMU frame
    of a GoPro (zxY) and in deg/s (integer milli-degrees per second), with the tracks
    marked as telemetry: `estimate` reads it in rad/s, searches the axes by default
    and recovers the mounting and the intrinsics within 3 std."""
    import json

    from camobs_jax._telemetry import read_motion, write_gcsv
    from camobs_jax.cli import main

    base = recording(ROLLING, z=True, seed=2)
    gt = np.arange(-0.2, float(base.ts[-1]) + 0.2, 1 / 200)
    r_ci = from_axis_string("zxY")
    om_imu = np.asarray(jax.vmap(ROLLING)(jnp.asarray(gt))) @ r_ci        # rows: ω_imu = R_ciᵀ ω_camera
    write_gcsv(tmp_path / "gyro.gcsv", gt, om_imu, gscale=np.pi / 180 * 1e-3, note="deg/s, GoPro axes")
    log = read_motion(tmp_path / "gyro.gcsv")
    assert np.max(np.abs(log.omega - om_imu)) < 1e-5
    rec = cj.Recording(base.ts, base.pixels, base.omega @ r_ci, base.mask, image_size=base.image_size,
                       has_omega_z=True, gyro_t=jnp.asarray(log.t), gyro=jnp.asarray(log.omega))
    cj.save_tracks(tmp_path / "t.npz", rec, meta={"gyro_source": "telemetry"})
    rc = main(["estimate", str(tmp_path / "t.npz"), "--out", str(tmp_path / "r.json")])
    res = json.loads((tmp_path / "r.json").read_text())
    assert rc == 0 and res["status"] == "successful", res.get("message")
    r = np.asarray(res["imu_rotation"])
    assert np.degrees(np.arccos(np.clip((np.trace(r @ r_ci.T) - 1) / 2, -1, 1))) < 0.5
    for i, name in enumerate(("fx", "fy", "u0", "v0")):
        assert abs(res[name] - K[i]) < 3 * res[f"{name}_std"], (name, res[name], res[f"{name}_std"])
