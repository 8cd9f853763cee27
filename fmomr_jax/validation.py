"""The check at each entry point's door: concrete params and settings, on the host, before compiling.

Each type checks itself where it is made (docs/getting-started.md#what-is-checked-where):
:class:`~fmomr_jax.Settings` every field, a component and the robot's, limits' and start's
types their concrete values (:func:`fmomr_jax.model.components.check_values`). A pytree can
also be made without its ``__init__`` (``jax.tree_util.tree_map``, a pytree the user
unflattens), so :func:`check_params` checks every concrete value once more where a loop is
about to be compiled or run (:func:`~fmomr_jax.simulate`, :func:`~fmomr_jax.simulate_batch`,
the jobs), with what only the pair knows: every predefined time longer than ``settings.dt``.

Tracers are not checked (inside a user's ``jit``, ``grad`` or ``vmap`` the values are abstract;
the tuner keeps its values in range by construction). A params object whose leaves were
checked is not checked again: the check remembers the leaves it passed (weakly: it keeps no
array alive), so a loop called again on the same params costs a flatten and a lookup.
"""

from __future__ import annotations

import collections
import threading
import weakref

import jax
from jax.core import Tracer

from .errors import ConfigError
from .fields import check_above_dt, check_array, is_concrete
from .model.components import check_values, section_name, section_schema
from .params import InitialParams, LimitParams, Params, RobotParams, Settings
from .registry import KINDS

_SECTIONS = (("robot", RobotParams), ("limits", LimitParams), ("initial", InitialParams))

# The params that passed, by their leaves' identities and the sample time: weak references to
# the leaves, so that an id reused by a new array after the old one is freed is not mistaken.
_PASSED: collections.OrderedDict = collections.OrderedDict()
_PASSED_SIZE = 64
_PASSED_LOCK = threading.Lock()
# The params objects that passed (frozen dataclasses of immutable arrays), by id: the first
# look, before any flatten.
_SEEN: collections.OrderedDict = collections.OrderedDict()


def _key(leaves, dt):
    try:
        refs = tuple(weakref.ref(leaf) for leaf in leaves)
    except TypeError:  # a Python number among the leaves: no weak reference, check every time
        return None, None
    return (tuple(map(id, leaves)), dt), refs


def _passed(key, leaves) -> bool:
    refs = _PASSED.get(key)
    return refs is not None and all(ref() is leaf for ref, leaf in zip(refs, leaves))


def check_params(params: Params, settings: Settings) -> None:
    """Check concrete ``params`` against every field's range and ``settings`` (a loop's door).

    Args:
      params: :class:`~fmomr_jax.Params`, batched or not; leaves that are tracers are skipped.
      settings: :class:`~fmomr_jax.Settings` (checked when made; here its ``dt`` against the
        params' predefined times).

    Raises:
      ConfigError: the config's line for the first value out of range (and the run of a batch
        that holds it), or ``settings.dt`` not shorter than a predefined time.
      TypeError: ``params`` or ``settings`` of another type.
    """
    if not isinstance(settings, Settings):
        raise TypeError(f"settings = {type(settings).__name__}: allowed a fmomr_jax.Settings "
                        f"(load_config(...).settings, or Settings(...))")
    if not isinstance(params, Params):
        raise TypeError(f"params = {type(params).__name__}: allowed a fmomr_jax.Params (load_config(...).params)")
    seen = _SEEN.get(id(params))
    if seen is not None and seen[0]() is params and seen[1] == settings.dt:
        return  # this very params object passed at this sample time
    leaves = jax.tree_util.tree_leaves(params)
    traced = [isinstance(leaf, Tracer) for leaf in leaves]
    if any(traced):
        # Inside a user's jit, grad or vmap: the tracers are abstract and are not checked; the
        # concrete leaves beside them (a vmap over some gains) are, every trace.
        if not all(traced):
            _check(params, settings)
        return
    key, refs = _key(leaves, settings.dt)
    if key is not None and _passed(key, leaves):
        return
    _check(params, settings)
    with _PASSED_LOCK:
        if key is not None:
            _PASSED[key] = refs
            while len(_PASSED) > _PASSED_SIZE:
                _PASSED.popitem(last=False)
        _SEEN[id(params)] = (weakref.ref(params), settings.dt)
        while len(_SEEN) > _PASSED_SIZE:
            _SEEN.popitem(last=False)


def _check(params: Params, settings: Settings) -> None:
    for section, cls in _SECTIONS:
        part = getattr(params, section)
        for name, field in cls.schema().items():
            value = getattr(part, name)
            if is_concrete(value):
                check_array(f"{section}.{name}", value, field)
    times = {}
    for kind in KINDS:
        part = getattr(params, kind)
        if part is None:
            continue
        check_values(part)
        section = section_name(type(part))
        times.update({f"{section}.{name}": getattr(part, name)
                      for name, field in section_schema(kind, type(part)).items() if field.above_dt})
    check_above_dt(settings.dt, times)


__all__ = ["ConfigError", "check_params"]
