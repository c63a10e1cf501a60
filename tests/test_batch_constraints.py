"""Equality constraints in the batch fit: square pixels and held parameters
(``calibrate_batch(square_pixels=, fix=)``), checked against an independent
reparametrised least-squares problem, on pan-only data where they are what makes
the focal length identified, and on every bad-input path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._batch import calibrate_batch
from camobs_jax._batch._constraints import basis, full_basis
from camobs_jax._batch._fit_gyro import _build_general
from camobs_jax._batch._gyro_model import stream_from_tracks
from camobs_jax._errors import CamobsInputError
from camobs_jax._recording import recording_from_arrays
from camobs_jax._simulate import frame_rotations

from .helpers import PAPER_POINTS

K_SQUARE = np.array([800.0, 800.0, 392.0, 288.0])
SIZE = (780, 582)


class _Pan(cj.AbstractAngularVelocity):
    """A pan about camera y with a tremor of tilt (1.25 mrad: the excitation check's
    floor is 1 mrad), as a drone's gimbal: eq 11's v̇ has no fy term under pure pan."""

    def __call__(self, t):
        t = jnp.asarray(t)
        return jnp.stack([0.0005 * jnp.sin(0.8 * t), 0.15 * jnp.sin(1.6 * t), jnp.zeros_like(t)])


def _tracks(omega, k=K_SQUARE, duration=3.0, pixel_std=0.3, key=0):
    ts = np.arange(int(round(duration * 30)) + 1) / 30.0
    rot = np.asarray(frame_rotations(omega, jnp.asarray(ts), substeps=16))
    m = np.einsum("tij,nj->tni", rot, np.asarray(PAPER_POINTS))
    px = np.stack([k[0] * m[..., 0] / m[..., 2] + k[2], k[1] * m[..., 1] / m[..., 2] + k[3]], -1)
    px = px + pixel_std * np.asarray(jax.random.normal(jax.random.PRNGKey(key), px.shape))
    om = np.asarray(jax.vmap(omega)(jnp.asarray(ts)))[:, :2]
    return recording_from_arrays(ts, om, px, SIZE)


@pytest.fixture(scope="module")
def paper_tracks():
    return _tracks(cj.PaperAngularVelocity())


@pytest.fixture(scope="module")
def pan_tracks():
    return _tracks(_Pan(), key=1)


def test_square_pixels_against_a_reparametrised_problem(paper_tracks):
    """The constrained fit is the minimiser of the residuals over (f, u0, v0,
    bearings) with fy = fx, and its covariance is σ̂² (JᵀJ)⁻¹ of that problem's
    Jacobian by autodiff (an independent derivation of T (TᵀHT)⁻¹Tᵀ)."""
    res = calibrate_batch(paper_tracks, square_pixels=True)
    k = np.asarray(res.intrinsics)
    assert bool(res.successful)
    assert k[0] == k[1]
    model = _build_general(paper_tracks, stream_from_tracks(paper_tracks), 0, False, None, 0.0)
    tf = full_basis(basis(model, True, ()), model.n_points)
    x_hat = model.pack(res.intrinsics, res.bearings)
    # The reduced coordinates φ of x̂ (T has full column rank: least squares is exact).
    phi_hat = np.linalg.lstsq(tf, np.asarray(x_hat), rcond=None)[0]
    np.testing.assert_allclose(tf @ phi_hat, np.asarray(x_hat), atol=1e-9)

    def resid(phi):
        return model.residuals(jnp.asarray(tf) @ phi)

    jac = np.asarray(jax.jacfwd(resid)(jnp.asarray(phi_hat)))
    r = np.asarray(resid(jnp.asarray(phi_hat)))
    # Stationary in the constrained directions: Jᵀr ≈ 0 relative to |J||r|.
    assert np.max(np.abs(jac.T @ r)) < 1e-6 * np.linalg.norm(jac) * np.linalg.norm(r)
    sigma2 = r @ r / (r.size - tf.shape[1])
    cov_phi = sigma2 * np.linalg.inv(jac.T @ jac)
    cov = tf @ cov_phi @ tf.T
    np.testing.assert_allclose(float(res.noise_std) ** 2, sigma2, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(res.full_covariance), cov, rtol=1e-6, atol=1e-12 * np.max(np.abs(cov)))
    # fy's row is fx's: one focal length.
    np.testing.assert_allclose(np.asarray(res.std)[1], np.asarray(res.std)[0], rtol=1e-12)
    # Truth has square pixels: the estimate is within 4 std, and no less precise
    # than the free fit's.
    free = calibrate_batch(paper_tracks, gyro_t=paper_tracks.ts, gyro=paper_tracks.omega[:, :2])
    assert np.all(np.abs(k - K_SQUARE) < 4 * np.asarray(res.std))
    assert np.asarray(res.std)[0] < np.asarray(free.std)[0]


def test_a_pan_identifies_the_focal_length_only_with_square_pixels(pan_tracks):
    """Pan only: the free fit's fy has almost no information (its std above 5 % of
    the value); with fy = fx the focal length, u0 and v0 are
    identified, within 4 std of truth."""
    free = calibrate_batch(pan_tracks, gyro_t=pan_tracks.ts, gyro=pan_tracks.omega[:, :2], throw=False)
    fy_std = float(free.std[1])
    assert not (np.isfinite(fy_std) and fy_std < 0.05 * float(K_SQUARE[1])), fy_std
    res = calibrate_batch(pan_tracks, square_pixels=True)
    std = np.asarray(res.std)
    assert bool(res.successful)
    assert np.all(np.isfinite(std)) and std[0] < 0.01 * K_SQUARE[0]
    assert np.all(np.abs(np.asarray(res.intrinsics) - K_SQUARE) < 4 * std)


def test_a_held_principal_point_stays_at_its_start(paper_tracks):
    k0 = np.array([780.0, 790.0, 385.0, 280.0])
    res = calibrate_batch(paper_tracks, initial_intrinsics=k0, fix=("principal_point",))
    k, std = np.asarray(res.intrinsics), np.asarray(res.std)
    assert k[2] == k0[2] and k[3] == k0[3]
    assert std[2] == 0.0 and std[3] == 0.0 and np.all(std[:2] > 0)
    # Held 4-8 px off, the focal lengths absorb it: not those of the free fit.
    free = calibrate_batch(paper_tracks, gyro_t=paper_tracks.ts, gyro=paper_tracks.omega[:, :2])
    assert float(res.residual_rms) > float(free.residual_rms)
    # Held at the image centre (no start given): (390, 291).
    res_c = calibrate_batch(paper_tracks, fix="principal_point", square_pixels=True)
    np.testing.assert_array_equal(np.asarray(res_c.intrinsics)[2:], [390.0, 291.0])


def test_held_lens_and_readout_keep_their_values(paper_tracks):
    d0 = [0.01, -0.002, 0.0, 0.0]
    res = calibrate_batch(paper_tracks, distortion="kb4", initial_distortion=d0, fix=("distortion", "readout"),
                          initial_readout=0.02, throw=False)
    np.testing.assert_array_equal(np.asarray(res.distortion), d0)
    np.testing.assert_array_equal(np.asarray(res.distortion_std), 0.0)
    assert float(res.readout) == 0.02 and float(res.readout_std) == 0.0
    assert np.all(np.isfinite(np.asarray(res.std))) and np.all(np.asarray(res.std) > 0)


def test_square_pixels_with_gyro_noise_and_a_robust_loss(paper_tracks):
    """The other solve paths (gyro noise eliminated, the dense reduced system; IRLS
    with the sandwich covariance) keep the constraint and give fx's std to fy."""
    for kw in (dict(gyro_std=0.002), dict(loss="huber")):
        res = calibrate_batch(paper_tracks, square_pixels=True, throw=False, **kw)
        k, std = np.asarray(res.intrinsics), np.asarray(res.std)
        assert bool(res.successful), kw
        assert k[0] == k[1] and std[0] == std[1] and np.all(np.isfinite(std)), kw
        assert np.all(np.abs(k - K_SQUARE) < 4 * std), kw


def test_estimate_reports_held_and_tied_rows(pan_tracks):
    """``estimate``'s table: fy tied to fx, u0 and v0 held, neither called identified
    by the data, and the status judged on fx alone."""
    res = cj.estimate(pan_tracks, "batch", square_pixels=True, fix="principal_point", loss="linear")
    table = res.details["identification"]
    assert table["fy"]["tied"] == "fx" and table["fy"]["identified"] == table["fx"]["identified"]
    assert table["u0"]["held"] and not table["u0"]["identified"] and table["u0"]["std"] == 0.0
    assert res.details["constraints"] == {"square_pixels": True, "fixed": ["principal_point"]}
    assert res.status == "successful", res.message
    with pytest.raises(CamobsInputError, match="did you mean 'readout'"):
        cj.estimate(pan_tracks, "batch", fix="reedout")
    with pytest.raises(CamobsInputError, match="constrain method='batch' only"):
        cj.estimate(pan_tracks, "linear", square_pixels=True)


def test_everything_held_fits_the_bearings_alone():
    """All shared parameters held (F = 0 free directions): only the bearings move, so
    a calibration predicts other tracks from their gyro; at the truth on noise-free
    data the prediction is exact, 2 % off in fx it is not."""
    tracks = _tracks(cj.PaperAngularVelocity(), pixel_std=0.0)
    all_held = ("focal_length", "principal_point")
    res = calibrate_batch(tracks, initial_intrinsics=K_SQUARE, fix=all_held, loss="linear",
                          gyro_t=tracks.ts, gyro=tracks.omega[:, :2])
    np.testing.assert_array_equal(np.asarray(res.intrinsics), K_SQUARE)
    assert np.all(np.asarray(res.std) == 0.0)
    assert float(res.residual_rms) < 1e-6
    off = calibrate_batch(tracks, initial_intrinsics=K_SQUARE * np.array([1.02, 1, 1, 1]), fix=all_held,
                          loss="linear", gyro_t=tracks.ts, gyro=tracks.omega[:, :2], throw=False)
    assert float(off.residual_rms) > 0.05


@pytest.mark.parametrize("kwargs, words", [
    (dict(fix=("aspect",)), "unknown parameter"),
    (dict(fix=("distortion",)), "give a distortion model"),
    (dict(fix=("distortion",), distortion="kb4"), "give a distortion model"),
    (dict(fix=("readout",)), "give it"),
    (dict(fix=("readout",), initial_readout=0.02, gyro_std=0.01), "gyro taken as exact"),
    (dict(square_pixels=True, solver="optimistix"), "square_pixels"),
])
def test_bad_constraints_are_named(paper_tracks, kwargs, words):
    with pytest.raises(CamobsInputError, match=words):
        calibrate_batch(paper_tracks, **kwargs)
