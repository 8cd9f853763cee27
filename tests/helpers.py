"""Small test helpers (diffrax-style), importable as ``from helpers import ...``."""

import jax
import numpy as np


def tree_allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True):
    leaves_a, leaves_b = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(leaves_a) == len(leaves_b)
    return all(np.allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol, equal_nan=equal_nan)
               for x, y in zip(leaves_a, leaves_b))
