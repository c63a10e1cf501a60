"""Inputs that used to pass silently now give a status a user can act on, or an
error before any compute (issue: honest results and sanity checks for real data)."""

import json
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._config import parse_config
from camobs_jax._estimate import implausible_reason, plausibility, settling
from camobs_jax._estimators import ExplicitGains, Fang2011Options
from camobs_jax.cli import main
from camobs_jax.sweeps import parse_sweep

from .helpers import PAPER_GUESS, PAPER_K, PAPER_POINTS
from .test_io import scene_arrays


@pytest.fixture(scope="module")
def paper_file(tmp_path_factory):
    t, om, px = scene_arrays(PAPER_POINTS, duration=5.0, key=1, pixel_std=0.2)
    d = tmp_path_factory.mktemp("honest")
    cj.save_tracks(d / "rad.npz", cj.recording_from_arrays(t, om[:, :2], px, (780, 582)))
    cj.save_tracks(d / "deg.npz", cj.recording_from_arrays(t, np.degrees(om[:, :2]), px, (780, 582)))
    return d


def _estimate(argv, tmp_path):
    out = tmp_path / "r.json"
    rc = main(["estimate", *argv, "--out", str(out)])
    return rc, json.loads(out.read_text()) if out.exists() else None


def test_gyro_in_degrees_is_a_mismatch_that_names_the_unit(paper_file, tmp_path):
    # the linear loss: the point is the diagnosis of the units, not robustness (test_robust)
    rc, res = _estimate([str(paper_file / "deg.npz"), "--method", "batch", "--loss", "linear"], tmp_path)
    assert rc == 1 and res["status"] == "model_mismatch"
    assert res["likely_causes"][0]["name"] == "units or frame rate"
    assert "gyro in deg/s" in res["likely_causes"][0]["detail"] and "rad/s" in res["message"]
    rc, res = _estimate([str(paper_file / "rad.npz"), "--method", "batch", "--loss", "linear"], tmp_path)
    assert rc == 0 and res["status"] == "successful"
    np.testing.assert_allclose([res["fx"], res["fy"]], PAPER_K[:2], rtol=0.01)


def test_adequacy_when_every_track_is_left_out():
    """A filter whose gate dropped every track (the EKF on swapped gyro axes) is a
    mismatch that says so, with a finite noise and ratio, not NaN."""
    from camobs_jax._adequacy import adequacy

    rng = np.random.default_rng(0)
    mask = np.ones((40, 6), bool)
    e = rng.normal(0, 0.3, (40, 6, 2)) + 30 * np.sin(np.linspace(0, 3, 40))[:, None, None]
    ad = adequacy(e, mask, n_params=4 + 12, rejected=np.ones(6, bool))
    assert ad.status == "model_mismatch" and np.isfinite(ad.noise_std) and ad.ratio > 10
    assert any("every track was left out" in r for r in ad.reasons)
    ok = adequacy(rng.normal(0, 0.3, (40, 6, 2)), mask, n_params=16)
    assert ok.status == "successful" and 0.8 < ok.ratio < 1.25


def test_plausibility_and_settling_definitions():
    size = (780, 582)
    assert plausibility([710, 700, 390, 290], size) == "successful"
    for bad in ([710, 402 * 0.05, 390, 290], [710, 4295 * 20, 390, 290], [710, 700, -5, 290], [-0.035, 700, 390, 290]):
        assert plausibility(bad, size) == "implausible", bad
    assert plausibility([710, np.nan, 390, 290], size) == "non_finite"
    assert implausible_reason([710, 700, 390, 290], size) == ""
    why = implausible_reason([710, -700, 390, 700], size)   # a flipped gyro sign: a negative focal length
    assert "fy = -700 is not positive" in why and "imu" in why and "v0 = 700 px is outside the image" in why
    ts = np.linspace(0, 10, 301)
    k0 = np.array([500.0, 510.0, 400.0, 300.0])
    settled = PAPER_K + (k0 - PAPER_K) * np.exp(-2 * ts)[:, None]
    assert settling(ts, settled, k0) == "successful"
    assert settling(ts, np.broadcast_to(k0, settled.shape), k0) == "not_converged"   # never moved
    wandering = settled * (1 + 0.05 * np.sin(3 * ts))[:, None]
    assert settling(ts, wandering, k0) == "not_converged"


def test_an_estimate_that_never_moves_is_not_converged(paper_file):
    rec = cj.load_tracks(paper_file / "rad.npz")
    frozen = Fang2011Options(gains=ExplicitGains(k_param=np.full(6, 1e-300)))
    res = cj.estimate(rec, "fang2011", initial=PAPER_GUESS, options=frozen)
    assert res.status == "not_converged" and not res.successful
    np.testing.assert_allclose(res.intrinsics, PAPER_GUESS, rtol=1e-9)


def test_tracks_outside_the_image_are_an_error(paper_file, tmp_path):
    with pytest.raises(cj.CamobsInputError, match=r"outside the 400x300 image.*image_size="):
        cj.load_tracks(paper_file / "rad.npz", image_size=(400, 300))
    rc = main(["estimate", str(paper_file / "rad.npz"), "--image-size", "400", "300", "--out",
               str(tmp_path / "x.json")])
    assert rc == 2 and not (tmp_path / "x.json").exists()


def test_a_guess_of_the_wrong_length_is_an_error(paper_file):
    rec = cj.load_tracks(paper_file / "rad.npz")
    with pytest.raises(cj.CamobsInputError, match=r"initial_intrinsics must be \[fx, fy, u0, v0\]"):
        cj.solve_observer(cj.gramian_observer(rec, PAPER_GUESS), rec, jnp.asarray(PAPER_GUESS[:3]))
    with pytest.raises(cj.CamobsInputError, match="initial= must be 4 finite values"):
        cj.estimate(rec, "observer", initial=[500.0, 510.0, 400.0])


BASE = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0}, "scene": {"points": PAPER_POINTS}}


@pytest.mark.parametrize("table,extra,match", [
    ("observer", {"gains": "gramian", "k_param": [1.0] * 6}, r"\[observer\] k_param: not a key of gains = 'gramian'"),
    ("observer", {"k": 10.0, "k_output": [10.0] * 6}, r"\[observer\] k: give k .* or k_output .*, not both"),
    ("noise", {"kind": "off", "std": 0.3}, r"\[noise\] std: unknown key for 'off'"),
    ("noise", {"kind": "paper", "std": 0.3}, r"\[noise\] std: unknown key for 'paper'"),
    ("observer", {"kind": "filtered-ls", "rate": 2.0}, r"\[observer\] rate: unknown key for 'filtered-ls'"),
])
def test_keys_that_would_be_ignored_are_errors(table, extra, match):
    doc = dict(BASE, **{table: extra})
    with pytest.raises(cj.CamobsInputError, match=match):
        parse_config(doc)


def test_a_sweep_needs_its_trajectories():
    with pytest.raises(cj.CamobsInputError, match=r"\[sweep\] is missing required key 'trajectories'"):
        parse_sweep(dict(BASE, sweep={"axes": {"noise.seed": [1, 2]}}))


def test_bad_out_paths_fail_before_any_compute(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(pathlib.Path("examples/paper_noise_off.toml").read_text())
    (tmp_path / "folder").mkdir()
    for out, msg in ((tmp_path / "folder", "is a folder"), (cfg / "run.npz", "is a file, not a folder")):
        rc = main(["simulate", str(cfg), "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err, err
        rc = main(["estimate", "nope.npz", "--out", str(out)])
        assert rc == 2 and msg in capsys.readouterr().err   # before the (missing) input is even read


def test_version_everywhere(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and cj.__version__ in capsys.readouterr().out
    cfg = tmp_path / "c.toml"
    cfg.write_text(pathlib.Path("examples/paper_noise_off.toml").read_text().replace("duration = 10.0", "duration = 2.0"))
    assert main(["simulate", str(cfg), "--out", str(tmp_path / "run.npz")]) == 0
    with np.load(tmp_path / "run.npz") as run:
        version, doc = str(run["camobs_jax_version"]), json.loads(str(run["config"]))
    assert version == cj.__version__
    assert doc["observer"]["kind"] == "ekf" and doc["motion"]["duration"] == 2.0
    assert parse_config(doc).to_doc() == doc      # the stored config reproduces the run's config
    assert main(["plot", str(tmp_path / "run.npz"), "--out", str(tmp_path / "figs")]) == 0
    assert {p.name for p in (tmp_path / "figs").iterdir()} == {"run_intrinsics.png", "run_output_errors.png"}


def test_wrong_but_plausible_intrinsics_do_not_explain_the_tracks(paper_file):
    """fy = 402 or 4295 px (truth 700) are plausible lenses for a 780 px image; the
    tracks show they are wrong (the adequacy check of every method, on the residuals
    of the intrinsics with each track's bearing refitted)."""
    from camobs_jax._adequacy import adequacy
    from camobs_jax._diagnose import residuals_at

    rec = cj.load_tracks(paper_file / "rad.npz")
    good = adequacy(residuals_at(rec, PAPER_K), rec.mask, n_params=4 + 2 * rec.n_points)
    assert good.successful and 0.15 < good.noise_std < 0.25 and good.ratio < 1.2
    for fy in (402.0, 4295.0):
        bad = adequacy(residuals_at(rec, [PAPER_K[0], fy, PAPER_K[2], PAPER_K[3]]), rec.mask,
                       n_params=4 + 2 * rec.n_points)
        assert bad.status == "model_mismatch" and bad.ratio > 10.0


def test_no_successful_status_for_a_diverged_online_estimate():
    """The paper's observer with the Gramian gain diverges in most runs under
    0.316 px of white noise (the estimator comparison); whatever it returns, a
    successful status comes only with an estimate within 10 % of the truth."""
    t, om, _ = scene_arrays(PAPER_POINTS, duration=10.0)
    seen = []
    for key in range(4):
        _, _, px = scene_arrays(PAPER_POINTS, duration=10.0, key=key, pixel_std=0.316)
        rec = cj.recording_from_arrays(t, om[:, :2], px, (780, 582))
        res = cj.estimate(rec, "fang2011", initial=PAPER_GUESS)
        off = np.max(np.abs(res.intrinsics / PAPER_K - 1))
        seen.append((res.status, off))
        if res.successful:
            assert off < 0.1, (key, res.intrinsics)
    assert any(s != "successful" for s, _ in seen), seen   # it does fail here, and says so
