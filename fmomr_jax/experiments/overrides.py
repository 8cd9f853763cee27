"""How a job's Python arguments act on a spec it is given, the same for every job.

``fm.sweep``, ``fm.compare``, ``fm.falsify`` and verify take a file or a spec their loader
made. An argument that overrides a file's value (``runs``, ``seed``, ``chunk``, a budget)
overrides the spec's the same way, checked against the job table's field
(:func:`with_table_values`); ``sets`` cannot act on a spec, whose config is resolved already,
and is refused (:func:`refuse_sets`). No argument is accepted and ignored.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from ..errors import ConfigError
from ..fields import Field, check_value


def with_table_values(spec, section: str, fields: dict[str, Field], values: dict[str, Any],
                      parse: dict[str, Callable] | None = None):
    """``spec`` (a frozen dataclass with a ``table``, its job table as given) with the entries
    of ``values`` that are not None overridden, each checked as in a job file
    (``runs=0``: ``sweep.runs = 0 is out of range ...``), and recorded in its table.

    Args:
      spec: the job's spec (``SweepSpec``, ``CompareSpec``, ``FalsifySpec``).
      section: the job table's name (``"sweep"``), for the messages.
      fields: the job table's fields (``SWEEP_TABLE``).
      values: name -> the new value, None to keep the spec's.
      parse: name -> a function that checks and converts that value instead of its field.

    Returns:
      The spec, changed where a value is given (the same object where none is).

    Raises:
      ConfigError: a value out of its range.
    """
    given = {name: value for name, value in values.items() if value is not None}
    if not given:
        return spec
    parse = parse or {}
    checked = {name: parse[name](value) if name in parse else check_value(f"{section}.{name}", value, fields[name])
               for name, value in given.items()}
    # The table keeps the values as given (as a file's does); the spec's fields the checked ones.
    table = {**spec.table, **{name: (given if name in parse else checked)[name] for name in given}}
    return dataclasses.replace(spec, **checked, table=table)


def refuse_sets(sets, spec, loader: str) -> None:
    """Refuse ``sets`` given with a spec: its config is resolved already, so they would change
    nothing.

    Args:
      sets: the ``SECTION.KEY=VALUE`` overrides given.
      spec: the spec given in place of a file.
      loader: the function that takes a file and the sets (``"load_sweep"``), for the message.

    Raises:
      ConfigError: ``sets`` is not empty.
    """
    if sets:
        raise ConfigError(f"sets = {list(sets)!r} with a {type(spec).__name__}: its config is resolved already, so "
                          f"they would change nothing: allowed {loader}(FILE, sets=...) and the spec it returns, or "
                          f"the file with sets")


__all__ = ["refuse_sets", "with_table_values"]
