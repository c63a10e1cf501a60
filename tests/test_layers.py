"""The house's layering: data flows one way, and no library module imports the
application layer (``_config`` and what builds on it, ``sweeps``, ``cli``); no import
cycle among the package's modules; no module imports another unit's private names.

Every rule reads the sources with :mod:`ast` (nothing is imported) through one
resolver, :func:`_import_targets`, and each rule is shown to fail on a small
synthetic package that breaks it."""

import ast
import functools
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "camobs_jax"

# Lower layers may not import higher ones.
LAYERS = [
    ("model", {"_errors", "_json", "_limits", "_results", "_result_names", "_options", "_version", "_paper", "_camera", "_kinematics", "_regressor"}),
    ("points and recordings", {"_scene", "_recording", "_imu"}),
    ("scenario", {"_motion", "_simulate"}),
    ("measurements", {"_measurements", "_tracks", "_gyro_log", "_telemetry", "video"}),
    ("estimators", {"_gains", "_estimators"}),
    ("drivers and batch fits", {"_rk4", "_diffrax_driver", "_scan_driver", "_interp", "_batch", "_linear", "_crlb"}),
    ("jobs", {"_metrics", "_adequacy", "_diagnose", "_sync", "_estimate", "_export", "plotting", "_sweep_view",
              "_cache", "_aot", "_zoom"}),
    ("configured runs", {"_config", "_run", "_claims", "_figures", "_tune", "pipeline", "paper"}),
    ("application", {"sweeps", "cli"}),
]
RANK = {m: i for i, (_, mods) in enumerate(LAYERS) for m in mods}

# Import cycles allowed to stay, as {frozenset of modules: why}. None: a function-level
# (lazy) import counts like any other, since it runs the other module's top level
# just the same; the root ``__init__``'s PEP 562 loads (``importlib`` on attribute
# access) are not seen, as they never run while a module is being imported.
CYCLE_EXEMPTIONS: dict[frozenset, str] = {}

# A unit is a subpackage (``_batch``, ``video``, ...) or a module of the package root.
# An underscore name may be imported only from a module of the importer's own unit:
# inside a subpackage its modules share helpers; across units a private name is
# another concept's inside. These cross-unit imports remain, each with why; the list
# can only shrink (a fixed entry fails the test until it is removed here).
PRIVATE_IMPORTS_ALLOWED = {
    ("_config", "_options", "_base_type"): "the config's key reference unwraps `X | None` field types as the "
                                           "option tables do (_options belongs to item 1's rework)",
    ("_config", "_options", "_hints"): "the config reads the option tables' field types through the same "
                                       "no_type_check-aware helper",
    ("_crlb", "_batch._eliminate", "_cumsum0"): "the bound sums per-frame information with the batch fit's "
                                                "scan cumsum (XLA's CPU cumsum is quadratic)",
    ("_diagnose", "_batch._frame", "_frame_lm"): "the diagnosis's quick refit of each candidate reading runs the "
                                                 "frame model's LM directly",
    ("_diagnose", "_batch._robust", "_refit_bearings"): "the diagnosis refits the bearings for fixed intrinsics "
                                                        "as the robust rounds do",
}


def _sources(pkg: pathlib.Path = PKG) -> dict[str, str]:
    """Source text per file, keyed by its path relative to the package (``a/_b.py``)."""
    return {path.relative_to(pkg).as_posix(): path.read_text() for path in sorted(pkg.rglob("*.py"))}


def _module_name(rel: str) -> str:
    """``a/_b.py`` -> ``a._b``; ``a/__init__.py`` -> ``a``; the root ``__init__.py`` -> ``""``."""
    parts = rel.removesuffix(".py").split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _file_imports(rel: str, text: str, modules: set[str]):
    """Every import of a package module in one file, wherever it stands (top level or
    inside a function): yields (target module, name taken from it, line).
    ``from .x import y`` targets the module ``x.y`` when there is one (name None: a
    module is imported), else ``x`` (its ``__init__`` for a subpackage) and its name
    ``y``; absolute ``camobs_jax.`` imports alike."""
    me = _module_name(rel)
    package = [p for p in (me.split(".") if rel.endswith("__init__.py") else me.split(".")[:-1]) if p]
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level - 1 > len(package):
                    continue
                base = package[: len(package) - (node.level - 1)] + (node.module.split(".") if node.module else [])
            elif node.module == "camobs_jax" or (node.module or "").startswith("camobs_jax."):
                base = node.module.split(".")[1:]
            else:
                continue
            for alias in node.names:
                sub = ".".join(base + [alias.name])
                yield (sub, None, node.lineno) if sub in modules else (".".join(base), alias.name, node.lineno)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("camobs_jax."):
                    yield alias.name.split(".", 1)[1], None, node.lineno


def _import_targets(sources: dict[str, str]):
    """(importer, target module, name taken from it or None, line) over every file."""
    modules = {_module_name(rel) for rel in sources}
    for rel, text in sources.items():
        for target, name, line in _file_imports(rel, text, modules):
            yield _module_name(rel), target, name, line


def _import_graph(sources: dict[str, str]) -> dict[str, set[str]]:
    """Module -> the modules importing it runs. Importing ``a.b`` from outside ``a``
    runs ``a/__init__`` first: that edge is in the graph too (not for a module of
    ``a`` itself, which its own ``__init__`` is already importing)."""
    graph = {_module_name(rel): set() for rel in sources}
    for me, target, _, _ in _import_targets(sources):
        if target not in graph:
            continue
        graph[me].add(target)
        parts, mine = target.split("."), me.split(".")
        graph[me].update(".".join(parts[:i]) for i in range(1, len(parts)) if mine[:i] != parts[:i])
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module, or of one that
    imports itself (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on_stack.discard(comp[-1])
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _unit(module: str, sources: dict[str, str]) -> str:
    top = module.split(".")[0]
    return top if f"{top}/__init__.py" in sources else module


def _private_imports(sources: dict[str, str]) -> set[tuple[str, str, str]]:
    """(importer, module, name) of every underscore name (not a module, not a dunder)
    imported from a module of another unit."""
    modules = {_module_name(rel) for rel in sources}
    bad = set()
    for me, target, name, _ in _import_targets(sources):
        if name is None or not name.startswith("_") or name.startswith("__") or target not in modules:
            continue   # ``from . import _paper`` (name None) imports a module, not a name in one
        if _unit(me, sources) != _unit(target, sources):
            bad.add((me, target, name))
    return bad


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        if rel.name == "__init__.py" and rel.parent == pathlib.Path("."):
            continue   # the package root re-exports everything
        yield rel, path


def _top(rel: pathlib.Path) -> str:
    return rel.parts[0].removesuffix(".py")


@functools.cache
def _package_modules() -> frozenset:
    return frozenset(_module_name(rel) for rel in _sources())


def _imports(path: pathlib.Path, rel: pathlib.Path):
    """Top-level camobs_jax modules and subpackages that ``path`` imports, outside its own subpackage."""
    for target, _, _ in _file_imports(rel.as_posix(), path.read_text(), _package_modules()):
        top = target.split(".")[0]
        if top != _top(rel):
            yield top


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


def test_no_import_cycle():
    """No module, through any chain of imports (lazy ones included), imports itself."""
    cycles = [c for c in _cycles(_import_graph(_sources())) if frozenset(c) not in CYCLE_EXEMPTIONS]
    assert not cycles, f"import cycles among camobs_jax modules: {cycles}"
    stale = [sorted(c) for c in CYCLE_EXEMPTIONS if sorted(c) not in _cycles(_import_graph(_sources()))]
    assert not stale, f"exempted cycles that no longer exist (remove them from CYCLE_EXEMPTIONS): {stale}"


def test_the_cycle_rule_fails_on_a_cycle():
    """Synthetic packages: a cycle closed by a function-level import; one closed through a
    subpackage's ``__init__`` (importing ``sub._other`` runs ``sub/__init__``, which imports
    ``sub._x``, which imports ``_c``); and a subpackage importing itself, which is no cycle."""
    lazy = {"__init__.py": "", "_a.py": "from ._b import f\n", "_b.py": "def f():\n    from ._a import g\n"}
    assert _cycles(_import_graph(lazy)) == [["_a", "_b"]]
    through_init = {"__init__.py": "", "sub/__init__.py": "from ._x import y\n", "sub/_x.py": "from .._c import z\n",
                    "_c.py": "from .sub._other import w\n", "sub/_other.py": ""}
    assert _cycles(_import_graph(through_init)) == [["_c", "sub", "sub._x"]]
    absolute = {**through_init, "_c.py": "import camobs_jax.sub._other\n"}
    assert _cycles(_import_graph(absolute)) == [["_c", "sub", "sub._x"]]
    fine = {"__init__.py": "", "sub/__init__.py": "from ._x import y\n", "sub/_x.py": "from . import _z\n",
            "sub/_z.py": "from .._c import q\n", "_c.py": ""}
    assert _cycles(_import_graph(fine)) == []


def test_no_private_name_imported_across_units():
    """An underscore name is imported only from a module of the importer's own unit
    (its subpackage, or itself at the root); the remaining exceptions are listed."""
    found = _private_imports(_sources())
    new = sorted(found - set(PRIVATE_IMPORTS_ALLOWED))
    assert not new, f"private names imported from another unit (importer, module, name): {new}"
    gone = sorted(set(PRIVATE_IMPORTS_ALLOWED) - found)
    assert not gone, f"allowed private imports that no longer happen (remove them from the list): {gone}"


def test_the_private_rule_fails_on_another_units_private_name():
    """Synthetic package: ``_a`` takes ``_hidden`` from ``_b`` (caught, relative and absolute,
    lazy or not); inside ``sub`` its modules share ``_ok``; ``from .. import _b`` is a module."""
    sources = {"__init__.py": "", "_a.py": "from ._b import _hidden, public\n",
               "_b.py": "def f():\n    from camobs_jax.sub._y import _secret\n",
               "sub/__init__.py": "from ._y import _ok\n", "sub/_x.py": "from ._y import _ok\nfrom .. import _b\n",
               "sub/_y.py": "", "sub/_z.py": "from ..sub._y import _ok\nfrom .._b import __doc__\n"}
    assert _private_imports(sources) == {("_a", "_b", "_hidden"), ("_b", "sub._y", "_secret")}


def test_the_video_package_imports_opencv_on_use():
    """``camobs_jax.video`` loads without OpenCV and scikit-image (the ``video`` extra)."""
    import subprocess
    import sys

    code = ("import sys, camobs_jax.video as v; assert v.track_video and v.render_demo; "
            "loaded = [m for m in ('cv2', 'skimage') if m in sys.modules]; assert not loaded, loaded")
    subprocess.run([sys.executable, "-c", code], check=True)
