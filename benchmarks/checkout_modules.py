"""A module of whichever fmomr_jax checkout is imported, by its name in that checkout.

The benchmarks that compare this tree with older checkouts (compare_checkout.py, limit.py)
import modules that moved into model/, engine/ and experiments/ in 0.1.0's layout. The package
answers only to the new names; a checkout from before the layout only to the old ones. This
tries the new name, then the old.
"""

import importlib

LAYER = {"batch": "engine", "closed_loop": "engine", "devices": "engine", "metrics": "engine",
         "numpy_loop": "engine", "config": None, "params": None}


def module(name: str):
    """``fmomr_jax.<layer>.<name>`` if the imported checkout has it, else ``fmomr_jax.<name>``."""
    layer = LAYER.get(name, "engine")
    if layer is not None:
        try:
            return importlib.import_module(f"fmomr_jax.{layer}.{name}")
        except ModuleNotFoundError:
            pass
    return importlib.import_module(f"fmomr_jax.{name}")
