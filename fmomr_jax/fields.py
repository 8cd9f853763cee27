"""One config field's kind, range and unit, and the check of a value against it.

The one validation engine: :data:`fmomr_jax.config.SCHEMA` is made of these, a component's
parameters declare theirs with :func:`fmomr_jax.model.components.param`, and the ``[sweep]`` and
``[tune]`` tables check their bounds with the same :func:`check_value`. A bad value raises
:class:`~fmomr_jax.errors.ConfigError` with one line naming the field, the value and the range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ConfigError, did_you_mean


@dataclass(frozen=True)
class Field:
    """One config field. ``kind``: 'float', 'int', 'bool', 'choice', 'vector', 'rules'."""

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

    @property
    def rank(self) -> int:
        """Array rank of the traced value, unbatched: 0 a scalar, 1 a vector, 2 the rules."""
        return {"vector": 1, "rules": 2}.get(self.kind, 0)

    def range_text(self, name: str = "x") -> str:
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


def check_value(path: str, value: Any, field: Field) -> Any:
    """Check one value against its field; return it normalised (floats, full-length lists)."""
    if field.kind == "bool":
        if not isinstance(value, bool):
            _fail(path, value, field, "has the wrong type")
        return value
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
