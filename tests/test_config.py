"""The simulate config: it runs as documented, and bad input fails clearly."""

import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._config import parse_config
from camobs_jax.cli import main

# The shipped example with the paper's diagonal gain form written out (its comments dropped).
BASE = "\n".join(ln for ln in Path("examples/paper_noise_off.toml").read_text().splitlines()
                  if not ln.lstrip().startswith("#")).replace('kind = "ekf"', 'kind = "fang2011"').replace(
    'pixel_std = 0.316', "k_output = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]\n"
    "k_param = [2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]")


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _run(tmp_path, text, capsys):
    rc = main(["simulate", _write(tmp_path, text), "--out", str(tmp_path / "o.npz")])
    return rc, capsys.readouterr().err


BAD = [
    ("three points", BASE.replace(", [-0.2, -0.3, 3.5]]", "]"), "[scene] points: Assumption 1 violated: need N >= 4"),
    ("collinear", BASE.replace(
        "points = [[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5], [0.1, 0.35, 4.0], [-0.2, -0.3, 3.5]]",
        "points = [[-0.3, 0.0, 3.0], [-0.1, 0.0, 3.0], [0.1, 0.0, 3.0], [0.3, 0.0, 3.0]]"), "[scene] points: Assumption 1 violated: all 4 scene points are collinear"),
    ("zero output gain", BASE.replace("k_output = [20.0, 20.0,", "k_output = [0.0, 20.0,"), "[observer] k_output: values must be > 0"),
    ("negative param gain", BASE.replace("k_param = [2e-8,", "k_param = [-2e-8,"), "[observer] k_param: values must be > 0"),
    ("short gain list", BASE.replace("k_output = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]",
                                     "k_output = [20.0, 20.0, 20.0, 20.0, 20.0]"), "[observer] k_output: must be 6 values (2N-2 = 6)"),
    ("unknown key", BASE.replace("fps = 30.0", "fps = 30.0\nspeed = 2.0"), "[motion] speed: unknown key"),
    ("unknown table", BASE + "\n[extra]\na = 1\n", "unknown table(s) or key(s) at the top level: extra"),
    ("bad noise kind", BASE.replace('kind = "off"', 'kind = "loud"'), "[noise] kind: must be one of"),
    ("not toml", "[camera\nfx = 1", "not valid TOML"),
    ("non-SPD lambda", BASE.replace("k_param = [2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3]",
                                    "lambda_matrix = [[1,2,0,0,0,0],[2,1,0,0,0,0],[0,0,1,0,0,0],"
                                    "[0,0,0,1,0,0],[0,0,0,0,1,0],[0,0,0,0,0,1]]"), "[observer] lambda_matrix: must be positive definite"),
    ("point leaves image", BASE.replace("[-0.3, 0.2, 3.0]", "[-1.3, 0.2, 3.0]"), "[scene] points: scene points [1] leave the 780x582 image"),
]


@pytest.mark.parametrize("name,text,message", BAD, ids=[b[0] for b in BAD])
def test_bad_config_fails_clearly(tmp_path, capsys, name, text, message):
    rc, err = _run(tmp_path, text, capsys)
    assert rc == 2
    assert message in err, err


def test_missing_config_file(tmp_path, capsys):
    rc = main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o.npz")])
    assert rc == 2 and "nope.toml" in capsys.readouterr().err


def test_observer_rejects_bad_gains():
    meas = cj.measure(cj.simulate_truth(cj.paper_scenario([[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5],
                                                           [0.1, 0.35, 4.0], [-0.2, -0.3, 3.5]])))
    guess = jnp.array([500.0, 510.0, 400.0, 300.0])
    cases = [
        (cj.Fang2011Observer.diagonal(jnp.full(5, 20.0), jnp.ones(6)), "2N-2 = 6"),
        (cj.Fang2011Observer.diagonal(jnp.full(6, -1.0), jnp.ones(6)), "k_output must be > 0"),
        (cj.Fang2011Observer.diagonal(jnp.full(6, 1.0), jnp.array([1, 1, 1, 0, 1, 1.0])), "positive definite"),
        (cj.Fang2011Observer(jnp.full(6, 1.0), jnp.triu(jnp.ones((6, 6)))), "symmetric"),
    ]
    for obs, msg in cases:
        with pytest.raises(cj.CamobsInputError, match=msg):
            cj.solve_observer(obs, meas, guess)


def test_every_documented_option_parses():
    doc = tomllib.loads(BASE)
    doc["camera"]["ramp"] = {"start": 6.0, "stop": 10.0, "rate": {"fx": 6, "fy": 6, "u0": 6, "v0": 6}}
    doc["noise"] = {"kind": "paper", "variance": 0.1, "filter_hz": 5.0, "seed": 3, "gyro_std": 1e-3}
    cfg = parse_config(doc)
    assert cfg.camera.ramp.rate.tolist() == [6, 6, 6, 6]
    doc["scene"] = {"n_points": 6, "seed": 2}
    doc["observer"] = {"gains": "gramian", "rate": 1.0, "k": 10.0}
    doc["motion"] = {"profile": "multisine", "amplitude": [[0.05, 0.02], [0.08, 0.01]],
                     "frequency": [[0.2, 0.5], [0.1, 0.4]]}
    cfg = parse_config(doc)
    assert cfg.n_points == 6 and cfg.observer.gains.output_gain(cfg.n_points).shape == (10,)
    doc["motion"] = {"profile": "samples", "t": [0.0, 5.0, 10.0], "omega": [[0.0, 0.1], [0.1, 0.0], [0.0, 0.0]]}
    parse_config(doc)


def test_ramp_config_runs(tmp_path):
    text = BASE.replace("height = 582", "height = 582\n\n[camera.ramp]\nstart = 6.0\nstop = 10.0\nrate = 6.0")
    out = tmp_path / "o.npz"
    # The example gains do not follow the ramp: the estimator fails nothing, the run is off its truth.
    assert main(["simulate", _write(tmp_path, text), "--out", str(out)]) == 1
    d = np.load(out)
    assert str(d["result"]) == "successful" and str(d["status"]) == "off_truth"
    np.testing.assert_allclose(d["intrinsics_true"][-1], [734, 724, 414, 314])
    np.testing.assert_allclose(d["intrinsics_true"][0], [710, 700, 390, 290])


def test_option_tables_of_different_classes_are_different_pytrees():
    """Two gain designs with the same fields must not share a tree definition: with
    jax 0.10.2's ``register_dataclass`` they compared equal, and ``filter_jit`` then ran
    the Gramian gains with the compiled run of the diagonal ones (fx 496 px
    instead of 704 px at 4 s of experiment 2, measured)."""
    import jax

    from camobs_jax._estimators import GramianGains, TunedDiagonalGains

    a, b = GramianGains(), TunedDiagonalGains()
    assert jax.tree_util.tree_structure(a) != jax.tree_util.tree_structure(b)
    back = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(a), jax.tree_util.tree_leaves(a))
    assert type(back) is GramianGains and back == a
