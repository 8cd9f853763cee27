"""The set a falsification searches: ``[falsify.vary]``, its coordinates and projection.

``[falsify.vary]`` uses the sweep's format (:mod:`fmomr_jax.experiments.distributions`) for bounded sets,
plus ``box`` for a vector field searched component by component::

    [falsify.vary]
    initial.pose = { disk = 1.0, heading = [-0.5, 0.5] }  # start position in a disk, heading offset
    outer.T_y = { uniform = [0.3, 0.5] }                  # an interval (a vector field: one number for all)
    limits.torque = { log_uniform = [1e2, 1e4] }           # an interval searched in log units
    disturbance.phase = { box = [0.0, 6.283] }             # each component in [low, high]
    disturbance.amplitude = { box = [[0, 0, 0, 0], [50, 50, 50, 60]] }  # per-component bounds

Only the measure a distribution puts on the set is dropped: a falsification searches the set,
and ``random`` draws from it uniformly (the disk uniform by area, as a sweep does).

**Coordinates.** Every method works in normalised coordinates z: an interval or a box
component is z in [0, 1] (x = low + (high - low) z; log units for ``log_uniform``), the disk is
(z_x, z_y) in the unit disk (position = centre + R z) and z_h in [0, 1] for the heading offset.
:meth:`SearchSpace.project` maps any z to the nearest point of that set (clip; the disk:
radial), :meth:`SearchSpace.from_unit` maps the unit cube onto it (uniform measure: radius
R sqrt(u)), :meth:`SearchSpace.apply` sets the fields of a :class:`~fmomr_jax.params.Params`
from z, traceable (gradients flow from z to the margin).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from ..config import check_path, field_is_traced, merge, schema_for, validate
from ..errors import ConfigError
from . import distributions as D

KINDS = ("uniform", "log_uniform", "disk", "box")


@dataclass(frozen=True)
class Entry:
    """One searched field: ``size`` coordinates starting at ``offset`` in z."""

    path: str
    kind: str
    offset: int
    size: int
    low: tuple = ()  # per coordinate (uniform, log_uniform, box), natural units
    high: tuple = ()
    width: int = 0  # the field's vector length (0: a scalar field)
    radius: float = 0.0  # disk
    centre: tuple = (0.0, 0.0, 0.0)  # disk: x, y and the reference heading
    heading: tuple = (0.0, 0.0)  # disk: heading offset range
    spec: tuple = field(default=(), compare=False, hash=False)  # as written, (key, value) pairs, for the record


def _where(path):
    return f"falsify.vary.{path}"


def _from_sweep_error(err: ConfigError) -> ConfigError:
    return ConfigError(str(err).replace("sweep.vary.", "falsify.vary.").replace("[sweep.vary]", "[falsify.vary]"))


def _bounds_list(path, value, width, what):
    """``box``'s low or high: a number (every component) or ``width`` numbers."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [float(value)] * width
    if isinstance(value, list) and len(value) == width and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    raise ConfigError(f"{_where(path)}: box {what} = {value!r} has the wrong type: allowed a number or a list of "
                      f"{width} numbers")


def _parse_box(path, spec, cfg_data, schema) -> tuple[tuple, tuple, int]:
    extra = [k for k in spec if k != "box"]
    if extra:
        raise ConfigError(f"{_where(path)}: {extra[0]!r} is not a key of a box: allowed ['box']")
    try:  # a known SECTION.KEY, else one line saying which are
        check_path(path, schema, what="falsify.vary.")
    except ConfigError as err:
        text = str(err)
        raise ConfigError(text if text.startswith("falsify.vary.") else f"falsify.vary.{text}") from None
    if not field_is_traced(path, schema):
        raise ConfigError(f"{_where(path)} is not a traced field: allowed SECTION.KEY outside [settings] and "
                          f"[components]")
    section, key = path.split(".")
    field_ = schema[section][key]
    if field_.kind not in ("vector", "float"):
        raise ConfigError(f"{_where(path)} is a {field_.kind} field: allowed a number or a vector field")
    width = field_.size if field_.kind == "vector" else 1
    box = spec["box"]
    if not (isinstance(box, list) and len(box) == 2):
        raise ConfigError(f"{_where(path)}: box = {box!r} has the wrong type: allowed [low, high], each a number "
                          f"or a list of {width} numbers")
    lows, highs = (_bounds_list(path, v, width, w) for v, w in zip(box, ("low", "high")))
    for j, (lo, hi) in enumerate(zip(lows, highs)):
        try:  # the field's range and the sweep's path rules, component by component
            D.parse_one(path, {"uniform": [lo, hi]}, D.reference_start(cfg_data), schema)
        except ConfigError as err:
            raise ConfigError(str(_from_sweep_error(err)).replace("uniform", f"box component {j}", 1)) from None
    return tuple(lows), tuple(highs), (field_.size if field_.kind == "vector" else 0)


@dataclass(frozen=True)
class SearchSpace:
    """The searched set: its entries and the dimension of z.

    A point of the set is a vector z of :attr:`dim` normalised coordinates: each ``uniform``,
    ``log_uniform`` or ``box`` coordinate in [0, 1], a start pose's ``disk`` as (x, y) in the
    unit disk and its heading in [0, 1]. :meth:`values` maps z to the fields' natural units.
    """

    entries: tuple
    """The ``[falsify.vary]`` entries, one per searched path, each with its offset in z."""

    @property
    def dim(self) -> int:
        """The number of coordinates of z."""
        return sum(e.size for e in self.entries)

    # -- sets and maps in z ---------------------------------------------------------------

    def centre(self) -> np.ndarray:
        """The centre of the set in z (CMA-ES's first mean)."""
        z = np.full(self.dim, 0.5)
        for e in self.entries:
            if e.kind == "disk":
                z[e.offset:e.offset + 2] = 0.0
        return z

    def project(self, z):
        """The nearest point of the set to each z.

        Args:
          z: points, ``Float[Array, "... dim"]`` (a jax or a NumPy array).

        Returns:
          The projected points, the same shape and array type.
        """
        xp = jnp if isinstance(z, jnp.ndarray) and not isinstance(z, np.ndarray) else np
        parts = []
        for e in self.entries:
            zi = z[..., e.offset:e.offset + e.size]
            if e.kind == "disk":
                xy, h = zi[..., :2], zi[..., 2:]
                r = xp.sqrt(xp.sum(xy**2, axis=-1, keepdims=True))
                scale = xp.where(r > 1.0, 1.0 / xp.maximum(r, 1.0), 1.0)
                parts.append(xp.concatenate([xy * scale, xp.clip(h, 0.0, 1.0)], axis=-1))
            else:
                parts.append(xp.clip(zi, 0.0, 1.0))
        return xp.concatenate(parts, axis=-1)

    def contains(self, z, tol: float = 1e-12) -> np.ndarray:
        """Whether each z lies in the set.

        Args:
          z: points, ``Float[Array, "... dim"]``.
          tol: the slack allowed at the boundary.

        Returns:
          ``Bool[ndarray, "..."]``.
        """
        z = np.asarray(z, np.float64)
        ok = np.ones(z.shape[:-1], bool)
        for e in self.entries:
            zi = z[..., e.offset:e.offset + e.size]
            if e.kind == "disk":
                ok &= np.sum(zi[..., :2] ** 2, axis=-1) <= 1.0 + tol
                ok &= (zi[..., 2] >= -tol) & (zi[..., 2] <= 1.0 + tol)
            else:
                ok &= np.all((zi >= -tol) & (zi <= 1.0 + tol), axis=-1)
        return ok

    def from_unit(self, u) -> np.ndarray:
        """Points of the unit cube -> z, uniform over the set (the disk by area).

        Args:
          u: points of the unit cube, ``Float[ndarray, "n dim"]`` (a Sobol or Latin-hypercube design).

        Returns:
          z, ``Float[ndarray, "n dim"]``.
        """
        u = np.asarray(u, np.float64)
        z = u.copy()
        for e in self.entries:
            if e.kind == "disk":
                o = e.offset
                r, a = np.sqrt(u[:, o]), 2.0 * np.pi * u[:, o + 1]
                z[:, o], z[:, o + 1] = r * np.cos(a), r * np.sin(a)
        return z

    def values(self, z) -> dict:
        """z -> the searched fields' values in natural units (traceable).

        Args:
          z: points, ``Float[Array, "... dim"]``.

        Returns:
          ``{path: value}``, jax arrays with the leading axes of ``z`` (a start pose: ``(..., 3)``).
        """
        z = jnp.asarray(z)
        out = {}
        for e in self.entries:
            zi = z[..., e.offset:e.offset + e.size]
            if e.kind == "disk":
                (cx, cy, ch), (h0, h1), R = e.centre, e.heading, e.radius
                out[e.path] = jnp.stack([cx + R * zi[..., 0], cy + R * zi[..., 1], ch + h0 + (h1 - h0) * zi[..., 2]],
                                        axis=-1)
                continue
            low, high = jnp.asarray(e.low, z.dtype), jnp.asarray(e.high, z.dtype)
            if e.kind == "log_uniform":
                x = jnp.exp(jnp.log(low) + (jnp.log(high) - jnp.log(low)) * zi)
            else:
                x = low + (high - low) * zi
            if not (e.kind == "box" and e.width):  # one coordinate: a number (a box on a number too)
                x = x[..., 0]
                if e.width:  # one number for every component, as a sweep does
                    x = jnp.repeat(x[..., None], e.width, axis=-1)
            out[e.path] = x
        return out

    def apply(self, params, z):
        """``params`` with the searched fields set from one z (unbatched; traceable).

        Args:
          params: the search's :class:`~fmomr_jax.Params`.
          z: one point, ``Float[Array, "dim"]``.

        Returns:
          New :class:`~fmomr_jax.Params`.
        """
        from ..params import replace

        return replace(params, **self.values(z))

    def inputs(self, z) -> dict:
        """One z -> the values as a config file writes them.

        Args:
          z: one point, ``Float[Array, "dim"]``.

        Returns:
          ``{path: float or list}``.
        """
        out = {}
        for path, value in self.values(np.asarray(z, np.float64)).items():
            value = np.asarray(value, np.float64)
            out[path] = float(value) if value.ndim == 0 else [float(v) for v in value]
        return out

    def columns(self, z) -> dict:
        """Points -> flat table columns of their natural values: ``initial.pose.x`` ...,
        ``path`` for a scalar, ``path[j]`` for a box component.

        Args:
          z: points, ``Float[ndarray, "n dim"]``.

        Returns:
          ``{column: Float[ndarray, "n"]}``.
        """
        values = {k: np.asarray(v, np.float64) for k, v in self.values(np.asarray(z, np.float64)).items()}
        cols = {}
        for e in self.entries:
            v = values[e.path]
            if e.kind == "disk":
                for j, name in enumerate(D.POSE_COLUMNS):
                    cols[name] = v[:, j]
            elif e.kind == "box" and e.width:
                for j in range(e.width):
                    cols[f"{e.path}[{j}]"] = v[:, j]
            else:
                cols[e.path] = v if v.ndim == 1 else v[:, 0]
        return cols

    def describe(self) -> list[str]:
        """One line per entry, as the search file writes it (``outer.T_y = {uniform = [...]}``)."""
        return [f"{e.path} = {{{', '.join(f'{k} = {v}' for k, v in e.spec)}}}" for e in self.entries]


def parse_space(table: dict, cfg_data: dict) -> SearchSpace:
    """Parse and validate ``[falsify.vary]`` against the config (its schema, with the components'
    sections, and each end of every interval: dt < T and the like), before anything compiles.

    Raises:
      ConfigError: one line naming the field, the value and the allowed range.
    """
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"[falsify.vary] = {table!r} is empty or not a table: allowed at least one field = "
                          f"{{ uniform = [low, high] }}, {{ log_uniform = ... }}, {{ box = [low, high] }} or "
                          f"initial.pose = {{ disk = R, heading = [low, high] }}")
    schema = schema_for(cfg_data)
    flat = D.canonical_table(_flatten(table), schema, cfg_data.get("components"), "falsify.vary.")
    entries: list[Entry] = []
    offset = 0
    for path, spec in flat.items():
        if isinstance(spec, dict) and "box" in spec:
            low, high, width = _parse_box(path, spec, cfg_data, schema)
            entry = Entry(path, "box", offset, len(low), low, high, width, spec=tuple(spec.items()))
        else:
            try:
                d = D.parse_vary({path: spec}, cfg_data)[0]
            except ConfigError as err:
                raise _from_sweep_error(err) from None
            if d.kind not in KINDS:
                raise ConfigError(f"{_where(path)}: {d.kind} is not a bounded set to search: allowed one of "
                                  f"{list(KINDS)}")
            if d.static:
                raise ConfigError(f"{_where(path)} cannot be searched: a static setting changes the compiled "
                                  f"loop; allowed traced fields")
            section, key = path.split(".")
            field_ = schema[section][key]
            if d.kind == "disk":
                entry = Entry(path, "disk", offset, 3, radius=d.args[0], centre=d.centre, heading=d.heading,
                              spec=tuple(spec.items()))
            else:
                entry = Entry(path, d.kind, offset, 1, (d.args[0],), (d.args[1],),
                              field_.size if field_.kind == "vector" else 0, spec=tuple(spec.items()))
        if any(e.path == path for e in entries):
            raise ConfigError(f"{_where(path)} is given twice: allowed each field once")
        entries.append(entry)
        offset += entry.size
    space = SearchSpace(tuple(entries))
    _check_corners(space, cfg_data)
    return space


def _flatten(table: dict, prefix: str = "") -> dict:
    """Nested or dotted keys alike; a dict with a kind key (box included) is a spec."""
    out = {}
    for key, value in table.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        is_spec = isinstance(value, dict) and any(k in D.KINDS or k == "box" for k in value)
        if isinstance(value, dict) and not is_spec and "." not in path:
            out.update(_flatten(value, path))
        else:
            out[path] = value
    return out


def _check_corners(space: SearchSpace, cfg_data: dict) -> None:
    """The whole config stays valid at each end of every searched interval (dt < T, ...)."""
    for e in space.entries:
        if e.kind == "disk":
            continue
        for z in (0.0, 1.0):
            value = space.inputs(_at(space, e, z))[e.path]
            section, key = e.path.split(".")
            try:
                validate(merge(cfg_data, {section: {key: value}}))
            except ConfigError as err:
                raise ConfigError(f"{_where(e.path)} at {value}: {err}") from None


def _at(space: SearchSpace, entry: Entry, value: float) -> np.ndarray:
    z = space.centre()
    z[entry.offset:entry.offset + entry.size] = value
    return z


__all__ = ["Entry", "KINDS", "SearchSpace", "parse_space"]

