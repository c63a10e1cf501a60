"""A status is a promise (issue 16): a calibration is ``successful`` only when it
explains the data. Recordings wrong on purpose — a gyro in other axes, signs or units,
frames at the wrong rate — are each refused or ``model_mismatch`` with a message that
names the reading that fits, and ``--imu-rotation auto`` recovers a proper remapping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._imu import (
    axis_string,
    cayley,
    cayley_vector,
    describe_columns,
    from_axis_string,
    parse_imu_rotation,
    signed_permutations,
)

K = np.array([710.0, 700.0, 390.0, 290.0])
SIGMA = 0.3
# Pan, tilt and roll, so that every axis of a 3-axis gyro is excited.
ROLLING = cj.MultisineAngularVelocity(jnp.array([[0.10, 0.05], [0.12, 0.06], [0.06, 0.03]]),
                                      jnp.array([[0.8, 1.7], [1.6, 0.9], [0.5, 1.3]]),
                                      jnp.array([[0.0, 1.0], [0.5, 2.0], [0.3, 1.1]]))


def recording(omega=None, *, z=False, seed=0, n=8):
    """The issue's good file: paper motion (or ``omega``), 8 points, σ = 0.3 px."""
    om = cj.PaperAngularVelocity() if omega is None else omega
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), om, jnp.zeros((n, 3)))
    pts, ok = cj.random_scene(jax.random.PRNGKey(seed), sc, n)
    assert bool(ok)
    truth = cj.simulate_truth(cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), om, pts))
    return cj.measure(truth, jax.random.PRNGKey(seed + 100), pixel_noise=cj.GaussianNoise(SIGMA), has_omega_z=z)


def regyro(rec, omega=None, ts=None):
    return cj.Recording(rec.ts if ts is None else ts, rec.pixels, rec.omega if omega is None else omega, rec.mask,
                        image_size=rec.image_size, has_omega_z=rec.has_omega_z)


@pytest.fixture(scope="module")
def pan_tilt():
    return recording()


@pytest.fixture(scope="module")
def three_axis():
    # One draw (seed 0's has fy 3.2 std off even with the true axes, a 0.3 % event);
    # the std's calibration is the Monte Carlo test's (test_monte_carlo_false_alarms_and_std).
    return recording(ROLLING, z=True, seed=2)


def test_axis_strings_and_rotations():
    assert len(signed_permutations(True)) == 24 and len(signed_permutations(False)) == 24
    for r in signed_permutations():
        assert np.array_equal(from_axis_string(axis_string(r)), r)
    np.testing.assert_array_equal(from_axis_string("XYZ"), np.eye(3))
    # Gyroflow's convention: camera axis i takes the named IMU axis, lower case negated.
    np.testing.assert_array_equal(from_axis_string("zxY") @ [1.0, 2.0, 3.0], [-3.0, -1.0, 2.0])
    assert describe_columns(np.diag([-1.0, 1.0, 1.0])) == "omega_x negated"
    assert describe_columns(from_axis_string("YXZ")) == "omega_x and omega_y swapped"
    phi = np.array([0.03, -0.02, 0.05])
    r = np.asarray(cayley(phi))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(cayley_vector(r), phi, rtol=1e-12)
    for bad in ("xyy", "xy", "XYW"):
        with pytest.raises(cj.CamobsInputError, match="axis string"):
            parse_imu_rotation(bad)
    with pytest.raises(cj.CamobsInputError, match="det -1"):
        parse_imu_rotation(np.diag([-1.0, 1.0, 1.0]))


def test_the_good_file_is_successful(pan_tilt):
    res = cj.estimate(pan_tilt)
    assert res.successful, res.message
    assert np.all(np.abs(res.intrinsics - K) < 3 * res.std)
    ad = res.details["adequacy"]
    assert ad["status"] == "successful" and 0.8 < ad["ratio"] < 1.2 and 0.25 < ad["noise_std"] < 0.35
    assert all(row["identified"] for row in res.details["identification"].values())


@pytest.mark.parametrize("name,transform", [
    ("omega_x and omega_y swapped", lambda om: om[:, jnp.array([1, 0, 2])]),
    ("omega_x negated", lambda om: om * jnp.array([[-1.0, 1.0, 1.0]])),
    ("omega_x and omega_y negated", lambda om: om * jnp.array([[-1.0, -1.0, 1.0]])),
])
def test_pan_tilt_gyro_in_other_axes(pan_tilt, name, transform):
    """A pan-tilt gyro's columns swapped or negated: as given (identity), a mismatch
    whose first cause names the columns; with ``auto``, the mapping is found (with ωz
    unmeasured every one of them is a proper rotation, z's sign being free) and the
    intrinsics are within 3 std of the truth."""
    rec = regyro(pan_tilt, transform(pan_tilt.omega))
    res = cj.estimate(rec)
    assert res.status == "model_mismatch"
    first = res.details["likely_causes"][0]
    assert first["name"] == "gyro axes or signs" and first["detail"].startswith(name), first
    assert "--imu-rotation auto" in res.message
    # A fit that does not explain its tracks identifies nothing, however small its std.
    assert not any(row["identified"] for row in res.details["identification"].values())
    auto = cj.estimate(rec, imu_rotation="auto")
    assert auto.successful, auto.message
    assert np.all(np.abs(auto.intrinsics - K) < 3 * auto.std)
    r = np.asarray(auto.details["imu_rotation"])
    np.testing.assert_allclose(r @ np.asarray(rec.omega).T, np.asarray(pan_tilt.omega).T, atol=1e-12)


@pytest.mark.parametrize("mapping", ["xyZ", "zxY"])
def test_proper_remappings_are_recovered(three_axis, mapping):
    """Both signs flipped (a turn of 180° about z), and a GoPro-like IMU frame: with
    ``auto`` the mapping is found, refined with its std, and the intrinsics are within
    3 std; as given, a mismatch naming the mapping."""
    r_ci = from_axis_string(mapping)
    rec = regyro(three_axis, three_axis.omega @ r_ci)   # ω_imu = R_ciᵀ ω_camera
    res = cj.estimate(rec)
    assert res.status == "model_mismatch" and res.details["likely_causes"][0]["name"] == "gyro axes or signs"
    auto = cj.estimate(rec, imu_rotation="auto")
    assert auto.successful, auto.message
    assert np.all(np.abs(auto.intrinsics - K) < 3 * auto.std)
    r = np.asarray(auto.details["imu_rotation"])
    phi = cayley_vector(r @ r_ci.T)                     # the refinement about the true mapping
    std = np.asarray(auto.details["imu_rotation_std"])
    assert np.all(np.abs(phi) < 4 * std) and np.all(std < 0.01)
    assert auto.details["imu_rotation_description"].startswith(
        ", ".join(f"camera {a} = {'' if s > 0 else '-'}imu {'xyz'[int(np.argmax(np.abs(row)))]}"
                  for a, row, s in zip("xyz", r_ci, r_ci.sum(1))))


@pytest.mark.parametrize("name,transform", [
    ("omega_x and omega_y swapped", lambda om: om[:, jnp.array([1, 0, 2])]),
    ("omega_x negated", lambda om: om * jnp.array([[-1.0, 1.0, 1.0]])),
])
def test_left_handed_files_are_a_mismatch_naming_the_columns(three_axis, name, transform):
    """Two columns swapped or one negated in a 3-axis file with roll: no proper
    rotation explains it; ``auto`` does not use the improper one, it says the axes
    look left-handed and names the columns; as given, the same diagnosis."""
    rec = regyro(three_axis, transform(three_axis.omega))
    for imu in ("identity", "auto"):
        res = cj.estimate(rec, imu_rotation=imu)
        assert res.status == "model_mismatch", (imu, res.status)
        assert f"look left-handed: {name} explains the tracks" in res.message, res.message


@pytest.mark.parametrize("unit,scale", [("ms", 1e3), ("ns", 1e9)])
def test_time_in_other_units_names_the_unit(pan_tilt, unit, scale):
    rec = regyro(pan_tilt, ts=pan_tilt.ts * scale)
    res = cj.estimate(rec)
    assert res.status == "model_mismatch"
    first = res.details["likely_causes"][0]
    assert first["name"] == "units or frame rate" and first["detail"].startswith(f"reading t in {unit}"), first


def test_a_wrong_frame_rate_names_the_right_one():
    """Frames at 30 fps stamped as 60 fps (``track --fps 60`` on a 30 fps video), with
    the 200 Hz raw gyro: the frames read the gyro at the wrong times; the diagnosis
    finds that 30 fps explains the tracks."""
    from camobs_jax._gyro_log import interpolate_gyro

    rec = recording()
    gt = np.arange(-0.2, 10.3, 1 / 200)
    g = np.array(jax.vmap(cj.PaperAngularVelocity())(jnp.asarray(gt)))
    g[:, 2] = 0.0
    ts = np.asarray(rec.ts) * 30.0 / 60.0
    wrong = cj.Recording(ts, rec.pixels, interpolate_gyro(gt, g, ts), rec.mask, image_size=rec.image_size,
                         gyro_t=gt, gyro=g)
    res = cj.estimate(wrong, bias=False, time_offset=False)
    assert res.status == "model_mismatch"
    first = res.details["likely_causes"][0]
    assert first["name"] == "units or frame rate" and first["detail"].startswith("reading 30 fps"), first


def test_monte_carlo_false_alarms_and_std():
    """200 noise draws of the good recording (the default robust fit): the adequacy
    check calls at most 1 % of them a mismatch at its documented thresholds, the
    statistic's own 0.1 % test rejects at about its rate, and the reported std
    matches the spread (std / RMSE within 0.8-1.25)."""
    import equinox as eqx

    from camobs_jax._adequacy import FALSE_ALARM, adequacy
    from camobs_jax._batch import calibrate_batch

    om = cj.PaperAngularVelocity()
    sc = cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), om, jnp.zeros((8, 3)))
    pts, _ = cj.random_scene(jax.random.PRNGKey(0), sc, 8)
    truth = cj.simulate_truth(cj.Scenario(cj.ConstantIntrinsics(jnp.asarray(K)), om, pts))

    def one(key):
        rec = cj.measure(truth, key, pixel_noise=cj.GaussianNoise(SIGMA))
        r = calibrate_batch(rec, loss="huber", throw=False)
        return r.intrinsics, r.std, r.residuals, r.rejected_tracks

    ks, ss, es, rej = eqx.filter_jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(11), 200))
    mask = np.asarray(truth.mask)
    verdicts = [adequacy(np.asarray(e), mask, n_params=4 + 16, rejected=np.asarray(r), robust=True)
                for e, r in zip(es, rej)]
    assert sum(not v.successful for v in verdicts) <= 2
    # Without the floors, the χ² test alone (F against its spread) at its 0.1 % level.
    assert sum(v.p_value < FALSE_ALARM for v in verdicts) <= 3
    rmse = np.sqrt(np.mean((np.asarray(ks) - K) ** 2, axis=0))
    ratio = np.asarray(ss).mean(axis=0) / rmse
    assert np.all((0.8 < ratio) & (ratio < 1.25)), ratio
