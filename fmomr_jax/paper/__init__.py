"""The paper: its presets, its figures and tables, and its claims checked.

- :mod:`~fmomr_jax.paper.presets`: the ``paper`` and ``nominal`` presets;
- :mod:`~fmomr_jax.paper.claims`: the reproduction runs (``scenario``), the baselines' grid
  search, and each claim of the paper with its verdict;
- :mod:`~fmomr_jax.paper.figures`: every figure and table (``fmomr figures``);
- :mod:`~fmomr_jax.paper.plotting`: trajectory and error plots.

The names of :mod:`~fmomr_jax.paper.claims` are also this package's (``fmomr_jax.paper.scenario``,
as before the layered layout), loaded when first used.
"""


def __getattr__(name):
    import importlib

    if name.startswith("__") or name in ("presets", "figures", "plotting", "claims"):
        raise AttributeError(f"module 'fmomr_jax.paper' has no attribute {name!r}")
    claims = importlib.import_module("fmomr_jax.paper.claims")
    try:
        return getattr(claims, name)
    except AttributeError:
        raise AttributeError(f"module 'fmomr_jax.paper' has no attribute {name!r}") from None
