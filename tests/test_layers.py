"""The house's layering: data flows one way, and no library module imports the
application layer (``_config`` and what builds on it, ``sweeps``, ``cli``)."""

import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "camobs_jax"

# Lower layers may not import higher ones.
LAYERS = [
    ("model", {"_errors", "_limits", "_results", "_result_names", "_options", "_version", "_paper", "_camera", "_kinematics", "_regressor"}),
    ("points and recordings", {"_scene", "_recording", "_imu"}),
    ("scenario", {"_motion", "_simulate"}),
    ("measurements", {"_measurements", "_tracks", "_gyro_log", "_telemetry", "video"}),
    ("estimators", {"_gains", "_estimators"}),
    ("drivers and batch fits", {"_solvers", "_solve", "_scan", "_interp", "_batch", "_linear", "_crlb"}),
    ("jobs", {"_metrics", "_adequacy", "_diagnose", "_sync", "_estimate", "_export", "plotting", "_cache", "_aot",
              "_zoom"}),
    ("configured runs", {"_config", "_run", "_claims", "_figures", "_tune"}),
    ("application", {"sweeps", "cli"}),
]
RANK = {m: i for i, (_, mods) in enumerate(LAYERS) for m in mods}


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        if rel.name == "__init__.py" and rel.parent == pathlib.Path("."):
            continue   # the package root re-exports everything
        yield rel, path


def _top(rel: pathlib.Path) -> str:
    return rel.parts[0].removesuffix(".py")


def _imports(path: pathlib.Path, rel: pathlib.Path):
    """Top-level camobs_jax modules that ``path`` imports (absolute or relative)."""
    tree = ast.parse(path.read_text())
    depth = len(rel.parts) - 1
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level <= depth:
                    continue                     # inside the same subpackage
                base = (node.module or "").split(".")[0]   # the level reaches the package root
                names = [base] if base else [a.name for a in node.names]
            elif node.module and node.module.startswith("camobs_jax"):
                parts = node.module.split(".")
                names = [parts[1]] if len(parts) > 1 else [a.name for a in node.names]
            else:
                continue
            yield from names
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("camobs_jax."):
                    yield a.name.split(".")[1]


def test_every_module_has_a_layer():
    missing = sorted({_top(rel) for rel, _ in _modules()} - set(RANK))
    assert not missing, f"modules without a layer in tests/test_layers.py: {missing}"


@pytest.mark.parametrize("rel,path", list(_modules()), ids=lambda x: str(x) if isinstance(x, pathlib.Path) else "")
def test_imports_point_down(rel, path):
    me = _top(rel)
    bad = [m for m in set(_imports(path, rel)) if m in RANK and RANK[m] > RANK[me]]
    assert not bad, f"{rel} ({LAYERS[RANK[me]][0]}) imports higher layers: {bad}"


def test_library_does_not_import_application_layer():
    app = {"sweeps", "cli", "_config"}
    for rel, path in _modules():
        if RANK[_top(rel)] < RANK["_config"]:
            assert not (set(_imports(path, rel)) & app), rel


def test_result_names_are_the_enumeration_in_order():
    from camobs_jax._result_names import NAMES
    from camobs_jax._results import RESULTS, result_from_name, result_index, result_name

    assert len(NAMES) == len(RESULTS) and len(set(NAMES)) == len(NAMES)
    for i, name in enumerate(NAMES):
        item = result_from_name(name)
        assert result_name(item) == name and int(result_index(item)) == i


def test_importing_the_package_loads_no_solver_library():
    """``import camobs_jax`` and the command line's parser stay light; names load on use."""
    import subprocess
    import sys

    code = ("import sys, camobs_jax as cj, camobs_jax.cli as c; c.build_parser(); "
            "heavy = [m for m in ('diffrax', 'optimistix', 'lineax', 'xarray', 'matplotlib', 'optax') "
            "if m in sys.modules]; "
            "assert not heavy, heavy; assert cj.solve_observer and 'diffrax' in sys.modules; "
            "assert sorted(cj.__all__) == cj.__all__ and all(getattr(cj, n) is not None for n in cj.__all__)")
    subprocess.run([sys.executable, "-c", code], check=True)
