"""Camera models: round trips, Jacobians against finite differences, and agreement
with OpenCV's own projections (``cv2.projectPoints``, ``cv2.fisheye.projectPoints``)
on the same parameters."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from camobs_jax._camera import KannalaBrandt, Pinhole, RadialTangential, camera_model, project

# The official GoPro HERO9 Black Linear profile (Gyroflow's lens database), 5312x2988,
# scaled to 1280x720: its coefficients are dimensionless.
HERO9_KB4 = (0.350, 0.031, 0.298, -0.159)
SIZE = (1280, 720)
K = np.array([2533.0 * 1280 / 5312, 2533.0 * 1280 / 5312, 640.0, 360.0])
RADTAN = (-0.28, 0.09, 0.0012, -0.0008, -0.012)
K_RT = np.array([1000.0, 1010.0, 645.0, 355.0])   # a narrower lens: radtan cannot model the HERO9's field

MODELS = {
    "none": Pinhole(K),
    "kb4": KannalaBrandt(K, HERO9_KB4),
    "radtan": RadialTangential(K_RT, RADTAN),
}


def _grid(n=41):
    u, v = np.meshgrid(np.linspace(0, SIZE[0], n), np.linspace(0, SIZE[1], n))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def _rays(n=500, seed=0, half_angle=0.9):
    """Rays within ``half_angle`` rad of the axis (the HERO9 field is about ±0.9 rad)."""
    rng = np.random.default_rng(seed)
    th = half_angle * np.sqrt(rng.uniform(0, 1, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    m = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    return m * rng.uniform(0.5, 3.0, (n, 1))


@pytest.mark.parametrize("name", list(MODELS))
def test_round_trip_over_the_image(name):
    cam = MODELS[name]
    p = _grid()
    back = np.asarray(cam.project(cam.unproject(p)))
    assert np.max(np.abs(back - p)) < 1e-9, np.max(np.abs(back - p))
    m = _rays()
    rays = np.asarray(cam.unproject(cam.project(m)))
    np.testing.assert_allclose(rays, m / np.linalg.norm(m, axis=-1, keepdims=True), atol=1e-12)


def test_pinhole_is_eq_6_and_zero_coefficients_are_the_pinhole():
    m = _rays()
    p = np.asarray(project(jnp.broadcast_to(K, (len(m), 4)), m))
    for cam in (Pinhole(K), RadialTangential(K, np.zeros(5))):
        np.testing.assert_allclose(np.asarray(cam.project(m)), p, rtol=0, atol=1e-9)
    # KB4 with zero coefficients is the equidistant lens, not the pinhole: r_d = θ.
    th = np.arctan2(np.linalg.norm(m[:, :2], axis=-1), m[:, 2])
    r = np.linalg.norm(np.asarray(KannalaBrandt(K).project(m)) - K[2:], axis=-1)
    np.testing.assert_allclose(r, K[0] * th, rtol=1e-12)


def test_agrees_with_opencv():
    m = _rays(300, seed=1)
    obj = m.reshape(-1, 1, 3).astype(np.float64)
    kmat = np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]])
    zero = np.zeros(3)
    ref, _ = cv2.fisheye.projectPoints(obj, zero, zero, kmat, np.array(HERO9_KB4, float))
    ours = np.asarray(MODELS["kb4"].project(m))
    assert np.max(np.abs(ours - ref.reshape(-1, 2))) < 1e-6
    kmat_rt = np.array([[K_RT[0], 0, K_RT[2]], [0, K_RT[1], K_RT[3]], [0, 0, 1.0]])
    ref, _ = cv2.projectPoints(obj, zero, zero, kmat_rt, np.array(RADTAN, float))
    ours = np.asarray(MODELS["radtan"].project(m))
    assert np.max(np.abs(ours - ref.reshape(-1, 2))) < 1e-6
    ref, _ = cv2.projectPoints(obj, zero, zero, kmat, np.zeros(5))
    assert np.max(np.abs(np.asarray(MODELS["none"].project(m)) - ref.reshape(-1, 2))) < 1e-6
    # OpenCV's own inverse agrees with ours to its iteration's accuracy.
    px = _grid(9).reshape(-1, 1, 2)
    und = cv2.fisheye.undistortPoints(px, kmat, np.array(HERO9_KB4, float)).reshape(-1, 2)
    rays = np.asarray(MODELS["kb4"].unproject(px.reshape(-1, 2)))
    assert np.max(np.abs(rays[:, :2] / rays[:, 2:] - und)) < 1e-6


@pytest.mark.parametrize("name", list(MODELS))
def test_jacobians_match_finite_differences(name):
    cam = MODELS[name]
    m = jnp.asarray(_rays(1, seed=3)[0])
    jr = np.asarray(cam.ray_jacobian(m))
    jp = np.asarray(cam.param_jacobian(m))
    h = 1e-6
    fd_r = np.stack([(np.asarray(cam.project(m + h * e)) - np.asarray(cam.project(m - h * e))) / (2 * h)
                     for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(jr, fd_r, rtol=1e-6, atol=1e-6)
    q = cam.params
    cls = type(cam)
    fd_p = np.stack([(np.asarray(cls.from_params(q + h * e).project(m))
                      - np.asarray(cls.from_params(q - h * e).project(m))) / (2 * h) for e in np.eye(len(q))], axis=-1)
    np.testing.assert_allclose(jp, fd_p, rtol=1e-6, atol=1e-5)


def test_on_axis_is_finite_with_finite_gradients():
    m = jnp.array([0.0, 0.0, 2.0])
    for cam in MODELS.values():
        np.testing.assert_allclose(np.asarray(cam.project(m)), np.asarray(cam.k[2:]), atol=1e-12)
        assert np.all(np.isfinite(np.asarray(cam.ray_jacobian(m))))
        assert np.all(np.isfinite(np.asarray(cam.param_jacobian(m))))
        np.testing.assert_allclose(np.asarray(cam.unproject(cam.k[2:])), [0, 0, 1], atol=1e-12)
    g = jax.grad(lambda q: KannalaBrandt.from_params(q).project(m).sum())(MODELS["kb4"].params)
    assert np.all(np.isfinite(np.asarray(g)))


def test_hero9_field_and_bad_names():
    # The HERO9 Linear lens is invertible well beyond the corners of its image.
    corner = np.asarray(MODELS["kb4"].unproject(np.array([0.0, 0.0])))
    assert np.arccos(corner[2]) < float(MODELS["kb4"].max_angle())
    with pytest.raises(ValueError, match="unknown distortion model 'fisheye'.*kb4"):
        camera_model("fisheye", K)
    with pytest.raises(ValueError, match="takes 4 coefficients"):
        camera_model("kb4", K, [0.1, 0.2])
    assert isinstance(camera_model("radtan", K, RADTAN), RadialTangential)
