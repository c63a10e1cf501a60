"""Per-trajectory metrics against a direct NumPy reading of their definitions."""

import jax
import numpy as np
import pytest

import camobs_jax  # noqa: F401  (float64)
from camobs_jax._errors import CamobsInputError
from camobs_jax._metrics import STATUS_NAMES, MetricSpec, trajectory_metrics
from camobs_jax._results import RESULTS

STATUS_OK = STATUS_NAMES.index("successful")
STATUS_SOLVER_FAILED = STATUS_NAMES.index("max_steps_reached")
STATUS_NON_FINITE = STATUS_NAMES.index("non_finite")
STATUS_HUGE_ERROR = STATUS_NAMES.index("diverged")

TRUTH = np.array([710.0, 700.0, 390.0, 290.0])
TS = np.linspace(0.0, 10.0, 301)


def _run(est, out=None, ok=True, spec=MetricSpec(epsilon=0.01, settle=5.0)):
    truth = np.broadcast_to(TRUTH, est.shape)
    out = np.zeros((TS.size, 6)) if out is None else out
    result = RESULTS.successful if ok else RESULTS.max_steps_reached
    return jax.tree.map(np.asarray, trajectory_metrics(TS, est, truth, out, result, spec))


def _reference_converge_time(ts, est, truth, eps):
    inside = np.all(np.abs(est - truth) <= eps * np.abs(truth), axis=1)
    for k in range(ts.size - 1):  # inside at the last frame alone is not "staying"
        if inside[k:].all():
            return ts[k]
    return np.inf


def _decay(rate=1.0, amp=(0.3, -0.25, 0.1, 0.05)):
    return TRUTH * (1 + np.asarray(amp) * np.exp(-rate * TS)[:, None])


def test_converge_time_first_frame_that_stays_in_band():
    est = _decay()
    m = _run(est)
    # 0.3 e^{-t} <= 0.01  <=>  t >= ln 30; the first frame at or after it.
    expected = TS[np.argmax(TS >= np.log(30.0))]
    assert m.converged and m.converge_time == pytest.approx(expected)
    assert m.converge_time == _reference_converge_time(TS, est, TRUTH, 0.01)


def test_leaving_the_band_again_resets_convergence():
    est = _decay()
    est[200:210, 2] = TRUTH[2] * 1.05      # u0 leaves the 1 % band for 10 frames at t = 6.67 s
    m = _run(est)
    assert m.converge_time == pytest.approx(TS[210])
    assert m.converge_time == _reference_converge_time(TS, est, TRUTH, 0.01)


def test_never_converged_is_inf_and_not_converged():
    est = _decay(rate=0.1)                  # 0.3 e^{-1} = 11 % at the end
    m = _run(est)
    assert not m.converged and np.isinf(m.converge_time)
    assert not m.failed and m.status == STATUS_OK


def test_final_and_rms_errors_and_output_rms():
    rng = np.random.default_rng(0)
    est = TRUTH + rng.normal(0, 2.0, (TS.size, 4))
    out = rng.normal(0, 0.5, (TS.size, 6))
    out[::7, 3] = np.nan                    # unobserved rows are NaN and must be skipped
    m = _run(est, out)
    after = TS >= 5.0
    np.testing.assert_allclose(m.final_error, est[-1] - TRUTH, rtol=1e-14)
    np.testing.assert_allclose(m.rms_error, np.sqrt(np.mean((est[after] - TRUTH) ** 2, axis=0)), rtol=1e-12)
    o = out[after]
    assert m.output_rms == pytest.approx(np.sqrt(np.nanmean(o**2)), rel=1e-12)
    assert m.max_rel_error == pytest.approx(np.max(np.abs(est - TRUTH) / TRUTH), rel=1e-12)


@pytest.mark.parametrize(
    "case, status",
    [("ok", STATUS_OK), ("solver", STATUS_SOLVER_FAILED), ("nan", STATUS_NON_FINITE),
     ("huge_late", STATUS_HUGE_ERROR), ("huge_transient", STATUS_OK)],
)
def test_divergence_flags(case, status):
    est = _decay()
    ok = True
    if case == "solver":
        ok = False
    elif case == "nan":
        est[150:, 0] = np.inf
    elif case == "huge_late":
        est[250:, 0] = TRUTH[0] * 30.0      # 2900 % after the settle time
    elif case == "huge_transient":
        est[10:20, 0] = TRUTH[0] * 30.0     # before settle, then recovers
    m = _run(est, ok=ok)
    assert m.status == status
    assert bool(m.failed) == (status != STATUS_OK)
    if case == "huge_transient":
        assert m.converged and m.max_rel_error == pytest.approx(29.0)


def test_vmaps_over_trajectories():
    ests = np.stack([_decay(rate=r) for r in (0.5, 1.0, 2.0)])
    truth = np.broadcast_to(TRUTH, ests.shape)
    f = jax.vmap(lambda e, t: trajectory_metrics(TS, e, t, np.zeros((TS.size, 6)), None, MetricSpec()))
    mb = f(ests, truth)
    for i in range(3):
        mi = _run(ests[i], spec=MetricSpec())
        assert float(mb.converge_time[i]) == float(mi.converge_time)
        np.testing.assert_array_equal(np.asarray(mb.rms_error[i]), mi.rms_error)


def test_bad_spec_and_shapes_raise():
    with pytest.raises(CamobsInputError, match="epsilon"):
        MetricSpec(epsilon=0.0)
    with pytest.raises(CamobsInputError, match="settle"):
        MetricSpec(settle=-1.0)
    with pytest.raises(CamobsInputError, match="diverge"):
        MetricSpec(epsilon=0.5, diverge=0.1)
    assert MetricSpec().diverge == 0.5   # the one divergence band (50 %)
    with pytest.raises(CamobsInputError, match="estimate and truth"):
        trajectory_metrics(TS, np.zeros((TS.size, 3)), np.zeros((TS.size, 3)), np.zeros((TS.size, 6)))


def test_hold_requires_time_in_band_before_the_end():
    est = _decay(rate=0.1)
    est[-10:] = TRUTH                      # in the band only for the last 9 frame intervals (0.3 s)
    assert _run(est, spec=MetricSpec(hold=0.0)).converge_time == pytest.approx(TS[-10])
    m = _run(est, spec=MetricSpec(hold=1.0))
    assert not m.converged and np.isinf(m.converge_time)
    with pytest.raises(CamobsInputError, match="hold"):
        MetricSpec(hold=-1.0)


def test_focal_length_collapse_and_blown_up_state_count_as_failed():
    est = _decay()
    est[200:, 0] = 1e-300                  # θ1 ~ 1e300: fx reads ~0, a relative error of "only" 100 %
    m = _run(est)
    assert m.failed and m.status == STATUS_HUGE_ERROR
    est = _decay()
    state = np.zeros((TS.size, 14))
    state[100, 9] = np.inf                 # the state blew up although the intrinsics look finite
    truth = np.broadcast_to(TRUTH, est.shape)
    m = trajectory_metrics(TS, est, truth, np.zeros((TS.size, 6)), None, MetricSpec(), state)
    assert m.failed and int(m.status) == STATUS_NON_FINITE


def test_no_frame_after_settle_gives_nan_not_zero():
    est = _decay()
    m = _run(est, spec=MetricSpec(settle=float(TS[-1]) + 1.0))
    assert np.all(np.isnan(m.rms_error)) and np.isnan(m.output_rms)
