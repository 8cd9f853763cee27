"""Distributions over config fields and the start pose, sampled by (seed, run id) only.

A sweep file's ``[sweep.vary]`` table names config fields (``section.key``) and gives each a
distribution, as a one-key inline table (TOML dotted keys or quoted keys both work)::

    [sweep.vary]
    outer.T_y        = { uniform = [0.3, 1.0] }                 # low, high
    outer.T_x        = { normal = [1.0, 0.1], within = [0.5, 2] }  # mean, std; truncated
    limits.torque    = { log_uniform = [1e2, 1e5] }             # low, high (both > 0)
    settings.dt      = { choice = [1e-3, 2e-3] }                # uniform over the values
    noise.position_std = { grid = [0.0, 0.05, 0.1] }            # cartesian product of grids
    initial.pose     = { disk = 2.0, heading = [-1.5708, 1.5708] }

``disk`` (only for ``initial.pose``): the start position is uniform over a disk of that radius
(m) around ``centre`` (default: the reference position at t = 0, so the disk is a disk of
initial position error) and the start heading is the reference heading at t = 0 plus a
uniform draw from ``heading`` (rad; default [0, 0]).

A scalar distribution on a vector field (``limits.torque``: 4 wheels) gives every component
the same draw, as a scalar does in a config file. Static ``settings.*`` fields (they set the
sample count or the compiled structure) accept only ``choice`` and ``grid``; a sweep groups
its runs by static value and compiles once per group.

**Determinism.** Run ``i`` of a sweep with seed ``s`` draws every value from the counter-based
key ``fold_in(fold_in(key(s), stream), i)`` (threefry), where ``stream`` identifies the varied
field by its path. A run's values therefore depend on (seed, path, run id) only: not on chunk
size, on the order of the table, on other fields, or on the device. Grids are the exception
by design: run ``i`` takes grid cell ``i mod n_cells`` (first grid field slowest).
:func:`run_seeds` gives each run its own noise seed the same way.

Public API: :func:`parse_vary`, :func:`sample`, :func:`run_seeds`, :func:`apply`,
:func:`columns`, :class:`Distribution`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import (
    PAPER_CHOICES,
    SETTINGS_ALIASES,
    canonical_path,
    is_paper_choice,
    is_static_path,
    schema_for,
    setting_alias_value,
    validate_value,
)
from ..config import SCHEMA as _SCHEMA
from ..errors import ConfigError, did_you_mean
from ..params import POSE_COLUMNS

KINDS = ("uniform", "normal", "log_uniform", "choice", "grid", "disk")
STATIC_KINDS = ("choice", "grid")

# A component choice's draws come from the stream of the settings.* key it was (Distribution.stream).
_STREAM_NAMES = {".".join(target): f"settings.{key}" for key, target in SETTINGS_ALIASES.items()}

# Extra keys a kind accepts next to its own.
_EXTRA = {"normal": ("within",), "disk": ("heading", "centre")}
# Fields a sweep cannot vary: rule bases change shapes, the seed is set per run, enabled is static.
_FIXED = {
    "compensator.fnn_centres": "it sets the rule base's shape",
    "compensator.fnn_width": "it is tied to the rule base's shape",
    "noise.seed": "each run gets its own seed from (sweep seed, run id)",
    "noise.enabled": "it is static; use a separate sweep file",
    "noise.position_covariance": "vary noise.position_std instead",
    "noise.velocity_covariance": "vary noise.velocity_std instead",
    "settings.record": "sweeps keep no time series",
    "settings.checkpoint_segments": "it only matters for gradients",
}


@dataclass(frozen=True)
class Distribution:
    """One varied field. ``args`` are the kind's numbers; ``values`` for choice/grid."""

    path: str
    kind: str
    args: tuple = ()
    values: tuple = ()
    within: tuple | None = None  # truncation of a normal
    heading: tuple = (0.0, 0.0)  # disk: heading offset range, rad
    centre: tuple = (0.0, 0.0, 0.0)  # disk: centre of the disk (x, y) and reference heading
    spec: dict = field(default_factory=dict, compare=False, hash=False)  # as written, for the record

    @property
    def static(self) -> bool:
        return is_static_path(self.path)

    @property
    def stream(self) -> int:
        """A 31-bit stream id from the path (stable across Python runs, unlike ``hash``). A
        component choice that was a ``settings.*`` key draws from that key's stream, so a sweep
        that varies it draws what it drew under the old name."""
        name = _STREAM_NAMES.get(self.path, self.path)
        return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little") & 0x7FFFFFFF


# ---------------------------------------------------------------------------------------------
# Parsing and validation
# ---------------------------------------------------------------------------------------------


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    """``{"outer": {"T_y": {"uniform": ...}}}`` and ``{"outer.T_y": {...}}`` alike."""
    out = {}
    for key, value in table.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        is_spec = isinstance(value, dict) and any(k in KINDS for k in value)
        if isinstance(value, dict) and not is_spec and value and all(isinstance(v, dict) for v in value.values()) \
                and "." not in path:
            out.update(_flatten(value, path))
        else:
            out[path] = value
    return out


def _where(path: str) -> str:
    return f"sweep.vary.{path}"


def _show(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    if isinstance(value, str):
        return repr(value)
    return str(value).replace("'", '"')


def _numbers(path, spec, key, count=None) -> tuple:
    value = spec[key]
    ok = isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not ok or (count is not None and len(value) != count):
        shape = f"a list of {count} finite numbers" if count else "a list of finite numbers"
        raise ConfigError(f"{_where(path)}: {key} = {_show(value)} has the wrong type: allowed {shape}")
    return tuple(float(v) for v in value)


def _check_value(path: str, value, what: str, schema):
    """Validate one value a distribution can produce against the field's range."""
    try:
        validate_value(path, value, schema)
    except ConfigError as err:
        raise ConfigError(f"{_where(path)}: {what} {err}") from None


def parse_one(path: str, spec, reference_start=(0.0, 0.0, 0.0), schema=None) -> Distribution:
    """Parse and validate one ``path = {kind = ...}`` entry of ``[sweep.vary]``; ``schema``:
    the config's (:func:`~fmomr_jax.config.schema_for`, with its components' sections)."""
    schema = schema or _SCHEMA
    section, dot, key = path.partition(".")
    if section not in schema or not dot:
        raise ConfigError(f"{_where(path)} is not a known field: allowed SECTION.KEY with SECTION in "
                          f"{sorted(schema)}{did_you_mean(section, schema)}")
    if key not in schema[section]:
        raise ConfigError(f"{_where(path)} is not a known field: allowed keys of [{section}] are "
                          f"{sorted(schema[section])}{did_you_mean(key, schema[section])}")
    if path in _FIXED:
        raise ConfigError(f"{_where(path)} cannot vary: {_FIXED[path]}")
    if section == "components" and (key == "controller" or key in PAPER_CHOICES):
        _check_choices(path, spec)
    elif section == "components":
        raise ConfigError(f"{_where(path)} cannot vary: a component changes the loop's structure; allowed "
                          f"one sweep per component (set components.{key} in the file or with --set)")
    if not isinstance(spec, dict):
        raise ConfigError(f"{_where(path)} = {_show(spec)} has the wrong type: allowed an inline table such as "
                          f"{{ uniform = [low, high] }} with one of {list(KINDS)}")
    kinds = [k for k in spec if k in KINDS]
    if len(kinds) != 1:
        unknown = [k for k in spec if k not in KINDS]
        hint = did_you_mean(unknown[0], KINDS) if unknown else ""
        raise ConfigError(f"{_where(path)} = {_show(spec)} names {len(kinds)} distributions: allowed exactly one of "
                          f"{list(KINDS)}{hint}")
    kind = kinds[0]
    for extra in spec:
        if extra != kind and extra not in _EXTRA.get(kind, ()):
            allowed = [kind, *_EXTRA.get(kind, ())]
            raise ConfigError(f"{_where(path)}: {extra!r} is not a key of a {kind} distribution: allowed "
                              f"{allowed}{did_you_mean(extra, allowed)}")
    field_ = schema[section][key]
    if is_static_path(path) and kind not in STATIC_KINDS:
        raise ConfigError(f"{_where(path)}: {kind} cannot vary a static setting: allowed {list(STATIC_KINDS)} "
                          f"(runs are grouped by static value, one compilation each)")
    if kind == "disk" and path != "initial.pose":
        raise ConfigError(f"{_where(path)}: disk is only for initial.pose: allowed "
                          f"{[k for k in KINDS if k != 'disk']}")
    if path == "initial.pose" and kind != "disk":
        raise ConfigError(f"{_where(path)}: {kind} cannot vary the start pose: allowed "
                          f"{{ disk = RADIUS, heading = [low, high] }}")
    if field_.kind in ("choice", "bool") and kind not in STATIC_KINDS:
        raise ConfigError(f"{_where(path)}: {kind} cannot vary a {field_.kind} field: allowed {list(STATIC_KINDS)}")

    if kind in ("uniform", "log_uniform"):
        low, high = _numbers(path, spec, kind, 2)
        if not low < high:
            raise ConfigError(f"{_where(path)}: {kind} = {_show(spec[kind])} has low >= high: allowed low < high")
        if kind == "log_uniform" and low <= 0:
            raise ConfigError(f"{_where(path)}: log_uniform = {_show(spec[kind])} is out of range: "
                              f"allowed 0 < low < high")
        for v in (low, high):
            _check_value(path, v, f"{kind} bound", schema)
        return Distribution(path, kind, args=(low, high), spec=dict(spec))
    if kind == "normal":
        mean, std = _numbers(path, spec, kind, 2)
        if not std > 0:
            raise ConfigError(f"{_where(path)}: normal = {_show(spec[kind])} has std = {std}: allowed std > 0")
        within = None
        if "within" in spec:
            within = _numbers(path, spec, "within", 2)
            if not within[0] < within[1]:
                raise ConfigError(f"{_where(path)}: within = {_show(spec['within'])} has low >= high: "
                                  f"allowed low < high")
            for v in within:
                _check_value(path, v, "within bound", schema)
        elif field_.low is not None or field_.high is not None:
            raise ConfigError(f"{_where(path)}: normal = {_show(spec[kind])} can leave the field's range: allowed "
                              f"{field_.range_text(key)}; add within = [low, high] to truncate")
        return Distribution(path, kind, args=(mean, std), within=within, spec=dict(spec))
    if kind in STATIC_KINDS:
        values = spec[kind]
        if not isinstance(values, (list, tuple)) or not values:
            raise ConfigError(f"{_where(path)}: {kind} = {_show(values)} has the wrong type: allowed a non-empty list")
        for v in values:
            _check_value(path, v, f"{kind} value", schema)
        values = tuple(validate_value(path, v, schema) for v in values)
        # Vector fields take a scalar per value here (the same for every component).
        values = tuple(v[0] if isinstance(v, list) and len(set(v)) == 1 else v for v in values)
        if any(isinstance(v, list) for v in values):
            raise ConfigError(f"{_where(path)}: {kind} = {_show(spec[kind])} has a list value: allowed scalars "
                              f"(one value for every component)")
        return Distribution(path, kind, values=values, spec=dict(spec))
    # disk
    radius = spec["disk"]
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not (math.isfinite(radius) and radius >= 0):
        raise ConfigError(f"{_where(path)}: disk = {_show(radius)} is out of range: allowed a radius 0 <= disk, in m")
    heading = _numbers(path, spec, "heading", 2) if "heading" in spec else (0.0, 0.0)
    if heading[0] > heading[1]:
        raise ConfigError(f"{_where(path)}: heading = {_show(spec['heading'])} has low > high: allowed low <= high")
    centre = (_numbers(path, spec, "centre", 2) if "centre" in spec else tuple(reference_start[:2]))
    return Distribution(path, "disk", args=(float(radius),), heading=heading,
                        centre=(float(centre[0]), float(centre[1]), float(reference_start[2])), spec=dict(spec))


def reference_start(cfg_data: dict) -> tuple[float, float, float]:
    """The reference pose at t = 0 for a validated config (the disk's default centre)."""
    import jax.numpy as jnp

    from ..config import components_of

    reference = components_of(cfg_data)["reference"].from_section(cfg_data["reference"])
    pose, _ = reference.at(jnp.zeros((), jnp.float64))
    x, y, theta = (float(v) for v in np.asarray(pose))
    return x, y, theta


def parse_vary(table: dict, cfg_data: dict | None = None) -> list[Distribution]:
    """Parse ``[sweep.vary]`` into distributions, in the file's order.

    The order matters only for grids (first grid field slowest) and for which two fields a
    violation map shows; sampled values never depend on it.

    Args:
      table: the ``[sweep.vary]`` table as read from TOML (nested or quoted dotted keys).
      cfg_data: the validated base config (``Config.data``); gives the disk's default centre,
        the reference start. Without it the centre defaults to the origin.

    Raises:
      ConfigError: one line naming the field, the value and the allowed range.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"[sweep.vary] = {_show(table)} has the wrong type: allowed a table of field = distribution")
    start = reference_start(cfg_data) if cfg_data is not None else (0.0, 0.0, 0.0)
    schema = schema_for(cfg_data)
    flat = canonical_table(_flatten(table), schema, (cfg_data or {}).get("components"), "sweep.vary.")
    return [parse_one(path, spec, start, schema) for path, spec in flat.items()]


def canonical_vary(table: dict, where: str = "sweep.vary.") -> dict:
    """A ``[sweep.vary]``-style table, flat, each path under its one name."""
    return canonical_table(_flatten(table), None, where=where)


def _check_choices(path: str, spec) -> None:
    """A varied component choice picks among the paper's components (one compilation each); a
    component of the user's own is one sweep each."""
    section, _, key = path.partition(".")
    values = next((spec[k] for k in STATIC_KINDS if isinstance(spec, dict) and k in spec), None)
    if key == "controller" or not isinstance(values, (list, tuple)):
        return  # the schema's choice check and the kind check below say what is wrong
    for value in values:
        if not is_paper_choice(key, value):
            raise ConfigError(f"{_where(path)}: {_show(value)} is not one of the paper's {key} components: allowed "
                              f"{sorted(PAPER_CHOICES[key])}; a component of your own is one sweep each "
                              f"(set {path} in the file or with --set)")


def canonical_table(flat: dict, schema, named=None, where: str = "") -> dict:
    """``{path: value}`` with each path under its one name (``controller.T_y`` is ``outer.T_y``:
    :func:`~fmomr_jax.config.canonical_path`); a field named twice is an error."""
    out: dict = {}
    written: dict = {}
    for path, value in flat.items():
        try:
            name = canonical_path(path, schema, named)
        except ConfigError as err:
            raise ConfigError(f"{where}{err}") from None
        if name != path and path.startswith("settings.") and isinstance(value, dict):
            # settings.filter = { choice = [true, false] } is components.estimator's "kalman", "none".
            value = {k: ([setting_alias_value(path, v) for v in vs] if k in STATIC_KINDS and isinstance(vs, list)
                         else vs) for k, vs in value.items()}
        if name in out:
            raise ConfigError(f"{where}{name} is given twice (as {written[name]} and {path}): allowed each "
                              f"field once")
        out[name], written[name] = value, path
    return out


# ---------------------------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------------------------

_NOISE_STREAM = 0x5EED  # stream of the per-run noise seeds


def _uniforms(seed: int, stream: int, run_ids, count: int) -> np.ndarray:
    """``Float[ndarray, "n count"]`` uniforms in [0, 1) from key fold_in(fold_in(key(seed), stream), run id)."""
    import jax

    key = jax.random.fold_in(jax.random.key(int(seed)), int(stream))
    ids = np.asarray(run_ids, np.uint32)
    draw = jax.vmap(lambda i: jax.random.uniform(jax.random.fold_in(key, i), (count,), dtype="float64"))
    with jax.default_device(jax.devices("cpu")[0]):
        return np.asarray(draw(ids), np.float64)


def _normal_quantile(u):
    import jax.scipy.special as jsp

    return np.asarray(jsp.ndtri(np.asarray(u, np.float64)))


def _normal_cdf(x):
    import jax.scipy.special as jsp

    return float(jsp.ndtr(np.float64(x)))


def grid_size(distributions) -> int:
    return int(np.prod([len(d.values) for d in distributions if d.kind == "grid"], dtype=np.int64))


def _grid_indices(distributions, run_ids) -> dict[str, np.ndarray]:
    """Run i -> cell i mod n_cells of the cartesian product, first grid field slowest."""
    grids = [d for d in distributions if d.kind == "grid"]
    cells = np.asarray(run_ids, np.int64) % max(grid_size(grids), 1)
    out = {}
    for d in reversed(grids):
        out[d.path] = cells % len(d.values)
        cells = cells // len(d.values)
    return out


def _ids(n, offset, run_ids):
    ids = np.arange(offset, offset + n, dtype=np.int64) if run_ids is None else np.asarray(run_ids, np.int64)
    if ids.size and (ids.min() < 0 or ids.max() >= 2**32):
        raise ConfigError(f"sweep.runs = {int(ids.max()) + 1} is out of range: allowed 0 < runs <= 2**32")
    return ids


def sample(distributions, n: int, seed: int, offset: int = 0, run_ids=None) -> dict[str, np.ndarray]:
    """Draw runs ``offset .. offset + n - 1`` (or the given ``run_ids``): ``{path: array, leading axis n}``.

    Traced fields give float64 arrays ``(n,)`` (``initial.pose``: ``(n, 3)``); static fields
    (``settings.*``) give object arrays of their values. Run i's values depend only on
    (seed, path, i), so any chunking of the run ids gives the same samples.
    """
    run_ids = _ids(n, offset, run_ids)
    grid_index = _grid_indices(distributions, run_ids)
    out = {}
    for d in distributions:
        if d.kind == "grid":
            values = np.empty(len(d.values), object)
            values[:] = list(d.values)
            picked = values[grid_index[d.path]]
            out[d.path] = picked if d.static else picked.astype(np.float64)
            continue
        u = _uniforms(seed, d.stream, run_ids, 3)
        if d.kind == "uniform":
            low, high = d.args
            out[d.path] = low + (high - low) * u[:, 0]
        elif d.kind == "log_uniform":
            low, high = np.log(d.args[0]), np.log(d.args[1])
            out[d.path] = np.exp(low + (high - low) * u[:, 0])
        elif d.kind == "normal":
            mean, std = d.args
            lo, hi = (0.0, 1.0) if d.within is None else (_normal_cdf((d.within[0] - mean) / std),
                                                         _normal_cdf((d.within[1] - mean) / std))
            # Inverse-CDF truncation: u in (lo, hi) so the tails never reach ndtri's +-inf.
            q = lo + (hi - lo) * np.clip(u[:, 0], 1e-16, 1 - 1e-16)
            x = mean + std * _normal_quantile(q)
            out[d.path] = x if d.within is None else np.clip(x, *d.within)
        elif d.kind == "choice":
            values = np.empty(len(d.values), object)
            values[:] = list(d.values)
            picked = values[np.minimum((u[:, 0] * len(d.values)).astype(np.int64), len(d.values) - 1)]
            out[d.path] = picked if d.static else picked.astype(np.float64)
        elif d.kind == "disk":
            # Uniform over the disk: radius r sqrt(u) (area element), angle 2 pi u'.
            radius = d.args[0] * np.sqrt(u[:, 0])
            angle = 2.0 * np.pi * u[:, 1]
            low, high = d.heading
            out[d.path] = np.column_stack([
                d.centre[0] + radius * np.cos(angle),
                d.centre[1] + radius * np.sin(angle),
                d.centre[2] + low + (high - low) * u[:, 2],
            ])
        else:  # pragma: no cover - parse_one rejects other kinds
            raise AssertionError(d.kind)
    return out


def run_seeds(seed: int, n: int, offset: int = 0, run_ids=None) -> np.ndarray:
    """Per-run noise seeds ``Int[ndarray, "n"]`` in [0, 2**31): from (sweep seed, run id) only."""
    u = _uniforms(seed, _NOISE_STREAM, _ids(n, offset, run_ids), 1)[:, 0]
    return np.minimum((u * 2**31).astype(np.int64), 2**31 - 1).astype(np.int32)


def apply(params, samples: dict[str, np.ndarray]):
    """``params`` with the traced samples as a leading batch axis (scalars broadcast to vectors).

    Static (``settings.*``) entries are skipped: group runs by them and set them on
    :class:`~fmomr_jax.params.Settings`. The result feeds :func:`fmomr_jax.simulate_batch`.
    """
    import jax.numpy as jnp

    from ..params import get_field, replace

    changes = {}
    for path, values in samples.items():
        if is_static_path(path):
            continue
        old = jnp.asarray(get_field(params, path))
        values = np.asarray(values, np.float64)
        if values.ndim == 1 and old.ndim == 1:  # scalar draw -> every component
            values = np.repeat(values[:, None], old.shape[0], axis=1)
        changes[path] = jnp.asarray(values, dtype=old.dtype)
    return replace(params, **changes)


def columns(samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Flat table columns of the samples (``initial.pose`` -> three columns)."""
    out = {}
    for path, values in samples.items():
        if path == "initial.pose":
            for i, name in enumerate(POSE_COLUMNS):
                out[name] = np.asarray(values[:, i], np.float64)
        else:
            out[path] = values
    return out


__all__ = ["Distribution", "KINDS", "apply", "columns", "grid_size", "parse_one", "parse_vary", "reference_start",
           "run_seeds", "sample"]
