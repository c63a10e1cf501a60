"""`simulate` against a plain NumPy RK4 of eqs 16-18 written out term by term."""

import pathlib

import numpy as np

from camobs_jax.cli import main

from ._numpy_rk4 import rk4_frames, sample

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _eq16_18(xhat, px, py, w, k):
    """X̂' = α(X̂, Y) ω + β(X̂, Y, ω), 1-based indices as printed (eq 18 typo fixed)."""
    n = px.shape[0]
    X = np.concatenate([[np.nan], xhat])  # X[j] is x̂_j
    K = np.concatenate([[np.nan], k])
    y = np.full(2 * n - 1, np.nan)
    for i in range(2, n + 1):
        y[2 * i - 3] = px[i - 1] - px[0]
        y[2 * i - 2] = py[i - 1] - py[0]
    e = np.full(2 * n - 1, np.nan)
    e[1:] = y[1:] - X[1 : 2 * n - 1]
    pxi = lambda i: px[i - 1]
    pyi = lambda i: py[i - 1]
    prod = lambda i: pxi(i) * pyi(i) - px[0] * py[0]
    N = n
    alpha = np.zeros((2 * N + 5, 3))
    beta = np.zeros(2 * N + 5)
    for i in range(2, N + 1):
        alpha[2 * i - 3, 1] = prod(i) * X[2 * N + 2] - y[2 * i - 3] * X[2 * N + 4] - y[2 * i - 2] * X[2 * N + 3]
        alpha[2 * i - 3, 2] = -y[2 * i - 3] * X[2 * N - 1] * (pxi(i) + px[0]) + 2 * y[2 * i - 3] * X[2 * N]
        alpha[2 * i - 2, 1] = (pyi(i) + py[0]) * y[2 * i - 2] * X[2 * N + 2] - 2 * y[2 * i - 2] * X[2 * N + 4]
        alpha[2 * i - 2, 2] = -prod(i) * X[2 * N - 1] + y[2 * i - 2] * X[2 * N] + y[2 * i - 3] * X[2 * N + 1]
        beta[2 * i - 3] = K[2 * i - 3] * e[2 * i - 3]
        beta[2 * i - 2] = K[2 * i - 2] * e[2 * i - 2]
    js = range(2, N + 1)
    wx, wy = w
    beta[2 * N - 1] = K[2 * N - 1] * wy * sum(
        -y[2 * j - 3] * (pxi(j) + px[0]) * e[2 * j - 3] - prod(j) * e[2 * j - 2] for j in js)
    beta[2 * N] = K[2 * N] * wy * sum(2 * y[2 * j - 3] * e[2 * j - 3] + y[2 * j - 2] * e[2 * j - 2] for j in js)
    beta[2 * N + 1] = K[2 * N + 1] * wy * sum(y[2 * j - 3] * e[2 * j - 2] for j in js)
    beta[2 * N + 2] = K[2 * N + 2] * wx * sum(
        prod(j) * e[2 * j - 3] + (pyi(j) + py[0]) * y[2 * j - 2] * e[2 * j - 2] for j in js)
    beta[2 * N + 3] = K[2 * N + 3] * wx * sum(-y[2 * j - 2] * e[2 * j - 3] for j in js)
    beta[2 * N + 4] = K[2 * N + 4] * wx * sum(-y[2 * j - 3] * e[2 * j - 3] - 2 * y[2 * j - 2] * e[2 * j - 2] for j in js)
    return (alpha[1:, 1] * wx + alpha[1:, 2] * wy + beta[1:])


def _numpy_rk4(ts, pixels, omega, x0, k, substeps=10):
    def f(t, x):
        p = sample(ts, pixels, t)
        return _eq16_18(x, p[:, 0], p[:, 1], sample(ts, omega, t), k)

    return rk4_frames(ts, f, x0, substeps)


def test_simulate_matches_numpy_rk4_of_eqs_16_18(tmp_path):
    """``camobs-jax simulate`` with the paper's diagonal gain form (the example gains,
    the diffrax driver) against eqs 16-18 transcribed term by term into NumPy."""
    text = (ROOT / "examples" / "paper_noise_off.toml").read_text().replace(
        'kind = "ekf"', 'kind = "fang2011"').replace(
        'pixel_std = 0.316', 'driver = "diffrax"\nk_output = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]\n'
        'k_param = [2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]')
    (tmp_path / "c.toml").write_text(text)
    out = tmp_path / "run.npz"
    # Exit 1: the example gains end 30 % off the truth (simulate's status is off_truth);
    # the estimator itself reports no failure.
    assert main(["simulate", str(tmp_path / "c.toml"), "--out", str(out)]) == 1
    d = np.load(out)
    assert str(d["result"]) == "successful" and str(d["status"]) == "off_truth"
    ts, pixels, omega = d["t"], d["pixels"], d["omega"][:, :2]
    assert d["state_hat"].shape == (301, 12) and d["intrinsics_hat"].shape == (301, 4)
    guess = np.array([500.0, 510.0, 400.0, 300.0])
    fx, fy, u0, v0 = guess
    theta0 = np.array([1 / fx, u0 / fx, v0 / fx, 1 / fy, u0 / fy, v0 / fy])
    y0 = (pixels[0, 1:] - pixels[0, 0]).reshape(-1)
    k = np.concatenate([np.full(6, 20.0), [2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]])
    ref = _numpy_rk4(ts, pixels, omega, np.concatenate([y0, theta0]), k)
    theta_hat = d["state_hat"][:, -6:]
    # the observer moved: θ̂ is not just its initial value
    assert np.max(np.abs(theta_hat[-1] - theta0) / np.abs(theta0)) > 1e-3
    np.testing.assert_allclose(theta_hat, ref[:, -6:], rtol=1e-6)
    np.testing.assert_allclose(d["state_hat"][:, :6], ref[:, :6], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(d["intrinsics_true"][0], [710, 700, 390, 290])
