"""Components by name: :func:`register` and the lookup a config file's ``[components]`` uses.

A config names a component either by its registered name (``predefined_time = "arctan"``) or
by an import path ``"package.module:Class"`` (``outer = "mylab.laws:MyLaw"``), looked for in
the directories of ``components.search_path`` (the config file's own directory is added when
the file is read), then on ``sys.path``, then in the current working directory (so a
``my_laws.py`` beside you is found from ``fmomr``, ``python -c`` and pytest alike).

**An import path runs that module's code with your rights**, as any Python import does: name
only code you trust. As the current directory is searched, a module there of the name you give
is the one imported: run ``fmomr`` in a directory whose files you trust. Only the module named
is imported (and the packages above it, as Python does); nothing else is searched or loaded.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

from .errors import ConfigError, did_you_mean

KINDS = ("reference", "sensor", "outer", "inner", "compensator", "estimator", "plant", "disturbance",
         "predefined_time", "actuator")
"""The kinds of component a user can bring, each with its base class (:data:`BASES`)."""

_REGISTRY: dict[str, dict[str, type]] = {kind: {} for kind in KINDS}


BASES = {"outer": "OuterLaw", "inner": "InnerLaw", "compensator": "Compensator", "estimator": "Estimator",
         "reference": "Reference", "sensor": "Sensor", "plant": "Plant", "disturbance": "Disturbance",
         "predefined_time": "PredefinedTimeFunction", "actuator": "Actuator"}
"""The name of the class (``fmomr_jax.<name>``) every component of a kind derives from."""


def _check_kind(kind: str) -> None:
    if kind not in BASES:
        raise ConfigError(f"component kind {kind!r} is unknown: allowed one of {list(KINDS)}{did_you_mean(kind, KINDS)}")


def is_component_of(kind: str, cls: Any) -> bool:
    """Whether ``cls`` is a component class of ``kind``: a subclass of the kind's base, which
    each says by its ``kind`` class attribute (so the registry needs none of the model's modules)."""
    from .model.components import Component  # the interfaces alone, which import nothing of the model

    return isinstance(cls, type) and issubclass(cls, Component) and cls.kind == kind


def register(kind: str, name: str, factory: type | None = None):
    """Register the component class ``factory`` (called with its parameters, it makes one)
    under ``name``, for configs to name it: ``fmomr_jax.register("outer", "mine", MyLaw)``,
    then ``[components] outer = "mine"``. Called without ``factory`` it returns a decorator.

    Args:
      kind: the kind of component (:data:`KINDS`: ``"outer"``, ``"inner"``, ``"compensator"``,
        ``"estimator"``, ``"reference"``, ``"sensor"``, ``"plant"``, ``"disturbance"``,
        ``"predefined_time"``, ``"actuator"``).
      name: the name a config gives (no ``:``, which marks an import path).
      factory: a subclass of the kind's base class; None returns a decorator.

    Returns:
      The class (or, without ``factory``, the decorator).

    Raises:
      ConfigError: an unknown kind.
      TypeError: ``factory`` is not a component of ``kind``.
      ValueError: a name with ``:``.
    """
    if factory is None:
        return lambda cls: register(kind, name, cls)
    _check_kind(kind)
    if not is_component_of(kind, factory):
        raise TypeError(f"register({kind!r}, {name!r}, {factory!r}): allowed a subclass of {BASES[kind]}")
    if ":" in name or not name:
        raise ValueError(f"register({kind!r}, {name!r}): a name has no ':' (that marks an import path)")
    _REGISTRY[kind][name] = factory
    return factory


def registered(kind: str) -> dict[str, type]:
    """The registry of ``kind``, name -> class (the live dict)."""
    _check_kind(kind)
    return _REGISTRY[kind]


def _working_directory() -> str | None:
    try:
        return os.getcwd()
    except OSError:  # a directory removed under the process
        return None


def _import(path: str, search_path) -> Any:
    module_name, _, attr = path.partition(":")
    added = [str(d) for d in search_path if str(d) not in sys.path]
    here = _working_directory()
    last = [here] if here is not None and here not in sys.path and here not in added else []
    sys.path[:0] = added  # the config's directories first, the current directory last, for this import only
    sys.path.extend(last)
    try:
        module = importlib.import_module(module_name)
    finally:
        for d in added + last:
            sys.path.remove(d)
    obj = module
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


# The modules' names before the packages model/, engine/, experiments/, paper/ and cli/ (0.1.0's
# layout): a config naming a component by one of them gets the new name in its error.
_LAYERS = {
    "model": ("components", "kinematics", "dynamics", "plant", "reference", "predefined_time", "controllers",
              "fuzzy", "kalman", "sensor"),
    "engine": ("closed_loop", "batch", "metrics", "margin", "devices", "fastmath", "cache", "numpy_loop", "bench"),
    "experiments": ("sweep", "sweep_store", "sweep_summary", "sweep_plots", "distributions", "tuning", "objectives",
                    "falsification", "search_space", "falsify_report", "executor", "explore"),
}
BEFORE_THE_LAYOUT = {f"fmomr_jax.{m}": f"fmomr_jax.{layer}.{m}" for layer, modules in _LAYERS.items() for m in modules}
"""Old module name -> its module now, for the hint of :func:`lookup`'s error."""


def _renamed(module_name: str, attr: str) -> str:
    new = BEFORE_THE_LAYOUT.get(module_name)
    return f"; it is {new!r} now: write \"{new}:{attr}\"" if new else ""


def lookup(kind: str, spec: str, search_path=()) -> type:
    """The class a config's ``components.<kind> = spec`` names.

    Raises:
      ConfigError: unknown name, a module that is not found, a missing attribute, or a class
        that is not a component of that kind; one line each.
    """
    _check_kind(kind)
    where = f"components.{kind} = {spec!r}"
    if not isinstance(spec, str):
        raise ConfigError(f"{where} has the wrong type: allowed a registered name or \"module:Class\"")
    if ":" not in spec:
        names = _REGISTRY[kind]
        if spec not in names:
            raise ConfigError(f"{where} is unknown: allowed one of {sorted(names)} or an import path "
                              f"\"module:Class\"{did_you_mean(spec, names)}")
        return names[spec]
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ConfigError(f"{where} is malformed: allowed \"package.module:Class\"")
    try:
        cls = _import(spec, search_path)
    except ModuleNotFoundError as err:
        dirs = ", ".join(str(d) for d in search_path) or "none"
        raise ConfigError(f"{where}: no module named {err.name!r} in the config's directories ({dirs}), "
                          f"on sys.path or in the current directory ({_working_directory() or 'none'})"
                          f"{_renamed(module_name, attr)}") from None
    except AttributeError:
        raise ConfigError(f"{where}: module {module_name!r} has no {attr!r}{_renamed(module_name, attr)}") from None
    if not is_component_of(kind, cls):
        raise ConfigError(f"{where} is not a component of this kind: allowed a subclass of "
                          f"fmomr_jax.{BASES[kind]}")
    return cls


__all__ = ["BASES", "BEFORE_THE_LAYOUT", "KINDS", "is_component_of", "lookup", "register", "registered"]
