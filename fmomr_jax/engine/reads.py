"""Which parameters the closed loop reads: the check that refuses a setting that changes nothing.

A sweep over a gain the loop does not read runs, and every run comes out the same; a tuning of
it leaves it where it was. So every path a user names to change (``--set``, ``[sweep.vary]``,
``[tune] fields``, ``[falsify.vary]``, an explorer control) is checked here first, before
anything compiles: a path the loop as configured does not read is a one-line
:class:`~fmomr_jax.errors.ConfigError`.

"Does the loop read it" is not a hand list. The closed loop of the params' own components is
traced once (a few samples, every series recorded) and JAX's dead-code elimination of that
program says which of its inputs any output depends on (:func:`read_paths`). So a user's
component is checked the way the paper's are: a field its methods never use, the wheel loop's
m and sigma of the paper's h under the sliding-mode wheel law (``predefined_time.m_w`` with
``components.controller = "smc"``), the noise's standard deviations with the noise off, all come
out unread. The analysis is structural: a parameter that enters the program
counts as read even where its value happens not to matter (a limit that never binds).

The trace costs about as much as tracing one run: a median 0.41 s for the paper preset, first
in a fresh process, with fmomr_jax 0.1.0 on the project's 2-core AMD EPYC VM
(``benchmarks/read_check_cost.py``). It is cached per structure (the params' tree with its
component classes and options, and the settings), so a second check of the same loop,
whatever the values, is a look-up (0.4 ms).
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import jax
import jax.numpy as jnp

# JAX's own dead-code elimination (with its rules for scan, cond, while and jit): private, and
# pinned down by tests/test_reads.py, which fails if its behaviour or its place changes.
from jax._src.interpreters import partial_eval as _pe

from ..errors import ConfigError
from ..params import Params, Settings, leaf_path, resolve_path
from ..registry import KINDS

_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 64
_LOCK = threading.Lock()


def _trace_settings(settings: Settings) -> Settings:
    """The settings of the trace: a few samples, every series recorded (what is read does not
    depend on the horizon, and a recorded series counts as an output)."""
    return settings.replace(t_final=3 * settings.dt, record=True, checkpoint_segments=0)


def read_paths(params: Params, settings: Settings) -> frozenset[str]:
    """The paths in ``params`` (``outer.T_x``, ``robot.mass``, ``sensor.position_std``) of the
    leaves the closed loop under ``settings`` reads: those some metric, series or final state
    depends on. ``params`` unbatched."""
    from .closed_loop import simulate_unjitted

    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    trace_settings = _trace_settings(settings)
    key = (treedef, tuple((jnp.shape(x), jnp.result_type(x)) for _, x in leaves), trace_settings)
    with _LOCK:  # threads may check at once (a compilation ahead beside a job's own checks)
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    closed = jax.make_jaxpr(lambda p: simulate_unjitted(p, trace_settings))(params)
    _, used = _pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars), instantiate=False)
    out = frozenset(leaf_path(path) for (path, _), read in zip(leaves, used) if read)
    with _LOCK:
        _CACHE[key] = out
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return out


def _options(part) -> str:
    """A component's static options, ``enabled = false``: often why a field goes unread."""
    from ..fields import show_value
    from ..model.components import static_fields

    names = static_fields(type(part))
    return ", ".join(f"{n} = {show_value(getattr(part, n))}" for n in names)


def check_read(params: Params, settings: Settings, path: str, where: str = "") -> str:
    """Refuse ``path`` (a config path: ``outer.T_y``, its alias ``controller.T_y``, ``noise.seed``) if it
    names a parameter the loop as configured does not read; return its path in ``params``.

    Raises:
      ConfigError: one line, ``where`` then the path, the component it belongs to, why it is
        unread where that can be named (the predefined-time function in use, the component's
        options) and the parameters of that component the loop does read.
    """
    from ..model.components import describe

    try:
        resolved = resolve_path(params, path)
    except ValueError as err:  # a part the params do not hold, or one without that field
        raise ConfigError(f"{where}{err}") from None
    if resolved not in _leaf_paths(params):  # not a traced value of the params (a setting): not judged here
        return resolved
    read = read_paths(params, settings)
    if resolved in read:
        return resolved
    kind = resolved.partition(".")[0]
    part = getattr(params, kind)
    owner = describe(type(part)) if kind in KINDS else f"[{kind}]"
    why = []
    function = params.predefined_time
    if kind in ("outer", "inner") and function is not None:
        fields = ", ".join(type(function).schema()) or "none"
        why.append(f"the predefined-time function is {describe(type(function))}, with fields {fields}")
    options = _options(part) if kind in KINDS else ""
    if options:
        why.append(f"its options: {options}")
    reads = [p.partition(".")[2] for p in _leaf_paths(params) if p in read and p.startswith(kind + ".")]
    why.append(f"of {kind} it reads {', '.join(reads) if reads else 'nothing'}")
    raise ConfigError(f"{where}{path} changes nothing: the loop as configured does not read {resolved} of "
                      f"{owner} ({'; '.join(why)})")


def _leaf_paths(params: Params) -> list[str]:
    """Every leaf's path in ``params``, in the tree's order."""
    return [leaf_path(p) for p, _ in jax.tree_util.tree_flatten_with_path(params)[0]]


__all__ = ["check_read", "read_paths"]
