import os
import shutil
import tempfile

import jax
import numpy as np
import pytest

import camobs_jax  # noqa: F401  (enables float64)
from camobs_jax._cache import ENV as _CACHE_ENV
from camobs_jax._cache import enable_compilation_cache

# As diffrax's tests: implicit rank promotion is a bug here.
jax.config.update("jax_numpy_rank_promotion", "raise")  # noqa: E402

# One compilation cache for the session, shared by the xdist workers and the CLI
# subprocesses they start (they inherit the variable), and kept out of the user's
# ~/.cache: a program compiled by one test is loaded by the others, and no result
# depends on what an earlier run left behind. The first process (the controller,
# or a plain run) creates it and removes it at the end.
_OWN_CACHE = None
if not os.environ.get("CAMOBS_JAX_TEST_CACHE"):
    _OWN_CACHE = tempfile.mkdtemp(prefix="camobs-jax-test-cache-")
    os.environ["CAMOBS_JAX_TEST_CACHE"] = _OWN_CACHE
    os.environ[_CACHE_ENV] = os.path.join(_OWN_CACHE, "jax")
enable_compilation_cache()


def pytest_unconfigure(config):
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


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
