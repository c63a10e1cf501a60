"""Robust online estimation: the pixel EKF's per-track innovation gate (Mahalanobis,
χ² with 2 dof) and track dropping, and the paper observer's gate on its output
error. Outliers are tracks on an independently moving object: extra points whose
pixels drift away at a constant rate after t = 1 s."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._estimators._ekf import chi2_2dof_threshold
from camobs_jax._estimators._fang2011 import track_output_error

from .helpers import PAPER_GUESS, PAPER_K, PAPER_POINTS

SIGMA = 0.316
# the paper's four points plus two more; the extra two become the outliers
POINTS = PAPER_POINTS + [[0.25, 0.15, 3.2], [-0.1, -0.2, 2.8]]
DRIFT_START = 1.0
DRIFTS = {4: (30.0, -20.0), 5: (-25.0, 35.0)}     # px/s


def _drifting(meas, drifts=DRIFTS, start=DRIFT_START):
    """The recording with tracks ``drifts`` moving off by a constant rate from ``start``
    (lost, as a tracker would lose them, once they leave the image)."""
    ts = np.asarray(meas.ts)
    px = np.array(meas.pixels)
    for i, rate in drifts.items():
        px[:, i] += np.clip(ts - start, 0, None)[:, None] * np.asarray(rate)[None, :]
    w, h = meas.image_size
    inside = (px[..., 0] >= 0) & (px[..., 0] <= w) & (px[..., 1] >= 0) & (px[..., 1] <= h)
    return eqx.tree_at(lambda m: (m.pixels, m.mask), meas, (jnp.asarray(px), meas.mask & jnp.asarray(inside)))


@pytest.fixture(scope="module")
def guess():
    return jnp.asarray(PAPER_GUESS)


@pytest.fixture(scope="module")
def truth():
    return cj.simulate_truth(cj.paper_scenario(POINTS, duration=10.0))


@pytest.fixture(scope="module")
def noisy(truth):
    clean = cj.measure(truth, jax.random.PRNGKey(3), pixel_noise=cj.GaussianNoise(SIGMA))
    return clean, _drifting(clean)


def _ekf_run(meas, guess, gate_probability, method="scan"):
    """One configuration for every EKF run here (gate_probability is an array leaf,
    so gated and ungated runs share one compilation)."""
    ekf = cj.PixelEKF(pixel_std=SIGMA, gate_probability=gate_probability)
    return cj.solve_observer(ekf, meas, guess, method=method, substeps=1, interpolation="quadratic",
                             save_state=True, throw=False)


@pytest.fixture(scope="module")
def ekf_runs(noisy, guess):
    clean, bad = noisy
    return {(data, gate): _ekf_run(meas, guess, p)
            for data, meas in (("clean", clean), ("outliers", bad)) for gate, p in (("gate", 0.999), ("off", 0.0))}


def _rel_err(sol):
    return np.abs(np.asarray(sol.intrinsics[-1]) - PAPER_K) / PAPER_K


def test_ekf_gate_drops_drifting_tracks_and_keeps_the_estimate(ekf_runs):
    """σ = 0.316 px, two of six tracks drift off at 36 and 43 px/s from 1 s. Gated:
    within 1 % at 10 s, close to the clean run, and exactly the two outliers dropped,
    soon after they start to move. Ungated: tens of percent off (measured: fy 15 %,
    u0 55 %, v0 76 %)."""
    gated, off = ekf_runs[("outliers", "gate")], ekf_runs[("outliers", "off")]
    clean = ekf_runs[("clean", "gate")]
    assert bool(gated.successful)
    assert np.all(_rel_err(gated) < 0.01), _rel_err(gated)
    # the clean run uses all six tracks, the gated one four after ~1.2 s: its std is the scale
    std = np.asarray(gated.std[-1])
    diff = np.abs(np.asarray(gated.intrinsics[-1]) - np.asarray(clean.intrinsics[-1]))
    assert np.all(diff < 3 * std), (diff, std)
    dropped = np.asarray(gated.dropped)
    np.testing.assert_array_equal(dropped[-1], [False, False, False, False, True, True])
    first = np.argmax(dropped, axis=0)[4:]
    t_drop = np.asarray(gated.ts)[first]
    assert np.all(t_drop > DRIFT_START) and np.all(t_drop < DRIFT_START + 0.5), t_drop
    # once dropped, a track stays dropped; ungated, nothing is dropped and the drift wins
    assert np.all(np.diff(dropped.astype(int), axis=0) >= 0)
    assert not np.any(np.asarray(off.dropped))
    assert np.max(_rel_err(off)) > 0.2, _rel_err(off)
    assert np.max(_rel_err(off)) > 20 * np.max(_rel_err(gated))
    # and says so: its innovations are far above the noise it was told (PixelEKF.explains)
    assert cj.result_name(off.result) == "model_mismatch"


def test_ekf_gate_on_clean_data_drops_nothing_and_barely_moves_the_estimate(ekf_runs):
    """At p = 0.999 a consistent track fails a frame with probability 1e-3: a few
    rejections, no drop, and the estimate moves by a small fraction of its std
    (measured over 100 runs of 10 s: median 0.05 std, max 0.31)."""
    gated, off = ekf_runs[("clean", "gate")], ekf_runs[("clean", "off")]
    assert bool(gated.successful) and bool(off.successful)
    assert not np.any(np.asarray(gated.dropped))
    fails = np.asarray(gated.estimator_state.fails)
    rejected = int(np.sum(fails > 0))
    assert 1 <= rejected < 0.01 * fails[1:].size, rejected   # the gate did act (this seed)
    assert np.max(fails) < cj.PixelEKF(pixel_std=SIGMA).drop_after
    change = np.abs(np.asarray(gated.intrinsics[-1]) - np.asarray(off.intrinsics[-1])) / np.asarray(off.std[-1])
    assert np.all(change < 0.25), change
    assert np.max(change) > 0                                 # and it did change something
    assert np.all(_rel_err(gated) < 0.01)


def test_ekf_gated_diffrax_equals_scan(ekf_runs, noisy, guess):
    """Both drivers carry the gate's counters in the state: same decisions, same numbers."""
    scan = ekf_runs[("outliers", "gate")]
    ref = _ekf_run(noisy[1], guess, 0.999, method="diffrax")
    a, b = ref.estimator_state, scan.estimator_state
    for name in ("mean", "cov", "fails"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert np.max(np.abs(x - y)) <= 1e-12 * max(np.max(np.abs(y)), 1.0), name
    np.testing.assert_array_equal(np.asarray(ref.dropped), np.asarray(scan.dropped))
    assert np.any(np.asarray(scan.dropped))
    assert float(np.max(np.abs(np.asarray(ref.std) - np.asarray(scan.std)) / np.asarray(scan.std))) < 1e-12


def test_ekf_gate_statistic_is_the_mahalanobis_distance(rng):
    """d² = νᵀ S⁻¹ ν with S = P_ii + σ² I per track, against NumPy; the threshold is
    the χ²(2) quantile (its CDF is 1 - exp(-x/2)); untested tracks do not count."""
    n = 3
    ekf = cj.PixelEKF(pixel_std=0.4, gate_probability=0.99)
    a = rng.normal(size=(2 * n + 4, 2 * n + 4))
    state = cj.EKFState(jnp.asarray(rng.normal(size=2 * n + 4)), jnp.asarray(a @ a.T), jnp.ones(n),
                        jnp.zeros(n), jnp.asarray([0.0, 0.0, 1.0]), jnp.zeros(2))
    pixels = jnp.asarray(rng.normal(size=(n, 2)) * 3)
    mask = jnp.asarray([True, False, True])
    d2, tested, passed = ekf.gate(state, pixels, mask)
    for i in (0, 2):
        nu = np.asarray(pixels[i]) - np.asarray(state.mean[2 * i : 2 * i + 2])
        s = a @ a.T
        s_i = s[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] + 0.16 * np.eye(2)
        np.testing.assert_allclose(d2[i], nu @ np.linalg.solve(s_i, nu), rtol=1e-12)
    np.testing.assert_array_equal(tested, [True, False, False])       # missing; dropped
    thr = float(chi2_2dof_threshold(0.99))
    np.testing.assert_allclose(1 - np.exp(-thr / 2), 0.99, rtol=1e-14)
    assert bool(passed[0]) == bool(d2[0] <= thr)
    assert float(chi2_2dof_threshold(0.0)) == np.inf


# ---------------------------------------------------------------------------------
# The paper observer's gate on |e|


@pytest.fixture(scope="module")
def fang_runs(truth, guess):
    clean = cj.measure(truth)
    one = {5: DRIFTS[4]}
    obs = eqx.filter_jit(cj.gramian_observer)(clean, guess)   # one compilation, not op by op
    gated = cj.GatedFang2011Observer(obs, 0.5)

    def run(est, meas):
        return cj.solve_observer(est, meas, guess, method="scan")

    return dict(plain_clean=run(obs, clean), plain_bad=run(obs, _drifting(clean, one)),
                gated_clean=run(gated, clean), gated_bad=run(gated, _drifting(clean, one)),
                gated_bad_first=run(gated, _drifting(clean, {0: DRIFTS[4]})))


def test_fang_gate_excludes_a_drifting_track(fang_runs):
    """Noise-free, one of six tracks drifts at 36 px/s from 1 s. The plain observer is
    pulled far off (measured: fx 56 %, fy 122 %); with a 0.5 px gate on |e| the track
    is dropped within a fraction of a second and the estimate is the clean run's.
    (Consistent tracks stay below 0.04 px from the paper's guess on.)"""
    runs = fang_runs
    ref = np.asarray(runs["plain_clean"].intrinsics[-1])
    assert np.max(_rel_err(runs["plain_clean"])) < 0.01
    assert np.max(_rel_err(runs["plain_bad"])) > 0.2, _rel_err(runs["plain_bad"])
    for name, bad in (("gated_bad", 5), ("gated_bad_first", 0)):
        sol = runs[name]
        assert bool(sol.successful), name
        dropped = np.asarray(sol.dropped)
        np.testing.assert_array_equal(dropped[-1], np.arange(6) == bad)
        t_drop = float(np.asarray(sol.ts)[np.argmax(dropped[:, bad])])
        assert DRIFT_START < t_drop < DRIFT_START + 0.5, (name, t_drop)
    sol = runs["gated_bad"]
    assert np.max(_rel_err(sol)) < 0.01, _rel_err(sol)
    np.testing.assert_allclose(np.asarray(sol.intrinsics[-1]), ref, rtol=1e-3)
    # Point 1, the reference of every row of y, drifting: the median-referenced |e|
    # singles it out. The one frame interval of drift before the first test kicks θ̂
    # through all rows, and without point 1 the observer converges more slowly (with
    # point 1 merely lost from 1 s, no outlier, it is 5.9 % off at 10 s, measured), so
    # only "far better than ungated" holds here: 4.5 % against 125 % (measured).
    assert np.max(_rel_err(runs["gated_bad_first"])) < 0.1, _rel_err(runs["gated_bad_first"])
    # on clean data the gate never acts: the same numbers as the plain observer
    assert not np.any(np.asarray(runs["gated_clean"].dropped))
    np.testing.assert_allclose(np.asarray(runs["gated_clean"].state), np.asarray(runs["plain_clean"].state),
                               rtol=1e-12, atol=1e-12)


def test_fang_output_error_is_referenced_to_the_median_track():
    """A consistent set of tracks has |e| = 0 whichever is point 1; an outlying point 1
    shows only in its own |e|."""
    y_hat = jnp.asarray([1.0, 2.0, -3.0, 0.5, 4.0, -1.0])             # points 2..4 relative to 1
    p1 = jnp.asarray([10.0, 20.0])
    pixels = jnp.concatenate([p1[None], p1[None] + y_hat.reshape(3, 2)])
    every = jnp.ones(4, bool)
    np.testing.assert_allclose(track_output_error(y_hat, pixels, every), 0.0, atol=1e-14)
    moved = pixels.at[0].add(jnp.asarray([3.0, 4.0]))
    np.testing.assert_allclose(track_output_error(y_hat, moved, every), [5.0, 0.0, 0.0, 0.0], atol=1e-14)
    some = jnp.asarray([True, True, False, True])
    e = np.asarray(track_output_error(y_hat, moved, some))
    assert np.isnan(e[2]) and e[0] > 4


def test_fang_without_gate_is_the_plain_observer():
    """No ``gate_px``: the design is the plain observer (no discrete update, the
    drivers' plain ODE path, so its results are unchanged); with it, the wrapper."""
    cfg = _config({"kind": "fang2011", "gains": "example"})
    rec = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=0.5)).recording()
    est = cfg.observer.design(rec)
    assert type(est) is cj.Fang2011Observer and not est.has_update
    gated = _config({"kind": "fang2011", "gains": "example", "gate_px": 2.0, "drop_after": 3}).observer.design(rec)
    assert isinstance(gated, cj.GatedFang2011Observer) and gated.has_update and gated.drop_after == 3
    np.testing.assert_array_equal(gated.gain, est.gain)


# ---------------------------------------------------------------------------------
# Options


def _config(observer):
    from camobs_jax._config import parse_config

    return parse_config({"camera": dict(fx=710.0, fy=700.0, u0=390.0, v0=290.0, width=780, height=582),
                         "motion": {"profile": "paper", "duration": 1.0},
                         "scene": {"points": PAPER_POINTS},
                         "noise": {"kind": "gaussian", "std": SIGMA},
                         "observer": observer})


def test_gate_options_are_validated_and_reach_the_estimators():
    for bad, match in [({"kind": "ekf", "gate_probability": 1.0}, r"\[observer\] gate_probability: must be < 1"),
                       ({"kind": "ekf", "gate_probability": -0.1}, r"\[observer\] gate_probability: must be >= 0"),
                       ({"kind": "ekf", "gate_probability": "high"}, r"\[observer\] gate_probability"),
                       ({"kind": "ekf", "drop_after": -1}, r"\[observer\] drop_after: must be >= 0"),
                       ({"kind": "ekf", "drop_after": 2.5}, r"\[observer\] drop_after: must be an integer"),
                       ({"kind": "fang2011", "gate_px": 0.0}, r"\[observer\] gate_px: must be > 0"),
                       ({"kind": "fang2011", "gate_px": -1.0}, r"\[observer\] gate_px: must be > 0"),
                       ({"kind": "fang2011", "gate_px": 1.0, "drop_after": -2}, r"\[observer\] drop_after"),
                       ({"kind": "filtered-ls", "gate_px": 1.0}, r"\[observer\] gate_px: unknown key")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            _config(bad)
    for kw, match in [(dict(gate_probability=1.0), "gate_probability must be < 1"),
                      (dict(gate_probability=-0.5), "gate_probability must be >= 0"),
                      (dict(gate_probability=float("nan")), "gate_probability must be finite"),
                      (dict(drop_after=-1), "drop_after must be >= 0")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            cj.PixelEKF(pixel_std=SIGMA, **kw)
    obs = cj.Fang2011Observer.diagonal(jnp.full(6, 20.0), jnp.full(6, 1e-3))
    for gate, match in [(0.0, "gate_px must be > 0"), (float("inf"), "gate_px must be finite")]:
        with pytest.raises(cj.CamobsInputError, match=match):
            cj.GatedFang2011Observer(obs, gate)
    with pytest.raises(cj.CamobsInputError, match="drop_after must be >= 0"):
        cj.GatedFang2011Observer(obs, 1.0, -3)
    # defaults, and the config's values reach the filter
    opts = _config({"kind": "ekf"}).observer
    assert opts.gate_probability == 0.999 and opts.drop_after == 5
    assert _config({"kind": "fang2011"}).observer.gate_px is None
    rec = cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=0.5)).recording()
    ekf = dataclasses.replace(opts, gate_probability=0.99, drop_after=2).design(rec)
    assert float(ekf.gate_probability) == 0.99 and ekf.drop_after == 2
