"""The pixel EKF through a camera model with fixed distortion: the pixel rate
d/dt project(R(t)ᵀ m) (eq 11 for the pinhole), its Jacobians, the options, and the
filter on simulated KB4 data against its bound (``experiments/ekf_lens.py``)."""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax import _paper
from camobs_jax._camera import KannalaBrandt, Pinhole, RadialTangential
from camobs_jax._estimators._ekf import camera_pixel_velocity, rotational_pixel_velocity

from .helpers import PAPER_K

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "experiments"))
import ekf_lens  # noqa: E402

KB4 = np.asarray(ekf_lens.KB4)
RADTAN = np.array([-0.12, 0.03, 4e-4, -3e-4, 0.002])


def _samples(n=40, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform([20.0, 20.0], [760.0, 560.0], (n, 2))
    w = rng.normal(0.0, 0.6, (n, 3))
    return jnp.asarray(p), jnp.asarray(w)


def _stacked(lens, dist=None):
    """f(z) with z = (p, k, ω), as the filter differentiates it."""
    if lens is None:
        return lambda z: rotational_pixel_velocity(z[2:6], z[:2], z[6:9])
    return lambda z: camera_pixel_velocity(lens(z[2:6], dist), z[:2], z[6:9])


def test_pinhole_camera_rate_is_eq_11_with_its_jacobians():
    p, w = _samples()
    k = jnp.asarray(PAPER_K)
    z = jnp.concatenate([p, jnp.broadcast_to(k, (p.shape[0], 4)), w], axis=1)
    for f, g in ((_stacked(Pinhole), _stacked(None)), (jax.jacfwd(_stacked(Pinhole)), jax.jacfwd(_stacked(None)))):
        a, b = np.asarray(jax.vmap(f)(z)), np.asarray(jax.vmap(g)(z))
        scale = np.max(np.abs(b))
        assert np.max(np.abs(a - b)) <= 1e-12 * scale, np.max(np.abs(a - b)) / scale


def _rodrigues(v):
    th = np.linalg.norm(v)
    kx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / th
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


@pytest.mark.parametrize("lens, dist", [(KannalaBrandt, KB4), (RadialTangential, RADTAN)])
def test_lens_rate_is_the_derivative_of_projected_rotated_rays(lens, dist):
    """ṗ against a central difference of project(R(t)ᵀ m), R(t) = exp([ω t]×), and its
    Jacobian in (p, k, ω) against central differences (what F and G are)."""
    p, w = _samples(12, seed=1)
    cam = lens(jnp.asarray(PAPER_K), jnp.asarray(dist))
    f = jax.jit(jax.vmap(_stacked(lens, jnp.asarray(dist))))
    h = 1e-5
    m = np.asarray(cam.unproject(p))
    turned = [np.stack([_rodrigues(s * h * wi).T @ mi for mi, wi in zip(m, np.asarray(w), strict=True)])
              for s in (1.0, -1.0)]
    fd = (np.asarray(cam.project(jnp.asarray(turned[0]))) - np.asarray(cam.project(jnp.asarray(turned[1])))) / (2 * h)
    z = jnp.concatenate([p, jnp.broadcast_to(jnp.asarray(PAPER_K), (p.shape[0], 4)), w], axis=1)
    rate = np.asarray(f(z))
    assert np.allclose(rate, fd, rtol=1e-7, atol=1e-7 * np.max(np.abs(fd))), np.max(np.abs(rate - fd))
    jac = np.asarray(jax.jit(jax.vmap(jax.jacfwd(_stacked(lens, jnp.asarray(dist)))))(z))
    e = np.array([1e-4, 1e-4, 1e-3, 1e-3, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])
    jfd = np.stack([(np.asarray(f(z.at[:, i].add(e[i]))) - np.asarray(f(z.at[:, i].add(-e[i])))) / (2 * e[i])
                    for i in range(9)], axis=-1)
    assert np.allclose(jac, jfd, rtol=1e-6, atol=1e-6 * np.max(np.abs(jfd))), np.max(np.abs(jac - jfd))


def test_lens_options_fail_clearly():
    from camobs_jax._config import parse_config

    for kw, match in [(dict(lens="kb4"), "lens must be a camera model class"),
                      (dict(lens=KannalaBrandt, distortion=[0.1, 0.2]), "distortion must be the 4 finite"),
                      (dict(lens=KannalaBrandt, distortion=[0.1, 0.0, float("nan"), 0.0]), "distortion must be")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            cj.PixelEKF(pixel_std=0.3, **kw)
    doc = {"camera": dict(fx=710.0, fy=700.0, u0=390.0, v0=290.0), "motion": {"profile": "paper"},
           "scene": {"points": [list(p) for p in _paper.POINTS]}}
    with pytest.raises(cj.CamobsInputError, match=r"\[observer\] distortion_k: lens 'kb4' takes 4"):
        parse_config(dict(doc, observer={"kind": "ekf", "distortion": "kb4", "distortion_k": [0.1]}))
    with pytest.raises(cj.CamobsInputError, match=r"\[observer\] distortion"):
        parse_config(dict(doc, observer={"kind": "ekf", "distortion": "fisheye"}))
    cfg = parse_config(dict(doc, observer={"kind": "ekf", "distortion": "kb4", "distortion_k": list(KB4)}))
    ekf = cfg.observer.design(cj.measure(cj.simulate_truth(cj.paper_scenario(duration=0.2))))
    assert ekf.lens is KannalaBrandt and np.allclose(ekf.coefficients, KB4)
    assert cj.EKFOptions().design(cj.measure(cj.simulate_truth(cj.paper_scenario(duration=0.2)))).lens is Pinhole


def _check(res, n_runs, each, rms):
    kb4, pin = res["estimators"]["ekf_kb4"], res["estimators"]["ekf_pinhole"]
    ratio = np.asarray(kb4["ratio_to_crlb_at"]["10"])
    assert kb4["n_nonfinite"] == 0 and kb4["n_runs"] == n_runs
    assert np.all(ratio <= each) and np.sqrt(np.mean(ratio**2)) <= rms, ratio
    # the pinhole filter on the same data: biased by many bounds (the lens is not eq 11)
    bias = np.abs(np.asarray(pin["mean_error_over_crlb_at_10"]))
    assert np.max(bias) > 10 and np.sqrt(np.mean(np.asarray(pin["ratio_to_crlb_at"]["10"]) ** 2)) > 5, pin


def test_kb4_filter_near_its_bound_and_the_pinhole_filter_biased():
    """6 runs (an RMSE ratio is then known to about ±30 % each; the RMS over the four
    intrinsics to about ±15 %)."""
    _check(ekf_lens.monte_carlo(6, seed=3, times=(10.0,)), 6, each=2.0, rms=1.5)


@pytest.mark.slow
def test_kb4_filter_at_its_bound_monte_carlo():
    """64 runs: each ratio known to about ±9 %, their RMS to about ±4.5 %."""
    _check(ekf_lens.monte_carlo(64, seed=4, times=(10.0,)), 64, each=1.3, rms=1.15)
