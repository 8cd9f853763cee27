"""The records of a falsification search: each method's log of the points it evaluated, and
the result :func:`~fmomr_jax.falsify` returns. Types only, so the search
(:mod:`~fmomr_jax.experiments.falsification`) and its outputs
(:mod:`~fmomr_jax.experiments.falsify_report`) both import them without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

OUTPUTS = ("margin", "margin_axes", "smooth_margin", "time_margin", "settling_time", "predicted", "within_bound",
           "status")
"""The outputs of each evaluated point, as :meth:`Evaluator.forward` returns them."""


@dataclass
class MethodLog:
    """Every point one method evaluated, in order, with the budget spent when it was."""

    method: str
    z: list = field(default_factory=list)
    outputs: list = field(default_factory=list)
    budget: list = field(default_factory=list)  # cumulative budget after each point
    step: list = field(default_factory=list)  # generation, descent step, or chunk
    spent: float = 0.0

    def add(self, z, outputs: dict, cost_each: float, step: int):
        z = np.asarray(z, np.float64)
        n = z.shape[0]
        self.z.append(z)
        self.outputs.append(outputs)
        self.budget.append(self.spent + cost_each * np.arange(1, n + 1))
        self.step.append(np.full(n, step, np.int64))
        self.spent += cost_each * n

    def charge(self, cost: float):
        """Spend budget on work that evaluates no new point (a gradient at points already logged)."""
        self.spent += cost

    def table(self) -> dict:
        """``{"z", "budget", "step", output names...}``, concatenated."""
        out = {"z": np.concatenate(self.z), "budget": np.concatenate(self.budget), "step": np.concatenate(self.step)}
        for k in OUTPUTS:
            out[k] = np.concatenate([o[k] for o in self.outputs])
        return out


@dataclass
class FalsifyResult:
    """What :func:`falsify` returns: the report (``report.json``'s content), the search's
    record (``search.json``), every evaluation (a dict of columns) and the verdict line."""

    report: dict
    """``report.json``'s content: per method the best margin found and the budget it took, the
    worst case re-simulated in float64 with the hard limits, the timings."""
    search: dict
    """``search.json``'s content: the search file's settings and the space."""
    evaluations: dict
    """Every evaluated point as columns (``method``, ``budget``, the searched values, ``margin``
    ...), as ``evaluations.parquet`` holds them."""
    verdict: str
    """The one-line verdict."""
    out: Path | None = None
    """The output directory, or None."""
    logs: dict = field(default_factory=dict)
    """Method -> its :class:`MethodLog`."""


__all__ = ["FalsifyResult", "MethodLog", "OUTPUTS"]
