"""Export (issue 18, item 3): each format written from a RESULT.json and read back by its
reader's own rules or library (cv2.FileStorage for OpenCV, Gyroflow's loader rules
for its profile, PyYAML for ROS and Kalibr, as Kalibr itself reads), numbers compared
to 1e-12; Gyroflow and OpenCV files read as `estimate --prior`; bad input refused with
a message that names the problem."""

import json
import pathlib
import re

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import camobs_jax as cj
from camobs_jax._errors import CamobsInputError
from camobs_jax._export import (
    FORMATS,
    export_calibration,
    export_text,
    prior_start,
    read_prior,
)
from camobs_jax._motion import ConstantIntrinsics
from camobs_jax._recording import recording_from_arrays
from camobs_jax._simulate import Scenario
from camobs_jax._tracks import save_tracks
from camobs_jax.cli import main

from .helpers import PAPER_K, PAPER_POINTS

PROFILES = pathlib.Path(__file__).parent / "data" / "gyroflow-lens-profiles"
HERO5_LINEAR = PROFILES / "GoPro_HERO5_Black_Linear_NO-EIS_16by9.json"
RTOL = 1e-12
# Numbers with many digits, and ones whose repr has no '.' (1e-05), which YAML 1.1 would read as text.
K = [1234.5678901234567, 1229.1111111111111, 640.3333333333334, 358.7142857142857]
COEF = {"none": [], "kb4": [0.33484852084921646, 0.1280400118580505, 1e-05, -0.02241312089222648],
        "radtan": [-0.2812345678901234, 0.07111111111111111, 1e-05, -3.3e-06, 0.0]}
R_CI = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]   # camera x = -imu y, camera y = imu x


def result(model="kb4", *, readout=0.0213, offset=0.0331, rotation=R_CI, status="successful", **extra):
    """A RESULT.json as `estimate` writes it, by hand."""
    out = {"method": "batch", "fx": K[0], "fy": K[1], "u0": K[2], "v0": K[3], "fx_std": 1.25, "fy_std": 1.5,
           "u0_std": 2.5, "v0_std": 3.0, "status": status, "message": None, "residual_rms": 0.3141592653589793,
           "residual_units": "px (reprojection)", "n_frames": 301, "n_points": 80, "image_size": [1280, 720]}
    if model != "none":
        n = len(COEF[model])
        out["distortion"] = {"model": model, "names": ["k1", "k2", "k3", "k4"] if model == "kb4"
                             else ["k1", "k2", "p1", "p2", "k3"], "coefficients": COEF[model],
                             "std": [0.001 * (i + 1) for i in range(n)]}
    if readout is not None:
        out.update(readout=readout, readout_std=0.0004, readout_direction="top to bottom")
    if offset is not None:
        out.update(time_offset=offset, time_offset_std=0.0002)
    if rotation is not None:
        out["imu_rotation"] = rotation
    out.update(extra)
    return out


def write(tmp_path, res, fmt, name=None):
    path = tmp_path / (name or f"calib.{'json' if fmt == 'gyroflow' else 'yaml'}")
    export_calibration(res, fmt, path)
    return path


def camera_matrix(k=K):
    return np.array([[k[0], 0, k[2]], [0, k[1], k[3]], [0, 0, 1.0]])


# --- OpenCV ---------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["none", "kb4", "radtan"])
def test_opencv_yaml_reads_back_in_cv2_filestorage(tmp_path, model):
    path = write(tmp_path, result(model), "opencv")
    text = path.read_text()
    assert text.startswith("%YAML:1.0\n") and "!!opencv-matrix" in text
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), camera_matrix(), rtol=RTOL, atol=0)
    d = fs.getNode("distortion_coefficients").mat().reshape(-1)
    # A pinhole is the standard model with zero coefficients, not the fisheye with zeros.
    np.testing.assert_allclose(d, COEF[model] if model != "none" else np.zeros(5), rtol=RTOL, atol=0)
    assert d.size == (4 if model == "kb4" else 5)
    assert fs.getNode("fisheye_model").real() == (1 if model == "kb4" else 0)
    assert (fs.getNode("image_width").real(), fs.getNode("image_height").real()) == (1280, 720)
    assert fs.getNode("avg_reprojection_error").real() == pytest.approx(0.3141592653589793, rel=RTOL)
    assert fs.getNode("nr_of_frames").real() == 301
    fs.release()
    # The file works as OpenCV's own input: cv2 projects with it as we do.
    if model == "kb4":
        prior = read_prior(path)
        assert prior.model == "kb4" and prior.format == "opencv"
        np.testing.assert_allclose(prior.coefficients, COEF["kb4"], rtol=RTOL)


def test_opencv_projection_with_the_exported_file_matches_the_toolkit(tmp_path):
    """cv2 (fisheye and standard) projects rays through the exported file as the
    toolkit's camera models do: the coefficients mean the same thing on both sides."""
    from camobs_jax._camera import camera_model

    rays = np.array([[0.1, -0.05, 1.0], [-0.4, 0.3, 1.0], [0.6, 0.45, 1.0]])
    for model in ("kb4", "radtan"):
        fs = cv2.FileStorage(str(write(tmp_path, result(model), "opencv")), cv2.FILE_STORAGE_READ)
        k, d = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
        fs.release()
        if model == "kb4":
            ours_cv, _ = cv2.fisheye.projectPoints(rays[None], np.zeros(3), np.zeros(3), k, d)
        else:
            ours_cv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, d)
        ours = np.asarray(camera_model(model, jnp.asarray(K), jnp.asarray(COEF[model])).project(jnp.asarray(rays)))
        np.testing.assert_allclose(ours_cv.reshape(-1, 2), ours, atol=1e-9)


# --- Gyroflow --------------------------------------------------------------------------

# The typed fields of Gyroflow's LensProfile / LensParams (src/core/lens_profile.rs, serde with
# #[serde(default)]): a value of another type fails the whole profile's deserialisation.
_STR = ("name", "note", "calibrated_by", "camera_brand", "camera_model", "lens_model", "camera_setting",
        "identifier", "calibrator_version", "date")
_F64 = ("input_horizontal_stretch", "input_vertical_stretch", "fps")
_OPT_F64 = ("frame_readout_time", "gyro_lpf", "crop", "focal_length", "crop_factor")
_BOOL = ("official", "asymmetrical", "global_shutter", "use_opencv_fisheye", "use_opencv_standard")


def gyroflow_loader_problems(doc) -> list[str]:
    """What Gyroflow's loader would refuse in ``doc`` (empty when it loads): the checks
    of LensProfile::load_from_file (a non-empty calibrator_version and camera_matrix, a
    non-zero calib_dimension) and serde's types of each field it declares."""
    bad = []
    num = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
    usize = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0
    for key in _STR:
        if key in doc and not isinstance(doc[key], str):
            bad.append(f"{key} not a string")
    for key in _F64:
        if key in doc and not num(doc[key]):
            bad.append(f"{key} not a number")
    for key in _OPT_F64:
        if doc.get(key) is not None and not num(doc[key]):
            bad.append(f"{key} not a number or null")
    for key in _BOOL:
        if key in doc and not isinstance(doc[key], bool):
            bad.append(f"{key} not a bool")
    if "num_images" in doc and not usize(doc["num_images"]):
        bad.append("num_images not a whole number")
    for key in ("calib_dimension", "orig_dimension", "output_dimension"):
        dim = doc.get(key)
        if dim is not None and not (isinstance(dim, dict) and usize(dim.get("w")) and usize(dim.get("h"))):
            bad.append(f"{key} not {{w, h}} whole numbers")
    if doc.get("distortion_model") is not None and not isinstance(doc["distortion_model"], str):
        bad.append("distortion_model not a string or null")
    direction = doc.get("frame_readout_direction")
    if direction is not None and direction not in ("TopToBottom", "BottomToTop", "LeftToRight", "RightToLeft"):
        bad.append(f"frame_readout_direction {direction!r} is not a ReadoutDirection variant name")
    fp = doc.get("fisheye_params", {})
    cm = fp.get("camera_matrix", [])
    if not (isinstance(cm, list) and all(isinstance(r, list) and len(r) == 3 and all(map(num, r)) for r in cm)):
        bad.append("camera_matrix not rows of 3 numbers")
    if not all(map(num, fp.get("distortion_coeffs", []))) or ("RMS_error" in fp and not num(fp["RMS_error"])):
        bad.append("fisheye_params numbers")
    # LensProfile::load_from_file:
    if not doc.get("calibrator_version"):
        bad.append("empty calibrator_version")
    if not cm:
        bad.append("empty camera_matrix")
    dim = doc.get("calib_dimension") or {}
    if not (usize(dim.get("w")) and dim["w"] > 0 and usize(dim.get("h")) and dim["h"] > 0):
        bad.append("zero calib_dimension")
    return bad


@pytest.mark.parametrize("path", sorted(PROFILES.glob("*.json")), ids=lambda p: p.name[:24])
def test_the_loader_rules_accept_real_profiles(path):
    assert gyroflow_loader_problems(json.loads(path.read_text())) == []


def test_the_loader_rules_refuse_what_gyroflow_refuses():
    doc = json.loads(HERO5_LINEAR.read_text())
    for change, problem in ((dict(calibrator_version=""), "empty calibrator_version"),
                            (dict(calib_dimension={"w": 0, "h": 1520}), "zero calib_dimension"),
                            (dict(frame_readout_direction=0), "frame_readout_direction"),
                            (dict(fps=None), "fps not a number"),
                            (dict(fisheye_params={"camera_matrix": []}), "empty camera_matrix")):
        assert any(problem in p for p in gyroflow_loader_problems({**doc, **change})), change


@pytest.mark.parametrize("model", ["none", "kb4", "radtan"])
def test_gyroflow_profile_loads_and_reads_back(tmp_path, model):
    res = result(model, camera_brand="GoPro", camera_model="HERO5 Black", lens_mode="Wide")
    path = write(tmp_path, res, "gyroflow")
    doc = json.loads(path.read_text())
    assert gyroflow_loader_problems(doc) == []
    assert doc["calib_dimension"] == {"w": 1280, "h": 720}
    assert doc["distortion_model"] == {"kb4": "opencv_fisheye", "radtan": "opencv_standard",
                                       "none": "opencv_standard"}[model]
    np.testing.assert_allclose(doc["fisheye_params"]["camera_matrix"], camera_matrix(), rtol=RTOL, atol=0)
    np.testing.assert_allclose(doc["fisheye_params"]["distortion_coeffs"],
                               COEF[model] if model != "none" else np.zeros(5), rtol=RTOL, atol=0)
    assert doc["asymmetrical"] is True   # else Gyroflow moves the principal point to the centre
    assert doc["frame_readout_time"] == pytest.approx(21.3, rel=RTOL) and doc["frame_readout_direction"] == "TopToBottom"
    assert (doc["camera_brand"], doc["camera_model"], doc["lens_model"]) == ("GoPro", "HERO5 Black", "Wide")
    side = doc["camobs_jax"]
    assert side["intrinsics_std"] == {"fx": 1.25, "fy": 1.5, "u0": 2.5, "v0": 3.0}
    assert side["readout_std_s"] == 0.0004 and side["time_offset_s"] == 0.0331
    assert "fx 1.25 px" in doc["note"] and "readout 0.4 ms" in doc["note"]
    if model != "none":
        assert list(side["distortion_std"].values()) == res["distortion"]["std"]
    # Read back as a start: the same camera.
    prior = read_prior(path)
    assert prior.size == (1280, 720) and prior.model == model and prior.format == "gyroflow"
    assert prior.readout == pytest.approx(0.0213, rel=RTOL)   # frame_readout_time (ms) back in s
    np.testing.assert_allclose(prior.intrinsics, K, rtol=RTOL)
    np.testing.assert_allclose(prior.coefficients, COEF[model], rtol=RTOL)


def test_gyroflow_profile_without_readout_or_names(tmp_path):
    doc = json.loads(write(tmp_path, result("kb4", readout=None, offset=None, rotation=None), "gyroflow").read_text())
    assert gyroflow_loader_problems(doc) == []
    assert doc["frame_readout_time"] is None and "frame_readout_direction" not in doc
    assert doc["camera_brand"] == "" and doc["calibrator_version"].startswith("camobs-jax")


# --- ROS and Kalibr ---------------------------------------------------------------------


@pytest.mark.parametrize("model", ["none", "kb4", "radtan"])
def test_ros_camera_info_parses_into_its_keys(tmp_path, model):
    doc = yaml.safe_load(write(tmp_path, result(model, camera_brand="GoPro", camera_model="HERO5 Black"),
                               "ros").read_text())
    assert set(doc) == {"image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
                        "distortion_coefficients", "rectification_matrix", "projection_matrix"}
    assert (doc["image_width"], doc["image_height"], doc["camera_name"]) == (1280, 720, "GoPro_HERO5_Black")
    assert doc["distortion_model"] == ("equidistant" if model == "kb4" else "plumb_bob")
    km = doc["camera_matrix"]
    assert (km["rows"], km["cols"]) == (3, 3)
    np.testing.assert_allclose(np.reshape(km["data"], (3, 3)), camera_matrix(), rtol=RTOL, atol=0)
    d = doc["distortion_coefficients"]
    assert d["rows"] == 1 and d["cols"] == len(d["data"])
    np.testing.assert_allclose(d["data"], COEF[model] if model != "none" else np.zeros(5), rtol=RTOL, atol=0)
    np.testing.assert_array_equal(np.reshape(doc["rectification_matrix"]["data"], (3, 3)), np.eye(3))
    p = np.reshape(doc["projection_matrix"]["data"], (3, 4))
    np.testing.assert_allclose(p, np.hstack([camera_matrix(), np.zeros((3, 1))]), rtol=RTOL, atol=0)


@pytest.mark.parametrize("model", ["none", "kb4"])
def test_kalibr_camchain_parses_into_its_keys(tmp_path, model):
    res = result(model)
    cam = yaml.safe_load(write(tmp_path, res, "kalibr").read_text())["cam0"]
    assert cam["camera_model"] == "pinhole"
    np.testing.assert_allclose(cam["intrinsics"], K, rtol=RTOL, atol=0)
    assert cam["distortion_model"] == ("equidistant" if model == "kb4" else "radtan")
    np.testing.assert_allclose(cam["distortion_coeffs"], COEF["kb4"] if model == "kb4" else np.zeros(4),
                               rtol=RTOL, atol=0)
    assert cam["resolution"] == [1280, 720]
    t = np.asarray(cam["T_cam_imu"])
    np.testing.assert_array_equal(t[:3, :3], R_CI)
    np.testing.assert_array_equal(t[:3, 3], 0.0)
    np.testing.assert_array_equal(t[3], [0, 0, 0, 1])
    # T_cam_imu takes IMU coordinates to the camera's: the same R_ci that maps the gyro's rates.
    omega_imu = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(t[:3, :3] @ omega_imu, np.asarray(R_CI) @ omega_imu)
    # t_imu = t_cam + timeshift (Kalibr): a frame stamped t is exposed at t + offset on the gyro clock.
    assert cam["timeshift_cam_imu"] == pytest.approx(res["time_offset"], rel=RTOL)
    assert cam["line_delay"] == pytest.approx(res["readout"] / 720, rel=RTOL)


def test_kalibr_radtan_has_no_k3(tmp_path):
    res = result("radtan")
    cam = yaml.safe_load(write(tmp_path, res, "kalibr").read_text())["cam0"]   # k3 = 0: exact
    np.testing.assert_allclose(cam["distortion_coeffs"], COEF["radtan"][:4], rtol=RTOL, atol=0)
    res["distortion"]["coefficients"] = [*COEF["radtan"][:4], 0.012]
    with pytest.raises(CamobsInputError, match="no k3; this lens has k3 = 0.012"):
        export_text(res, "kalibr")
    text = export_text(res, "kalibr", force=True)
    assert "k3 = 0.012 dropped" in text and len(yaml.safe_load(text)["cam0"]["distortion_coeffs"]) == 4


def test_kalibr_without_offset_or_readout(tmp_path):
    cam = yaml.safe_load(export_text(result("kb4", readout=None, offset=None, rotation=None), "kalibr"))["cam0"]
    assert cam["timeshift_cam_imu"] == 0.0 and "line_delay" not in cam
    np.testing.assert_array_equal(cam["T_cam_imu"], np.eye(4))


# --- bad input ---------------------------------------------------------------------------


def test_bad_results_are_refused_with_their_reason(tmp_path):
    out = tmp_path / "x.yaml"
    with pytest.raises(CamobsInputError, match="unknown export format 'matlab'; choose one of opencv, gyroflow"):
        export_calibration(result(), "matlab", out)
    bad = result(status="model_mismatch", message="the fit does not explain the tracks")
    for fmt in FORMATS:
        with pytest.raises(CamobsInputError, match="status is 'model_mismatch', not successful .*does not explain"
                                                   ".*force=True"):
            export_calibration(bad, fmt, out)
    assert not out.exists()
    export_calibration(bad, "opencv", out, force=True)
    assert "status model_mismatch" in out.read_text()
    cases = [({"fx": None}, "fx is null: the estimate is not finite"),
             ({"fy": float("nan")}, "fy must be a finite number"),
             ({"image_size": [1280]}, r"image_size must be \[width, height\]"),
             ({"image_size": [1280.5, 720]}, "image_size must be"),
             ({"imu_rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "not a proper rotation"),
             ({"imu_rotation": [1, 2, 3]}, "3x3 rotation"),
             ({"distortion": {"model": "fisheye", "coefficients": [0.1]}}, "distortion.model must be one of"),
             ({"distortion": {"model": "kb4", "coefficients": [0.1, 0.2]}}, r"\(kb4: k1, k2, k3, k4\) must be 4 finite numbers"),
             ({"readout": -0.01}, "readout must be >= 0")]
    for change, message in cases:
        with pytest.raises(CamobsInputError, match=message):
            export_text({**result(), **change}, "opencv", where="R.json")
    for key in ("fx", "image_size", "status"):
        res = result()
        del res[key]
        with pytest.raises(CamobsInputError, match=f"R.json: missing {key}; is it a RESULT.json"):
            export_text(res, "gyroflow", where="R.json")


def _run(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_export_command(tmp_path, capsys):
    src = tmp_path / "R.json"
    src.write_text(json.dumps(result("kb4")))
    out = tmp_path / "cam.yaml"
    rc, text, _ = _run(["export", str(src), "--format", "kalibr", "--out", str(out)], capsys)
    assert rc == 0 and "kalibr: fx=1234.568" in text and yaml.safe_load(out.read_text())["cam0"]
    src.write_text(json.dumps(result("kb4", status="not_identified")))
    rc, _, err = _run(["export", str(src), "--format", "ros", "--out", str(tmp_path / "ros.yaml")], capsys)
    assert rc == 2 and "camobs-jax export: error:" in err and "'not_identified', not successful" in err
    assert not (tmp_path / "ros.yaml").exists()
    rc, _, _ = _run(["export", str(src), "--format", "ros", "--out", str(tmp_path / "ros.yaml"), "--force"], capsys)
    assert rc == 0 and (tmp_path / "ros.yaml").exists()
    rc, _, err = _run(["export", str(src), "--format", "opencv", "--out", str(src)], capsys)
    assert rc == 2 and "would destroy the input" in err
    rc, _, err = _run(["export", str(tmp_path / "none.json"), "--format", "opencv", "--out", str(out)], capsys)
    assert rc == 2 and "no such file" in err
    (tmp_path / "bad.json").write_text("{not json")
    rc, _, err = _run(["export", str(tmp_path / "bad.json"), "--format", "opencv", "--out", str(out)], capsys)
    assert rc == 2 and "not a JSON file" in err
    (tmp_path / "list.json").write_text("[1, 2]")
    rc, _, err = _run(["export", str(tmp_path / "list.json"), "--format", "opencv", "--out", str(out)], capsys)
    assert rc == 2 and "expected a JSON object" in err and "got a list" in err
    with pytest.raises(SystemExit):
        main(["export", str(src), "--format", "matlab", "--out", str(out)])
    assert "invalid choice: 'matlab'" in capsys.readouterr().err


# --- reading a calibration as a start ----------------------------------------------------


def test_a_real_gyroflow_profile_as_prior():
    prior = read_prior(HERO5_LINEAR)
    doc = json.loads(HERO5_LINEAR.read_text())
    assert prior.model == "kb4" and prior.size == (2704, 1520)
    assert prior.readout == pytest.approx(doc["frame_readout_time"] / 1e3) and prior.readout > 0
    np.testing.assert_array_equal(prior.coefficients, doc["fisheye_params"]["distortion_coeffs"])
    km = doc["fisheye_params"]["camera_matrix"]
    # Not asymmetrical: Gyroflow uses the image centre as principal point, and so does the start.
    np.testing.assert_array_equal(prior.intrinsics, [km[0][0], km[1][1], 1352.0, 760.0])
    small = prior.scaled_to((854, 480))   # the HERO5 clip's size: the same 16:9 within 0.1 %
    np.testing.assert_allclose(small.intrinsics, [km[0][0] * 854 / 2704, km[1][1] * 480 / 1520, 427.0, 240.0],
                               rtol=RTOL)
    np.testing.assert_array_equal(small.coefficients, prior.coefficients)
    with pytest.raises(CamobsInputError, match="calibrated at 2704x1520, the tracks are 640x480: another aspect"):
        prior.scaled_to((640, 480))
    initial, model, start = prior_start(small, "none", "batch")
    assert model == "kb4" and start is small.coefficients and initial is small.intrinsics
    with pytest.raises(CamobsInputError, match="is a kb4 lens and distortion='radtan' asks for another"):
        prior_start(small, "radtan", "batch")
    with pytest.raises(CamobsInputError, match="kb4 lens, which only method='batch' fits"):
        prior_start(small, "none", "ekf")


def test_an_opencv_written_file_as_prior(tmp_path):
    """Files written by cv2.FileStorage itself (the calibration sample's keys, and the
    old capitalised ones), with OpenCV's longer coefficient vectors."""
    path = str(tmp_path / "cv.yaml")
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", camera_matrix())
    fs.write("distortion_coefficients", np.array([[-0.28, 0.07, 1e-3, -2e-4, 0.01, 0, 0, 0]]).T)
    fs.release()
    prior = read_prior(path)
    assert prior.model == "radtan" and prior.format == "opencv"
    np.testing.assert_array_equal(prior.intrinsics, K)
    np.testing.assert_array_equal(prior.coefficients, [-0.28, 0.07, 1e-3, -2e-4, 0.01])
    assert prior_start(prior, "radtan", "batch")[1:] == ("radtan", prior.coefficients)
    # An ideal lens (all zeros) is the pinhole; an online method may start from it.
    xml = str(tmp_path / "cv.xml")
    fs = cv2.FileStorage(xml, cv2.FILE_STORAGE_WRITE)
    fs.write("Image_Width", 640)
    fs.write("Image_Height", 480)
    fs.write("Camera_Matrix", camera_matrix([500.0, 500.0, 320.0, 240.0]))
    fs.write("Distortion_Coefficients", np.zeros((5, 1)))
    fs.release()
    flat = read_prior(xml)
    assert flat.model == "none" and flat.size == (640, 480)
    assert prior_start(flat, "none", "ekf")[1:] == ("none", None)
    assert prior_start(flat, "radtan", "batch")[1:] == ("radtan", None)   # a lens fitted from zeros
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", camera_matrix())
    fs.write("distortion_coefficients", np.array([[-0.28, 0.07, 0, 0, 0, 0.2, 0, 0]]).T)
    fs.release()
    with pytest.raises(CamobsInputError, match="past k3 .* are not zero"):
        read_prior(path)


def test_bad_priors(tmp_path):
    with pytest.raises(CamobsInputError, match="no such file"):
        read_prior(tmp_path / "none.yaml")
    (tmp_path / "x.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(CamobsInputError, match="neither a Gyroflow lens profile"):
        read_prior(tmp_path / "x.json")
    doc = json.loads(HERO5_LINEAR.read_text())
    for change, message in ((dict(calibrator_version=""), "not a lens profile Gyroflow loads"),
                            (dict(distortion_model="poly3"), "'poly3' has no model here"),
                            (dict(digital_lens="gopro_superview"), "an in-camera warp"),
                            (dict(frame_readout_time="fast"), "frame_readout_time must be a number"),
                            (dict(frame_readout_time=-3.0), "frame_readout_time must be a finite number >= 0")):
        (tmp_path / "p.json").write_text(json.dumps({**doc, **change}))
        with pytest.raises(CamobsInputError, match=message):
            read_prior(tmp_path / "p.json")
    (tmp_path / "junk.yaml").write_text("%YAML:1.0\n---\nimage_width: 10\n")
    with pytest.raises(CamobsInputError, match="needs camera_matrix"):
        read_prior(tmp_path / "junk.yaml")


# --- estimate --prior and --export, end to end -------------------------------------------


@pytest.fixture(scope="module")
def pinhole_tracks(tmp_path_factory):
    """The paper's scene plus a point, 3 s, noise-free pixels: a fast batch fit."""
    pts = PAPER_POINTS + [[0.25, 0.25, 3.0]]
    sc = Scenario(ConstantIntrinsics(jnp.asarray(PAPER_K, float)), cj.PaperAngularVelocity(),
                  jnp.asarray(pts, float), (780, 582), 30.0, 3.0)
    truth = cj.check_scenario(sc)
    meas = cj.measure(truth, jax.random.PRNGKey(0), pixel_noise=cj.GaussianNoise(0.0))
    rec = recording_from_arrays(np.asarray(truth.ts), np.asarray(truth.omega)[:, :2], np.asarray(meas.pixels),
                                (780, 582))
    path = tmp_path_factory.mktemp("export") / "tracks.npz"
    save_tracks(path, rec)
    return path


def test_estimate_exports_what_it_wrote(pinhole_tracks, tmp_path, capsys):
    out, cv, kal = tmp_path / "R.json", tmp_path / "cam.yaml", tmp_path / "camchain.yaml"
    rc, text, _ = _run(["estimate", str(pinhole_tracks), "--pixel-std", "0.01", "--out", str(out),
                        "--export", f"opencv:{cv}", "--export", f"kalibr:{kal}"], capsys)
    assert rc == 0 and f"exported opencv -> {cv}" in text
    res = json.loads(out.read_text())
    fs = cv2.FileStorage(str(cv), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), camera_matrix([res[n] for n in
                                                                                 ("fx", "fy", "u0", "v0")]),
                               rtol=RTOL, atol=0)
    np.testing.assert_array_equal(fs.getNode("distortion_coefficients").mat().reshape(-1), np.zeros(5))
    fs.release()
    np.testing.assert_allclose([res[n] for n in ("fx", "fy", "u0", "v0")], PAPER_K, rtol=1e-6)
    assert yaml.safe_load(kal.read_text())["cam0"]["distortion_model"] == "radtan"
    # The exported file read back as the start (plain ML: the start is not moved by a consensus).
    out2 = tmp_path / "R2.json"
    rc, _, _ = _run(["estimate", str(pinhole_tracks), "--pixel-std", "0.01", "--loss", "linear", "--out", str(out2),
                     "--prior", str(cv)], capsys)
    res2 = json.loads(out2.read_text())
    assert rc == 0 and res2["prior"]["format"] == "opencv" and res2["prior"]["model"] == "none"
    np.testing.assert_allclose(res2["initial"], [res[n] for n in ("fx", "fy", "u0", "v0")], rtol=RTOL)
    assert "distortion" not in res2


def test_estimate_export_and_prior_are_checked_before_compute(pinhole_tracks, tmp_path, capsys):
    out = tmp_path / "R.json"
    for argv, message in (
            (["--export", f"opencv:{pinhole_tracks}"], "--export .* is the input"),
            (["--export", f"ros:{out}"], "is written twice"),
            (["--export", f"ros:{tmp_path / 'a.yaml'}", "--export", f"opencv:{tmp_path / 'a.yaml'}"],
             "is written twice"),
            (["--export", f"ros:{pinhole_tracks / 'x.yaml'}"], "is a file, not a folder"),
            (["--prior", str(HERO5_LINEAR), "--initial", "700", "700", "390", "290"], "both give the start"),
            (["--prior", str(HERO5_LINEAR)], "calibrated at 2704x1520, the tracks are 780x582"),
            (["--prior", str(tmp_path / "none.json")], "no such file")):
        rc, _, err = _run(["estimate", str(pinhole_tracks), "--out", str(out), *argv], capsys)
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert re.search(message, err), err
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["estimate", str(pinhole_tracks), "--out", str(out), "--export", "matlab:x.m"])
    assert "expected FORMAT:FILE with FORMAT one of opencv, gyroflow, ros, kalibr" in capsys.readouterr().err


def test_initial_distortion_reaches_the_lens_fit(pinhole_tracks):
    """estimate(initial_distortion=...) is handed to calibrate_batch, whose check of it runs
    before any compute: a wrong length is its error, not silence."""
    from camobs_jax._tracks import load_tracks

    rec = load_tracks(pinhole_tracks)
    with pytest.raises(CamobsInputError, match="initial_distortion for 'kb4' must be 4 finite numbers"):
        cj.estimate(rec, "batch", distortion="kb4", initial_distortion=[0.1, 0.2])
    with pytest.raises(CamobsInputError, match="need a lens model to fit"):
        cj.estimate(rec, "batch", initial_distortion=[0.1, 0.2, 0.0, 0.0])


def test_estimate_with_a_gyroflow_prior_fits_its_lens(tmp_path, capsys):
    """A KB4 clip (1280x720, HERO9 Linear's lens) started from a Gyroflow profile of that
    lens at twice the size: the prior is scaled, its model chosen without --distortion,
    its coefficients the start, and the fit lands on the truth (within 3 std)."""
    from ._lens_data import HERO9_KB4, lens_clip
    from ._lens_data import K as LENS_K

    clip = lens_clip(duration=1.5, n_points=30, readout=0.0, offset=0.0, bias=np.zeros(3), seed=3)
    tracks = tmp_path / "lens.npz"
    save_tracks(tracks, clip.rec)
    off = np.array([1.02, 1.01, 1.0, 1.0])   # a start near, not at, the truth
    big = result("kb4", readout=None, offset=None, rotation=None, image_size=[2560, 1440],
                 fx=2 * LENS_K[0] * off[0], fy=2 * LENS_K[1] * off[1], u0=2 * LENS_K[2], v0=2 * LENS_K[3])
    big["distortion"]["coefficients"] = [0.9 * c for c in HERO9_KB4]
    profile = write(tmp_path, big, "gyroflow")
    out = tmp_path / "R.json"
    # --loss linear: the start is the prior itself (a robust fit's consensus would move it).
    rc, _, _ = _run(["estimate", str(tracks), "--no-bias", "--no-time-offset", "--loss", "linear",
                     "--prior", str(profile), "--out", str(out)], capsys)
    res = json.loads(out.read_text())
    assert res["prior"]["image_size"] == [1280, 720] and res["prior"]["model"] == "kb4"
    np.testing.assert_allclose(res["prior"]["intrinsics"], LENS_K * off, rtol=1e-12)
    np.testing.assert_allclose(res["initial"], LENS_K * off, rtol=1e-12)
    np.testing.assert_allclose(res["prior"]["coefficients"], 0.9 * np.asarray(HERO9_KB4), rtol=1e-12)
    assert rc == 0 and res["status"] == "successful" and res["distortion"]["model"] == "kb4"
    k = np.array([res[n] for n in ("fx", "fy", "u0", "v0")])
    assert np.all(np.abs(k - LENS_K) < 3 * np.array([res[f"{n}_std"] for n in ("fx", "fy", "u0", "v0")]))
    z = (np.asarray(res["distortion"]["coefficients"]) - HERO9_KB4) / np.asarray(res["distortion"]["std"])
    assert np.all(np.abs(z) < 3), z


def test_an_unsuccessful_estimate_is_not_exported(pinhole_tracks, tmp_path, capsys, monkeypatch):
    """estimate --export writes no calibration from an estimate not to be trusted, and says
    how to write it anyway; RESULT.json is still written."""
    import camobs_jax._estimate as job

    def fake(rec, method, **kw):
        return job.Estimate(method, np.array(PAPER_K, float), np.ones(4), "not_identified", {})

    monkeypatch.setattr(job, "estimate", fake)
    out, cv = tmp_path / "R.json", tmp_path / "cam.yaml"
    rc, text, _ = _run(["estimate", str(pinhole_tracks), "--out", str(out), "--export", f"opencv:{cv}"], capsys)
    assert rc == 1 and out.exists() and not cv.exists()
    assert f"not exported to {cv}: the estimate is not_identified" in text and "--force" in text
    rc, _, _ = _run(["export", str(out), "--format", "opencv", "--out", str(cv), "--force"], capsys)
    assert rc == 0 and cv.exists()
