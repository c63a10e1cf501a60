import jax
import numpy as np
import pytest

import camobs_jax  # noqa: F401  (enables float64)

PAPER_POINTS = [[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5], [0.1, 0.35, 4.0], [-0.2, -0.3, 3.5]]
PAPER_K = np.array([710.0, 700.0, 390.0, 290.0])
PAPER_GUESS = np.array([500.0, 510.0, 400.0, 300.0])


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20110901)


def tree_allclose(a, b, rtol=1e-10, atol=1e-12):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.allclose(x, y, rtol=rtol, atol=atol) for x, y in zip(la, lb))
