"""Constants and helpers the tests share (the paper's values come from their one home)."""

import jax
import numpy as np

from camobs_jax import _paper

PAPER_POINTS = [list(p) for p in _paper.POINTS]
PAPER_K = np.array(_paper.INTRINSICS)
PAPER_GUESS = np.array(_paper.GUESS)


def tree_allclose(a, b, rtol=1e-10, atol=1e-12):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.allclose(x, y, rtol=rtol, atol=atol) for x, y in zip(la, lb))
