"""One config field's kind, range and unit, and the check of a value against it.

The one validation engine: :data:`fmomr_jax.config.SCHEMA` is made of these, a component's
parameters declare theirs with :func:`fmomr_jax.model.components.param`, and the job tables
(``[sweep]``, ``[tune]``, ``[tune.objective]``, ``[falsify]``) declare their keys, ranges and
defaults the same way and are checked by :func:`check_table`. A bad value raises
:class:`~fmomr_jax.errors.ConfigError` with one line naming the field, the value and the range.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import math
import threading
import weakref
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
from jax.core import Tracer

from .errors import ConfigError, did_you_mean


class _NoDefault:
    def __repr__(self) -> str:
        return "NO_DEFAULT"


NO_DEFAULT: Any = _NoDefault()
"""A :class:`Field`'s default when it has none: :func:`check_table` requires the key."""


@dataclass(frozen=True)
class Field:
    """One config field. ``kind``: 'float', 'int', 'bool', 'choice', 'vector', 'rules', and for
    the job tables 'text' (a string), 'table' (a sub-table its job's parser reads) and 'list'
    (entries each checked against ``item``, at least ``min_size``, each once if ``distinct``).
    ``words``: strings accepted as themselves (``"measure"``); ``default``: the value of a key
    a table leaves out (:func:`check_table`)."""

    kind: str
    size: int = 0  # vector length (a scalar is broadcast to it)
    low: float | None = None
    high: float | None = None
    low_open: bool = True
    high_open: bool = True
    choices: tuple = ()
    allow_inf: bool = False
    doc: str = ""
    unit: str = ""
    above_dt: bool = False  # a time that must exceed settings.dt (a predefined time): the config checks it, the tuner keeps it
    default: Any = NO_DEFAULT
    item: "Field | None" = None
    min_size: int = 0
    distinct: bool = False
    words: tuple = ()

    @property
    def rank(self) -> int:
        """Array rank of the traced value, unbatched: 0 a scalar, 1 a vector, 2 the rules."""
        return {"vector": 1, "rules": 2}.get(self.kind, 0)

    def range_text(self, name: str = "x") -> str:
        words = "".join(f'"{w}" or ' for w in self.words)
        if words:
            return words + dataclasses.replace(self, words=()).range_text(name)
        if self.kind in ("text", "table"):
            return self.doc or ("text" if self.kind == "text" else "a table")
        if self.kind == "list":
            assert self.item is not None
            size = {0: "a list", 1: "a non-empty list"}.get(self.min_size, f"a list of at least {self.min_size} entries")
            once = ", each once" if self.distinct else ""
            return f"{size}, each {self.item.range_text('entry')}{once}"
        if self.kind == "choice":
            return f"one of {list(self.choices)}"
        if self.kind == "bool":
            return "true or false"
        parts = []
        if self.low is not None:
            parts.append(f"{self.low} {'<' if self.low_open else '<='} x")
        if self.high is not None:
            parts.append(f"x {'<' if self.high_open else '<='} {self.high}")
        text = " and ".join(parts) if parts else "any finite number"
        if self.low is not None and self.high is not None:
            text = f"{self.low} {'<' if self.low_open else '<='} x {'<' if self.high_open else '<='} {self.high}"
        text = text.replace(" x ", f" {name} ").replace("x <", f"{name} <") if text.startswith("x") else text.replace(" x", f" {name}")
        if self.allow_inf:
            text += " (inf or \"none\" for no limit)"
        if self.kind == "vector":
            text = f"a number or a list of {self.size} numbers, each {text}"
        if self.kind == "int":
            text = f"an integer, {text}"
        return text


def _fail(path, value, field: Field, why="is out of range"):
    raise ConfigError(f"{path} = {show_value(value)} {why}: allowed {field.range_text(path.split('.')[-1])}")


def show_value(value):
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return str(value).replace("'", '"') if not isinstance(value, bool) else str(value).lower()


def _number(path, value, field: Field) -> float:
    if isinstance(value, str) and field.allow_inf and value.lower() in ("none", "inf"):
        return math.inf
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, value, field, "has the wrong type")
    x = float(value)
    if math.isnan(x) or (math.isinf(x) and not (field.allow_inf and x > 0)):
        _fail(path, value, field, "is not finite")
    if field.low is not None and (x <= field.low if field.low_open else x < field.low):
        _fail(path, value, field)
    if field.high is not None and (x >= field.high if field.high_open else x > field.high):
        _fail(path, value, field)
    return x


_PLAIN = {"bool": bool, "text": str, "table": dict}


def check_value(path: str, value: Any, field: Field) -> Any:
    """Check one value against its field; return it normalised (floats, full-length lists)."""
    if isinstance(value, str) and value in field.words:
        return value
    if field.kind in _PLAIN:  # a value of one Python type, taken as it is
        if not isinstance(value, _PLAIN[field.kind]):
            _fail(path, value, field, "has the wrong type")
        return value
    if field.kind == "list":
        assert field.item is not None
        if not isinstance(value, (list, tuple)):
            _fail(path, value, field, "has the wrong type")
        if len(value) < field.min_size:
            _fail(path, list(value), field)
        try:
            out = [check_value(path, v, field.item) for v in value]
        except ConfigError as err:
            if field.item.kind != "choice":
                _fail(path, list(value), field)
            raise ConfigError(str(err).replace(f"{path} = ", f"{path}: ", 1)) from None  # the entry it names
        if field.distinct and len(set(map(repr, out))) != len(out):
            _fail(path, list(value), field, "names an entry twice")
        return out
    if field.kind == "choice":
        if value not in field.choices:
            raise ConfigError(
                f"{path} = {show_value(value)} is unknown: allowed {field.range_text()}{did_you_mean(value, field.choices)}"
            )
        return value
    if field.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                _fail(path, value, field, "has the wrong type")
        _number(path, value, field)
        return int(value)
    if field.kind == "float":
        return _number(path, value, field)
    if field.kind == "vector":
        if isinstance(value, (list, tuple)):
            if len(value) != field.size:
                _fail(path, value, field, f"has {len(value)} entries")
            return [_number(path, v, field) for v in value]
        return [_number(path, value, field)] * field.size
    if field.kind == "rules":
        arr = value if isinstance(value, (list, tuple)) else [value]
        try:
            a = np.asarray(arr, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{path} = {show_value(value)} has the wrong type: allowed {field.doc}") from None
        if a.ndim > 2 or a.size == 0 or (a.ndim == 2 and a.shape[1] != 4) or not np.all(np.isfinite(a)):
            raise ConfigError(f"{path} = {show_value(value)} has the wrong shape: allowed {field.doc}, finite")
        if field.low is not None and np.any(a <= field.low):
            raise ConfigError(f"{path} = {show_value(value)} is out of range: allowed {field.doc}, each > 0")
        return value if isinstance(value, (list, tuple)) else float(value)
    raise AssertionError(field.kind)


def check_table(section: str, table: Any, fields: dict[str, Field]) -> dict:
    """A job table (``[sweep]``, ``[tune]``, ...) checked against its declared ``fields``: every
    key known, every value in its field's range (normalised), every key left out given its
    field's default. One line naming the key, the value and the range if not.

    Raises:
      ConfigError: an unknown key (with the nearest known one), a value out of range, a
        required key missing, or a table that is not a table.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"[{section}] = {show_value(table)} has the wrong type: allowed a table with keys "
                          f"{sorted(fields)}")
    for key in table:
        if key not in fields:
            raise ConfigError(f"{section}.{key} is not a known key: allowed {sorted(fields)}"
                              f"{did_you_mean(str(key), fields)}")
    out = {}
    for key, field in fields.items():
        if key in table:
            out[key] = check_value(f"{section}.{key}", table[key], field)
        elif field.default is not NO_DEFAULT:
            out[key] = copy.deepcopy(field.default)  # a {} default is the table's own: never shared
        else:
            raise ConfigError(f"{section}.{key} is missing: allowed {field.range_text(key)}")
    return out


def defaults(fields: dict[str, Field]) -> dict:
    """The default of each field that has one (a job spec's dataclass defaults come from here)."""
    return {k: f.default for k, f in fields.items() if f.default is not NO_DEFAULT}


# ---------------------------------------------------------------------------------------------
# Concrete arrays: the values a type holds (a component's parameters, the robot's constants)
# ---------------------------------------------------------------------------------------------

FIELD_KEY = "fmomr_field"
"""The ``dataclasses.field`` metadata key under which a type's field carries its :class:`Field`."""


def is_concrete(value) -> bool:
    """Whether ``value`` is a number or an array whose entries can be read on the host: not a
    tracer (inside a user's ``jit``, ``grad`` or ``vmap`` values are abstract and are not
    checked), not a shape (``jax.ShapeDtypeStruct``), not None or an object of another kind."""
    if isinstance(value, Tracer):
        return False
    return isinstance(value, (int, float, np.ndarray, np.generic, jax.Array, list, tuple))


def _entry(value):
    """One entry of an array as the Python number a config would give (``0.7``, ``3``)."""
    return value.item() if isinstance(value, np.generic) else value


def check_array(path: str, value: Any, field: Field) -> None:
    """Check a concrete value of any shape (a batch of runs, a vector over axes) entry by entry
    against ``field``: the message of :func:`check_value` for the first entry out of range, the
    same line the config gives for that value, and the run where a batch holds it.

    The check of a type's values where the type is made (:class:`~fmomr_jax.params.RobotParams`,
    a :func:`~fmomr_jax.model.components.component`), and of the params at each entry point
    (:func:`fmomr_jax.validation.check_params`). Not a tracer's: see :func:`is_concrete`.

    Raises:
      ConfigError: an entry of the wrong type, not finite, or out of range; one line.
    """
    if field.kind not in ("float", "int", "vector", "rules"):
        return  # a choice, a flag or a text is a static option, checked where it is read
    # A JAX array is immutable: one that passed against this field passes again (the door
    # checks params made of the same leaves again and again, as fm.replace rebuilds them).
    memo = isinstance(value, jax.Array) and not isinstance(value, Tracer)
    if memo and _ARRAYS.get(value) in (field,):
        return
    _check_entries(path, value, field)
    if memo:
        _ARRAYS.put(value, field)


class WeakLRU:
    """A bounded map from objects, by identity and held weakly (a new object given a freed
    one's id is not mistaken for it), to a value; the least recently used goes first."""

    def __init__(self, size: int):
        self._items: collections.OrderedDict = collections.OrderedDict()
        self._size = size
        self._lock = threading.Lock()

    def get(self, obj):
        # No lock on the read path (the door's hot path): a dict read is atomic under the GIL,
        # and an entry evicted by another thread meanwhile is only not moved.
        item = self._items.get(id(obj))
        if item is None or item[0]() is not obj:
            return None
        try:
            self._items.move_to_end(id(obj))
        except KeyError:
            pass
        return item[1]

    def put(self, obj, value) -> None:
        try:
            ref = weakref.ref(obj)
        except TypeError:  # no weak reference: not remembered
            return
        with self._lock:
            self._items[id(obj)] = (ref, value)
            self._items.move_to_end(id(obj))
            while len(self._items) > self._size:
                self._items.popitem(last=False)


_ARRAYS = WeakLRU(8192)
"""The JAX arrays that passed, each with the field it passed against."""


def mark_passed(array, field: Field) -> None:
    """Remember a JAX array as passed against ``field``: the value it was cast from was
    checked (:func:`fmomr_jax.replace` checks the value as given, then casts it to the leaf's
    dtype), so the component made of it does not check it again."""
    if isinstance(array, jax.Array) and not isinstance(array, Tracer):
        _ARRAYS.put(array, field)


class Passed:
    """Immutable objects (components, the robot's, limits' and start's values) whose concrete
    values passed their check, by identity and held weakly, so that the check at a loop's door
    skips an object checked where it was made. Bounded: the least recently used goes first."""

    def __init__(self, size: int = 4096):
        self._seen = WeakLRU(size)

    def __contains__(self, obj) -> bool:
        return self._seen.get(obj) is True

    def add(self, obj) -> None:
        """Remember ``obj`` (an object without weak references is not remembered)."""
        self._seen.put(obj, True)


PASSED = Passed()
"""The objects whose every value was concrete and passed (:func:`fmomr_jax.model.components.check_values`,
the robot's types when made, :func:`fmomr_jax.validation.check_params`)."""


def check_fields(part, section: str, schema: dict[str, Field], declared=None, validate=None) -> bool:
    """Check the concrete values of an immutable object's fields (a component, the robot's
    constants) against ``schema``, named ``section.KEY``, then ``validate()``; remembered in
    :data:`PASSED` once every value was concrete and passed, and skipped after that.

    Args:
      part: the object.
      section: the config section its fields are named in (``"outer"``, ``"robot"``).
      schema: name -> :class:`Field` of the fields to check.
      declared: the names declared with a range; another field holding something that is not a
        number is left alone (None: every field is declared).
      validate: a cross-field check to run after the fields' own (None: none).

    Returns:
      Whether every value was concrete (inside a user's jit some are tracers, not checked).

    Raises:
      ConfigError: the config's line for the first value out of range.
    """
    if part in PASSED:  # checked when it was made, and nothing in it can change
        return True
    concrete = True
    for name, field in schema.items():
        value = getattr(part, name)
        if not is_concrete(value):
            concrete = False
            continue
        if declared is not None and name not in declared and np.asarray(value).dtype.kind not in "biuf":
            continue  # an undeclared field holding something else: the user's own business
        check_array(f"{section}.{name}", value, field)
    if validate is not None:
        validate()
    if concrete:
        PASSED.add(part)
    return concrete


def check_known(section: str, changes, names) -> None:
    """Refuse a change of a field an object does not have: ``settings.satur is not a known
    key: allowed [...] (did you mean 'saturation'?)``.

    Raises:
      ConfigError: the first unknown name, with the nearest known one.
    """
    names = list(names)
    unknown = [k for k in changes if k not in names]
    if unknown:
        raise ConfigError(f"{section}.{unknown[0]} is not a known key: allowed {sorted(names)}"
                          f"{did_you_mean(unknown[0], names)}")


def _check_entries(path: str, value: Any, field: Field) -> None:
    try:
        a = np.asarray(value)
    except Exception:  # noqa: BLE001 - an object that is not an array is the loop's to refuse
        return
    if a.dtype.kind not in "biuf":
        raise ConfigError(f"{path} = {show_value(_shown(a))} has the wrong type: allowed {field.range_text(path.split('.')[-1])}")
    if a.dtype.kind == "b":
        _fail(path, _shown(a), field, "has the wrong type")
    x = a.astype(float)
    ok = ~np.isnan(x)
    ok &= ~np.isinf(x) | ((x > 0) if field.allow_inf else False)
    low, high = field.low, field.high
    if field.kind == "rules":
        if low is not None:
            ok &= x > low
    else:
        if low is not None:
            ok &= (x > low) if field.low_open else (x >= low)
        if high is not None:
            ok &= (x < high) if field.high_open else (x <= high)
        if field.kind == "int":
            ok &= np.where(np.isfinite(x), x == np.floor(x), False)
    if ok.all():
        return
    index = np.unravel_index(int(np.argmin(ok.reshape(-1))), ok.shape) if ok.ndim else ()
    entry = _entry(a[index]) if ok.ndim else _entry(a[()])
    where = _where(index, a.ndim - field.rank, a.shape)
    if field.kind == "rules":  # check_value's lines for a rule base
        if not np.isfinite(x[index]):
            raise ConfigError(f"{path} = {show_value(entry)} is not finite{where}: allowed {field.doc}, finite")
        raise ConfigError(f"{path} = {show_value(entry)} is out of range{where}: allowed {field.doc}, each > 0")
    value_x = x[index] if ok.ndim else x[()]
    if np.isnan(value_x) or (np.isinf(value_x) and not (field.allow_inf and value_x > 0)):
        why = "is not finite"
    elif field.kind == "int" and value_x != np.floor(value_x):
        why = "has the wrong type"
    else:
        why = "is out of range"
    # _fail's line, with the run of a batch: the config's message for the same value.
    raise ConfigError(f"{path} = {show_value(entry)} {why}{where}: allowed {field.range_text(path.split('.')[-1])}")


def _shown(a: np.ndarray):
    return a.tolist() if a.size <= 8 else f"an array of shape {a.shape}"


def _where(index: tuple, batch_axes: int, shape) -> str:
    """`` (run 3 of 16)`` for an entry of a batch (an array with more axes than its field)."""
    if batch_axes <= 0 or not index:
        return ""
    runs = index[:batch_axes]
    return f" (run {', '.join(map(str, runs))} of {' x '.join(map(str, shape[:batch_axes]))})"


def check_above_dt(dt: float, times: dict[str, Any]) -> None:
    """Every predefined time (a field declared ``above_dt``) exceeds the sample time:
    ``times`` maps each such field's path to its value (a number or an array).

    Raises:
      ConfigError: ``settings.dt`` at or above the shortest, naming it.
    """
    # np.asarray first: a jnp reduction inside a user's jit would be staged out, not computed.
    given = {path: value for path, value in times.items() if is_concrete(value) and np.size(value)}
    if not given:
        return
    lowest = {path: float(np.min(np.asarray(value, float))) for path, value in given.items()}
    shortest = min(lowest, key=lowest.__getitem__)
    value = given[shortest]
    if dt >= lowest[shortest]:
        shown = value if isinstance(value, (int, float, list)) else np.asarray(value).tolist()
        raise ConfigError(f"settings.dt = {dt} is out of range: allowed 0 < dt < {shortest} = {shown}")
