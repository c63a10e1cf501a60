"""Experiments and benchmarks use the public API only: no import of a private
``camobs_jax`` module (``camobs_jax._x``, ``camobs_jax.sweeps._y``) and no underscore
name taken from a ``camobs_jax`` module, as ``tests/test_layers.py`` rules the
package itself. The sources are read with :mod:`ast` (nothing is imported); the rule
is shown to fail on a synthetic source that breaks it."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for d in ("experiments", "benchmarks") for p in (ROOT / d).rglob("*.py"))


def _private(part: str) -> bool:
    return part.startswith("_") and not part.startswith("__")


def private_imports(text: str) -> list[tuple[int, str]]:
    """(line, what) of every import, at any depth (lazy ones inside functions too), of a
    private ``camobs_jax`` module or of an underscore name from a ``camobs_jax`` module."""
    bad = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "camobs_jax" and any(map(_private, parts[1:])):
                    bad.append((node.lineno, f"import {alias.name}"))
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            parts = node.module.split(".")
            if parts[0] != "camobs_jax":
                continue
            if any(map(_private, parts[1:])):
                bad.append((node.lineno, f"from {node.module} import ..."))
            bad += [(node.lineno, f"from {node.module} import {a.name}") for a in node.names if _private(a.name)]
    return bad


def test_there_are_scripts_to_check():
    names = {p.name for p in SCRIPTS}
    assert {"compare_estimators.py", "tune_vs_grid.py", "bench_sweep.py"} <= names, names


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_scripts_import_only_public_names(path):
    bad = private_imports(path.read_text())
    assert not bad, f"{path.relative_to(ROOT)} imports private camobs_jax names: {bad}"


def test_the_rule_fails_on_private_imports():
    """Synthetic source: every form of a private import is caught (module, subpackage
    module, name, lazy inside a function); public ones, dunders and other packages pass."""
    source = "\n".join([
        "import camobs_jax as cj",                           # public
        "import camobs_jax._run",                             # 2: private module
        "from camobs_jax import _paper, paper",               # 3: private module as a name
        "from camobs_jax._config import read_toml",           # 4: from a private module
        "from camobs_jax.sweeps._plotting import plot_sweep",  # 5: a subpackage's private module
        "from camobs_jax.pipeline import simulate_run, _hidden",  # 6: an underscore name
        "from camobs_jax import __version__",                 # a dunder: fine
        "from camobs_jax.pipeline import build_scenario",     # public
        "from ._local import x",                              # relative: not camobs_jax
        "import numpy._core",                                 # another package
        "def f():",
        "    import camobs_jax.video._render",                # 12: lazy, inside a function
    ])
    assert [line for line, _ in private_imports(source)] == [2, 3, 4, 5, 6, 12]
    assert private_imports("import camobs_jax.pipeline\nfrom camobs_jax.paper import GUESS\n") == []


@pytest.mark.parametrize("module", ["pipeline", "paper"])
def test_public_faces_resolve(module):
    """Every name ``camobs_jax.pipeline``/``paper`` lists exists and is the library's own object."""
    import importlib

    import camobs_jax as cj

    mod = importlib.import_module(f"camobs_jax.{module}")
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, missing
    assert getattr(cj, module) is mod
    if module == "pipeline":
        assert mod.simulate_run is cj.simulate_run and mod.run_config is cj.run_config


def test_simulate_run_takes_scene_points_as_a_traced_input():
    """``pipeline.simulate_run(..., points)`` on the config's own points is the run without
    them (to the bit), and the points may be vmapped (one program for many scenes);
    points of the wrong shape are refused by name."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from camobs_jax import paper, pipeline
    from camobs_jax._errors import CamobsInputError

    doc = paper.experiment_doc(2)
    doc["motion"]["duration"] = 1.0
    cfg = pipeline.traced_numbers(pipeline.parse_config(doc))
    keys = pipeline.config_keys(cfg)
    ref = pipeline.simulate_run(cfg, *keys)
    pts = jnp.asarray(paper.POINTS)
    one = pipeline.simulate_run(cfg, *keys, points=pts)
    np.testing.assert_array_equal(np.asarray(one.solution.intrinsics), np.asarray(ref.solution.intrinsics))
    both = jax.jit(jax.vmap(lambda p: pipeline.simulate_run(cfg, *keys, points=p).solution.intrinsics))(
        jnp.stack([pts, pts.at[:, 2].add(0.5)]))
    np.testing.assert_allclose(np.asarray(both[0]), np.asarray(ref.solution.intrinsics), rtol=1e-12)
    assert not np.allclose(np.asarray(both[1]), np.asarray(both[0]))   # another scene, another run
    with pytest.raises(CamobsInputError, match=r"points must have shape \(N, 3\).*\(4, 2\)"):
        pipeline.simulate_run(cfg, *keys, points=pts[:, :2])
