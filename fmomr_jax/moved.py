"""The modules' names before the layered layout: ``fmomr_jax.closed_loop`` is
``fmomr_jax.engine.closed_loop``, and so on (:data:`MOVED`).

Importing an old name gives the module under its new name, the same object: code and configs
written before the layout (``import fmomr_jax.closed_loop``, ``"fmomr_jax.controllers:PaperOuter"``)
keep working. New code should use the new names; the old ones are kept for as long as the
project is below 1.0.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

_LAYERS = {
    "model": ("components", "kinematics", "dynamics", "plant", "reference", "predefined_time", "controllers",
              "fuzzy", "kalman", "sensor"),
    "engine": ("closed_loop", "batch", "metrics", "margin", "devices", "fastmath", "cache", "numpy_loop", "bench"),
    "experiments": ("sweep", "sweep_store", "sweep_summary", "sweep_plots", "distributions", "tuning", "objectives",
                    "falsification", "search_space", "falsify_report", "executor", "explore"),
    "paper": ("presets", "figures", "plotting"),
}
_COMMANDS = ("bench", "falsify", "figures", "simulate", "sweep", "tune")

# Not "fmomr_jax.sweep": that name is the function fm.sweep now, and importing a module under
# it would replace the function in the package.
MOVED: dict[str, str] = {
    **{f"fmomr_jax.{m}": f"fmomr_jax.{layer}.{m}" for layer, modules in _LAYERS.items() for m in modules
       if m != "sweep"},
    "fmomr_jax.commands": "fmomr_jax.cli.commands",
    **{f"fmomr_jax.commands.{c}": f"fmomr_jax.cli.commands.{c}" for c in _COMMANDS},
}
"""Old module name -> new module name. (``fmomr_jax.paper`` and ``fmomr_jax.cli`` are packages
now, which re-export what the old modules held.)"""


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old name and loads it as the module of its new name."""

    def find_spec(self, name, path=None, target=None):
        if name not in MOVED:
            return None
        return importlib.util.spec_from_loader(name, self)

    def create_module(self, spec):
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module):
        pass  # already executed under its new name


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.insert(0, _Alias())  # ahead of the path finder: a stale old directory must not win
