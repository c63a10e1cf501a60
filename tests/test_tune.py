"""``camobs-jax tune``: the spec's checks, the tunable-parameters protocol, the
reverse-mode gradient against central finite differences (the adjoint pitfall), and
the command end to end (its tuned.toml runs under ``simulate``)."""

import copy
import json
import pathlib
import re
import types

import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax import _tune
from camobs_jax._config import load_config, read_toml
from camobs_jax._run import traced_numbers
from camobs_jax.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Small enough to compile and run quickly: the paper's 4 points, 1 s, 2 RK4 steps per frame.
TINY = {
    "camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0},
    "motion": {"profile": "paper", "duration": 1.0, "fps": 30.0},
    "scene": {"points": [[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5], [0.1, 0.35, 4.0], [-0.2, -0.3, 3.5]]},
    "noise": {"kind": "gaussian", "std": 0.1},
    "observer": {"kind": "fang2011", "substeps": 2},
    "tune": {"scenes": "config", "noise_draws": 2, "held_out": 1, "steps": 2, "learning_rate": 0.01},
}


def _doc(**tune):
    doc = copy.deepcopy(TINY)
    doc["tune"].update(tune)
    return doc


def _toml(doc) -> str:
    return _tune.config_toml(doc)


@pytest.mark.parametrize("change,match", [
    (lambda d: d.pop("tune"), "missing \\[tune\\]"),
    (lambda d: d["tune"].update(scenes="many"), "\\[tune\\] scenes: must be a number of random scenes or \"config\""),
    (lambda d: d["tune"].update(scenes=0), "\\[tune\\] scenes: must be >= 1"),
    (lambda d: d["tune"].update(scenes=4), "\\[tune\\] scenes: random training scenes need a random \\[scene\\]"),
    (lambda d: d["tune"].update(settle=1.0), "\\[tune\\] settle: .* must be before the end of the run"),
    (lambda d: d["tune"].update(steps=-1), "\\[tune\\] steps: must be >= 0"),
    (lambda d: d["tune"].update(learning_rate=0.0), "\\[tune\\] learning_rate: must be > 0"),
    (lambda d: d["tune"].update(time_weight="late"), "\\[tune\\] time_weight: must be one of"),
    (lambda d: d["tune"].update(lr=0.1), "\\[tune\\] lr: unknown key"),
    (lambda d: d["tune"].update(weights={"fx": -1.0}), "\\[tune.weights\\] fx: must be >= 0"),
    (lambda d: d["tune"].update(weights={"fx": 0, "fy": 0, "u0": 0, "v0": 0}),
     "\\[tune.weights\\] at least one weight must be > 0"),
    (lambda d: d["tune"].update(weights={"f": 1.0}), "\\[tune.weights\\] f: unknown key"),
    (lambda d: d["observer"].update(driver="diffrax"), "\\[observer\\] driver: tune differentiates through the scan"),
    (lambda d: d["noise"].update(std=-1.0), "\\[noise\\] std: must be >= 0"),
])
def test_bad_specs_name_table_and_key(change, match):
    doc = _doc()
    change(doc)
    with pytest.raises(cj.CamobsInputError, match=match):
        _tune.parse_tune_spec(doc)


def test_spec_defaults_and_config_scene():
    spec = _tune.parse_tune_spec(_doc())
    assert spec.tune.config_scene and spec.tune.noise_draws == 2 and spec.tune.time_weight == "ramp"
    doc = _doc()
    doc["scene"] = {"n_points": 4}
    del doc["tune"]["scenes"]
    assert _tune.parse_tune_spec(doc).tune.scenes == 8


def test_time_weights():
    ts = jnp.linspace(0.0, 2.0, 21)
    for kind in ("ramp", "window"):
        w = np.asarray(_tune.time_weights(ts, 0.5, kind))
        assert np.isclose(w.sum(), 1.0) and np.all(w[np.asarray(ts) < 0.5] == 0) and np.all(np.diff(w) >= 0)
    assert np.allclose(np.asarray(_tune.time_weights(ts, 0.5, "window"))[5:], 1 / 16)


def test_lambda_factor_is_spd_and_round_trips():
    rng = np.random.default_rng(3)
    for _ in range(5):
        lam = np.asarray(cj._estimators._fang2011.lambda_from_factor(rng.normal(size=6) - 5, rng.normal(size=15)))
        assert np.array_equal(lam, lam.T) and np.linalg.eigvalsh(lam).min() > 0
    fake = types.SimpleNamespace(n_points=4)
    opts = cj.Fang2011Options(gains=cj._estimators.ExplicitGains(k_param=np.array([2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3])),
                              gain_scale=3.0)
    params = opts.tunable(fake)
    assert set(params) == {"log_k_output", "lambda_log_diag", "lambda_lower"} and params["lambda_lower"].shape == (15,)
    back = opts.with_tunable(params)
    assert back.gains.TAG == "explicit" and back.gain_scale == 1.0
    a, b = opts.design(fake), back.design(fake)
    assert np.allclose(a.gain, b.gain, rtol=1e-12, atol=0) and np.allclose(a.k_output, b.k_output, rtol=1e-14)


def test_rls_and_ekf_parameters():
    rls = cj.FilteredLSOptions(k_filter=3.0, prior_seconds=0.1, forgetting=0.0)
    p = rls.tunable(None)
    assert set(p) == {"log_k_filter", "log_forgetting", "log_prior_seconds"}
    back = rls.with_tunable(p)
    assert np.isclose(back.k_filter, 3.0) and np.isclose(back.prior_seconds, 0.1)
    assert np.isclose(back.forgetting, cj._estimators._rls.FORGETTING_START)   # a log cannot start at 0
    ekf = cj.EKFOptions()
    assert set(ekf.tunable(None)) == {"log_pixel_std"}                           # no gyro noise, no walk
    ekf = cj.EKFOptions(gyro_std=1e-3, intrinsics_walk=np.array([1.0, 0.0, 0.0, 2.0]))
    p = ekf.tunable(None)
    assert set(p) == {"log_pixel_std", "log_gyro_std", "log_intrinsics_walk"}
    p = dict(p, log_intrinsics_walk=p["log_intrinsics_walk"] + 1.0)
    back = ekf.with_tunable(p)
    assert np.allclose(np.asarray(back.intrinsics_walk), np.e * np.array([1.0, 0.0, 0.0, 2.0]))   # zeros stay 0
    assert np.isclose(back.gyro_std, 1e-3) and np.isclose(back.pixel_std, ekf.pixel_std)


def _gradient_check(doc, n_dirs=3, h=1e-5):
    spec = _tune.parse_tune_spec(doc)
    cfg = traced_numbers(spec.config)
    train, _ = _tune.run_keys(spec)
    p0 = _tune.initial_parameters(spec, train[0][0], train[1][0])
    (loss, _), grad = _tune.loss_and_grad(p0, cfg, spec.tune, *train)
    assert np.isfinite(float(loss)) and float(loss) > 0
    rng = np.random.default_rng(0)
    errors = []
    for i in range(n_dirs):
        d = {k: jnp.asarray(rng.normal(size=np.shape(v))) for k, v in p0.items()}
        if i == 0:   # the output gains alone
            d = {k: v if k.startswith("log_k") else jnp.zeros_like(v) for k, v in d.items()}
        shift = lambda s: {k: p0[k] + s * d[k] for k in p0}
        lp = float(_tune.loss_and_grad(shift(h), cfg, spec.tune, *train)[0][0])
        lm = float(_tune.loss_and_grad(shift(-h), cfg, spec.tune, *train)[0][0])
        fd = (lp - lm) / (2 * h)
        ad = float(sum(jnp.vdot(grad[k], d[k]) for k in p0))
        errors.append(abs(ad - fd) / max(abs(fd), 1e-300))
    return errors


def test_reverse_mode_gradient_matches_central_differences():
    errors = _gradient_check(_doc())
    assert max(errors) < 1e-5, errors


@pytest.mark.slow
@pytest.mark.parametrize("observer", [{"kind": "filtered-ls", "substeps": 2, "forgetting": 0.1},
                                      {"kind": "ekf", "gyro_std": 1e-3, "intrinsics_walk": [1.0, 1.0, 0.5, 0.5]}])
def test_reverse_mode_gradient_other_kinds(observer):
    doc = _doc()
    doc["observer"] = observer
    errors = _gradient_check(doc)
    assert max(errors) < 1e-5, errors


def test_adam_steps_do_not_depend_on_the_loss_scale():
    # Adam's eps (1e-8) is absolute: on a loss ~1e-9 (an accurate estimator's squared relative
    # error) its steps had shrunk ~1000x and the tuner did not move. Weights scale L linearly.
    # (only the traced weights differ from _doc(): the compiled loss of the tests above is reused)
    results = [cj.tune(_tune.parse_tune_spec(_doc(weights={n: w for n in "fx fy u0 v0".split()})),
                       progress=False) for w in (1.0, 1e-9)]
    big, small = results[0].losses, results[1].losses
    assert abs(big[-1] - big[0]) > 1e-3 * big[0]            # the steps change the loss
    assert np.allclose(small, 1e-9 * big, rtol=1e-6)         # the same steps at 1e-9 x the loss


def test_cli_tune_writes_a_runnable_config(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(_toml(_doc()))
    out = tmp_path / "out"
    assert main(["tune", str(spec), "--out", str(out), "--no-progress"]) == 0
    assert "held-out loss" in capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    assert len(rep["loss_per_step"]) == 3 and rep["train_runs"] == 2 and rep["held_out_runs"] == 2
    assert rep["train"]["before"] == rep["loss_per_step"][0]
    assert rep["train"]["after"] == min(rep["loss_per_step"]) <= rep["train"]["before"]
    for part in ("train", "held_out"):
        assert np.isfinite(rep[part]["before"]) and np.isfinite(rep[part]["after"])
    assert (out / "tune.png").stat().st_size > 10_000
    cfg = load_config(out / "tuned.toml")
    assert cfg.observer.gains.TAG == "explicit" and np.shape(cfg.observer.gains.lambda_matrix) == (6, 6)
    assert "tune" not in read_toml(out / "tuned.toml")
    k = np.exp(np.asarray(rep["tuned_params"]["log_k_output"]))
    assert np.allclose(cfg.observer.gains.k_output, k, rtol=1e-12)
    assert main(["simulate", str(out / "tuned.toml"), "--out", str(tmp_path / "x.npz")]) in (0, 1)
    run = np.load(tmp_path / "x.npz")
    assert run["intrinsics_hat"].shape == (31, 4) and np.all(np.isfinite(run["intrinsics_hat"]))


def test_cli_tune_bad_spec_exits_2(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(_toml(_doc(settle=5.0)))
    assert main(["tune", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert "camobs-jax tune: error: [tune] settle" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_the_tune_page_lists_every_tune_key():
    page = (ROOT / "docs" / "tutorials" / "tune.md").read_text()
    section = page.split("| key | meaning", 1)[1]
    keys = re.findall(r"^\| `([a-z_.]+)` \|", section, flags=re.M)
    assert keys == list(_tune.TUNE_KEYS), keys
