import gc
import os
import shutil
import tempfile

# One compilation cache for the session, shared by the xdist workers and the CLI
# subprocesses they start (they inherit the variable), and kept out of the user's
# ~/.cache: a program compiled by one test is loaded by the others, and no result
# depends on what an earlier run left behind. The first process (the controller,
# or a plain run) creates it and removes it at the end. Set before camobs_jax is
# imported, since the import turns the cache on; a JAX_COMPILATION_CACHE_DIR of the
# user's would win over it there, so it is dropped, and the folder forced below.
_OWN_CACHE = None
if not os.environ.get("CAMOBS_JAX_TEST_CACHE"):
    _OWN_CACHE = tempfile.mkdtemp(prefix="camobs-jax-test-cache-")
    os.environ["CAMOBS_JAX_TEST_CACHE"] = _OWN_CACHE
    os.environ["CAMOBS_JAX_CACHE_DIR"] = os.path.join(_OWN_CACHE, "jax")
os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
# Equinox's runtime checks (error_if) compile to host callbacks by default, and JAX's
# persistent cache never stores a program with one, so every worker and CLI subprocess
# compiled those programs again. With "nan" they are plain selects. No test relies on
# equinox raising: the library calls diffrax/optimistix/lineax with throw=False and
# raises its own errors from concrete results. Equinox reads it at import (checked below).
os.environ.setdefault("EQX_ON_ERROR", "nan")
# The suite is mostly XLA compiling programs that then run for milliseconds. Two
# compile-time options for the tests (measured 2026-12-20, test_batch_constraints.py
# on a loaded 2-core machine: 122 s at XLA's defaults, 76-103 s with LLVM at -O0,
# 73 s with the older CPU fusion emitter as well): no fast-math either way, so the
# arithmetic is IEEE's; the older emitter agrees to round-off (the sweep's programs
# use it already). Read when the backend starts (after this), inherited by the CLI
# subprocesses; a flag the user set wins. Outside the tests, XLA keeps its defaults.
_FLAGS = {"xla_backend_optimization_level": "0", "xla_cpu_use_fusion_emitters": "false"}
for _name, _value in _FLAGS.items():
    if _name not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --{_name}={_value}".strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import camobs_jax  # noqa: F401, E402  (enables float64)
from camobs_jax._cache import enable_compilation_cache  # noqa: E402

# As diffrax's tests: implicit rank promotion is a bug here.
jax.config.update("jax_numpy_rank_promotion", "raise")  # noqa: E402

enable_compilation_cache()

import equinox._config  # noqa: E402

assert equinox._config.EQX_ON_ERROR == os.environ["EQX_ON_ERROR"], "equinox was imported before tests/conftest.py"


def pytest_unconfigure(config):
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """After each test file, drop the programs JAX keeps compiled in this process:
    a worker that runs many files otherwise holds every one of them (5-6 GB per worker
    after half the suite, measured 2026-12-20), and two such workers beside a CLI
    subprocess's fit crashed CI's 24 GB machine. A later file that needs a program
    again loads it from the persistent cache above."""
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20110901)


# The longest files first (seconds on the 2-core CPU, 2026-12-18): xdist hands out whole
# files in collection order, and a long file started last leaves the other worker idle.
_LONGEST_FIRST = ("test_sweep.py", "test_crlb.py", "test_robust.py", "test_io.py", "test_batch.py",
                  "test_ekf.py", "test_tracking.py", "test_figures.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: the rest keep their order
