"""The tuned fields' constraints, by reparameterisation: each tuned field x is a smooth
function of an unconstrained variable u, from the field's range in the config's schema
intersected with the user's ``[tune.bounds]``:

    (low, high)  both finite:  x = low + (high - low) sigmoid(u)      e.g. m in (0, 1/2)
    (low, inf):                x = low + exp(u)                       e.g. T, sigma, k_d, Gamma_r > 0
    (-inf, high):              x = high - exp(-u)
    (-inf, inf):               x = u

The predefined times (every field declared ``above_dt``: the paper's T_x ... T_w, a user
law's own) also get low = settings.dt, since the config requires dt < T. Adam then steps in
log-units for the positive gains (scale-free) and in logits for the bounded ones; every tuned
value satisfies its constraint by construction and is reported in its natural unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..config import SCHEMA, check_path, field_is_traced
from ..errors import ConfigError
from ..params import Settings


@dataclass(frozen=True)
class Constraint:
    """The open interval (low, high) a tuned field lives in; +-inf for none."""

    path: str
    low: float
    high: float

    def to_natural(self, u):
        """x(u), elementwise (the table of the module docstring)."""
        lo, hi = self.low, self.high
        if math.isfinite(lo) and math.isfinite(hi):
            return lo + (hi - lo) * jax.nn.sigmoid(u)
        if math.isfinite(lo):
            return lo + jnp.exp(u)
        if math.isfinite(hi):
            return hi - jnp.exp(-u)
        return u

    def to_unconstrained(self, x, margin: float = 0.02):
        """u(x), the inverse; a start on (or past) a bound is moved ``margin`` inside it.

        ``margin`` is a share of the interval for a bounded field; a half-bounded field's start
        on or past its bound moves to low + margin * max(|low|, 1) (or high - ...), and any
        other start is kept exactly.
        """
        x = np.asarray(x, np.float64)
        lo, hi = self.low, self.high
        if math.isfinite(lo) and math.isfinite(hi):
            y = np.clip((x - lo) / (hi - lo), margin, 1.0 - margin)
            return np.log(y) - np.log1p(-y)
        if math.isfinite(lo):
            gap = x - lo
            return np.log(np.where(gap > 0, gap, margin * max(abs(lo), 1.0)))
        if math.isfinite(hi):
            gap = hi - x
            return -np.log(np.where(gap > 0, gap, margin * max(abs(hi), 1.0)))
        return x

    def describe(self) -> str:
        return f"{self.low:g} < {self.path.split('.')[-1]} < {self.high:g}"


def constraint_for(path: str, settings: Settings, bounds=None, schema=None) -> Constraint:
    """The constraint of a traced field: its schema range (``schema``: the config's,
    :func:`~fmomr_jax.config.schema_for`), dt < T, then the user's [low, high]."""
    schema = schema or SCHEMA
    section, _, key = path.partition(".")
    if section in schema and section not in ("settings", "components"):
        check_path(path, schema, what="tune.fields: ")  # a key the section lacks: the config's one line
    if not field_is_traced(path, schema):
        raise ConfigError(f"tune.fields: {path!r} is not a traced field: allowed SECTION.KEY outside [settings], "
                          f"e.g. outer.T_y")
    section, key = path.split(".")
    f = schema[section][key]
    if f.kind not in ("float", "vector"):
        raise ConfigError(f"tune.fields: {path} is a {f.kind} field: allowed a number or a vector field")
    low = -math.inf if f.low is None else float(f.low)
    high = math.inf if f.high is None else float(f.high)
    if f.above_dt:  # a predefined time: the config requires dt < T
        low = max(low, settings.dt)
    if bounds is not None:
        b_low, b_high = bounds
        if not b_low < b_high:
            raise ConfigError(f"tune.bounds.{path} = [{b_low}, {b_high}] has low >= high: allowed low < high")
        if b_high <= low or b_low >= high:
            raise ConfigError(f"tune.bounds.{path} = [{b_low}, {b_high}] is out of range: allowed inside "
                              f"({low:g}, {high:g})")
        low, high = max(low, b_low), min(high, b_high)
    return Constraint(path, low, high)


class Reparam:
    """Maps ``{path: u}`` (unconstrained, the optimiser's variables) to ``{path: x}``."""

    def __init__(self, constraints: list[Constraint]):
        self.constraints = {c.path: c for c in constraints}

    @property
    def paths(self):
        return tuple(self.constraints)

    def to_natural(self, u: dict) -> dict:
        return {p: self.constraints[p].to_natural(u[p]) for p in self.paths}

    def to_unconstrained(self, x: dict) -> dict:
        return {p: jnp.asarray(self.constraints[p].to_unconstrained(x[p])) for p in self.paths}


__all__ = ["Constraint", "Reparam", "constraint_for"]
