import jax
import numpy as np
import pytest

import camobs_jax  # noqa: F401  (enables float64)

# As diffrax's tests: implicit rank promotion is a bug here.
jax.config.update("jax_numpy_rank_promotion", "raise")  # noqa: E402


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20110901)
