"""The check at each entry point's door: concrete params and settings, on the host, before compiling.

Each type checks itself where it is made (docs/getting-started.md#what-is-checked-where):
:class:`~fmomr_jax.Settings` every field, a component and the robot's, limits' and start's
types their concrete values (:func:`fmomr_jax.model.components.check_values`). A pytree can
also be made without its ``__init__`` (``jax.tree_util.tree_map``, a pytree the user
unflattens), so :func:`check_params` checks every part not checked where it was made, where a
loop is about to be compiled or run (:func:`~fmomr_jax.simulate`, :func:`~fmomr_jax.simulate_batch`,
the jobs), with what only the pair knows: every predefined time longer than ``settings.dt``.

Tracers are not checked (inside a user's ``jit``, ``grad`` or ``vmap`` the values are abstract;
the tuner keeps its values in range by construction). Nothing is checked twice: the checks
remember, weakly (keeping nothing alive), the objects that passed (a part made by its
constructor was checked then and is skipped) and the JAX arrays that passed against a field
(:func:`fmomr_jax.fields.check_array`), and a loop called again on the same params object costs
one lookup.
"""

from __future__ import annotations

from .errors import ConfigError
from .fields import WeakLRU, check_above_dt, check_fields
from .model.components import check_values, section_name, section_schema
from .params import InitialParams, LimitParams, Params, RobotParams, Settings
from .registry import KINDS

_SECTIONS = (("robot", RobotParams), ("limits", LimitParams), ("initial", InitialParams))

# The params objects that passed, each with the sample time it passed at (frozen dataclasses
# of immutable arrays): the first look, before anything is walked.
_SEEN = WeakLRU(64)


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
    if _SEEN.get(params) == settings.dt:
        return  # this very params object passed at this sample time
    if _check(params, settings):
        _SEEN.put(params, settings.dt)


def _check(params: Params, settings: Settings) -> bool:
    """Check every part of ``params`` not checked already (a part made by its constructor was);
    return whether every value was concrete (inside a user's ``jit`` some are tracers)."""
    concrete = all([check_fields(getattr(params, section), section, cls.schema()) for section, cls in _SECTIONS])
    times = {}
    for kind in KINDS:
        part = getattr(params, kind)
        if part is None:
            continue
        concrete &= check_values(part)
        section = section_name(type(part))
        times.update({f"{section}.{name}": getattr(part, name)
                      for name, field in section_schema(kind, type(part)).items() if field.above_dt})
    check_above_dt(settings.dt, times)
    return concrete


__all__ = ["ConfigError", "check_params"]
