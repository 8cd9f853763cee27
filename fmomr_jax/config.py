"""Configuration: presets, TOML files and ``--set`` overrides, validated before anything compiles.

A config is a nested dictionary with the sections ``settings`` (static: a change recompiles)
and ``robot``, ``controller``, ``filter``, ``noise``, ``limits``, ``initial``, ``reference``
(traced values). Layering: preset -> file (which may name ``preset = "..."``) -> ``--set``.

Every value is checked against :data:`SCHEMA`; a bad one raises :class:`ConfigError` with one
line naming the field, the value and the allowed range.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .controllers import CONTROLLERS
from .dynamics import UNCERTAINTY_MODELS
from .errors import ConfigError, did_you_mean
from .presets import preset as load_preset
from .reference import REFERENCES


def _name(text) -> str:
    """User text as typed, or its repr when it holds control characters (one line, always)."""
    text = str(text)
    return text if text.isprintable() else repr(text)


# ---------------------------------------------------------------------------------------------
# Schema
# ---------------------------------------------------------------------------------------------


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


def _pos(**kw):
    return Field("float", low=0.0, **kw)


SCHEMA: dict[str, dict[str, Field]] = {
    "settings": {
        "dt": _pos(doc="sample time Ts, s"),
        "t_final": _pos(doc="horizon, s"),
        "substeps": Field("int", low=1, high=1000, low_open=False, high_open=False, doc="RK4 substeps per sample"),
        "discretization": Field("choice", choices=("exact", "explicit")),
        "controller": Field("choice", choices=CONTROLLERS),
        "band": _pos(doc="settling band, in the signal's unit"),
        "uncertainty": Field("choice", choices=tuple(UNCERTAINTY_MODELS)),
        "reference": Field("choice", choices=tuple(REFERENCES)),
        "coupling": Field("bool"),
        "filter": Field("bool"),
        "dtype": Field("choice", choices=("float64", "float32")),
        "plant": Field("choice", choices=("dynamic", "kinematic")),
        "saturation": Field("choice", choices=("hard", "smooth")),
        "record": Field("bool"),
        "divergence_position": _pos(),
        "divergence_wheel_speed": _pos(),
        "checkpoint_segments": Field("int", low=0, low_open=False),
    },
    "robot": {
        "lx": _pos(doc="m"),
        "ly": _pos(doc="m"),
        "mass": _pos(doc="kg"),
        "radius": _pos(doc="wheel radius, m"),
        "I_z": _pos(doc="yaw inertia, kg m^2"),
        "I_w": _pos(doc="wheel inertia, kg m^2"),
        "damping": Field("vector", size=4, low=0.0, low_open=False),
    },
    "controller": {
        **{f"T_{a}": _pos(doc="predefined time, s") for a in ("x", "y", "theta")},
        **{f"m_{a}": Field("float", low=0.0, high=0.5) for a in ("x", "y", "theta")},
        **{f"sigma_{a}": _pos() for a in ("x", "y", "theta")},
        "T_w": _pos(),
        "m_w": Field("float", low=0.0, high=0.5),
        "sigma_w": _pos(),
        "k_d": Field("float", low=0.0, low_open=False),
        "gamma_r": _pos(),
        "fnn_centres": Field("rules", doc="K centres (same on every input) or K rows of 4"),
        "fnn_width": Field("rules", low=0.0, doc="a width, K widths or K rows of 4"),
        **{f"kp_{a}": Field("float", low=0.0, low_open=False) for a in ("x", "y", "theta")},
        "smc_gain": Field("float", low=0.0, low_open=False),
        "smc_boundary": _pos(),
    },
    "filter": {
        "Q": Field("vector", size=3, low=0.0, doc="diagonal, positive definite"),
        "R": Field("vector", size=3, low=0.0, doc="diagonal, positive definite"),
    },
    "noise": {
        "enabled": Field("bool"),
        "position_std": Field("vector", size=3, low=0.0, low_open=False),
        "position_covariance": Field("vector", size=3, low=0.0, low_open=False),
        "velocity_std": Field("vector", size=3, low=0.0, low_open=False),
        "velocity_covariance": Field("vector", size=3, low=0.0, low_open=False),
        "seed": Field("int", low=0, high=2**31 - 1, low_open=False, high_open=False),
    },
    "limits": {
        "twist": Field("vector", size=3, low=0.0, allow_inf=True),
        "wheel_speed": Field("vector", size=4, low=0.0, allow_inf=True),
        "torque": Field("vector", size=4, low=0.0, allow_inf=True),
    },
    "initial": {
        "pose": Field("vector", size=3, doc="[x, y, theta], m, m, rad"),
        "wheel_speed": Field("vector", size=4, doc="rad/s"),
    },
    "reference": {
        "radius": _pos(doc="m"),
        "rate": Field("float", doc="rad/s (circle, figure8) or m/s (line)"),
    },
}

# Keys accepted in a file but not kept in the resolved config (aliases folded in).
_ALIASES = {("noise", "position_covariance"): "position_std", ("noise", "velocity_covariance"): "velocity_std"}


def _fail(path, value, field: Field, why="is out of range"):
    raise ConfigError(f"{path} = {_show(value)} {why}: allowed {field.range_text(path.split('.')[-1])}")


def _show(value):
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


def validate_value(path: str, value: Any) -> Any:
    """Check one value against its field; return it normalised (floats, full-length lists)."""
    section, _, key = path.partition(".")
    field = SCHEMA[section][key]
    if field.kind == "bool":
        if not isinstance(value, bool):
            _fail(path, value, field, "has the wrong type")
        return value
    if field.kind == "choice":
        if value not in field.choices:
            raise ConfigError(
                f"{path} = {_show(value)} is unknown: allowed {field.range_text()}{did_you_mean(value, field.choices)}"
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
            raise ConfigError(f"{path} = {_show(value)} has the wrong type: allowed {field.doc}") from None
        if a.ndim > 2 or a.size == 0 or (a.ndim == 2 and a.shape[1] != 4) or not np.all(np.isfinite(a)):
            raise ConfigError(f"{path} = {_show(value)} has the wrong shape: allowed {field.doc}, finite")
        if field.low is not None and np.any(a <= field.low):
            raise ConfigError(f"{path} = {_show(value)} is out of range: allowed {field.doc}, each > 0")
        return value if isinstance(value, (list, tuple)) else float(value)
    raise AssertionError(field.kind)


def _unknown(path, choices):
    raise ConfigError(f"{_name(path)} is not a known key: allowed {sorted(choices)}{did_you_mean(path.split('.')[-1], choices)}")


def validate(data: dict) -> dict:
    """Validate a whole nested config; return a normalised deep copy. Cross-field checks too."""
    out: dict[str, dict] = {}
    for section, table in data.items():
        if section not in SCHEMA:
            raise ConfigError(f"[{_name(section)}] is not a known section: allowed {sorted(SCHEMA)}{did_you_mean(section, SCHEMA)}")
        if not isinstance(table, dict):
            raise ConfigError(f"[{section}] = {_show(table)} has the wrong type: allowed a table of keys")
        out[section] = {}
        for (sec, alias), target in _ALIASES.items():
            if sec == section and alias in table and target in table:
                raise ConfigError(f"{section}.{alias} and {section}.{target} are both given: allowed one of them")
        for key, value in table.items():
            if key not in SCHEMA[section]:
                _unknown(f"{section}.{key}", SCHEMA[section])
            path = f"{section}.{key}"
            value = validate_value(path, value)
            if (section, key) in _ALIASES:
                key = _ALIASES[(section, key)]
                value = [math.sqrt(v) for v in value]
            out[section][key] = value
    _cross_check(out)
    return out


MAX_SAMPLES = 100_000_000  # t_final / dt above this is a typo, not a simulation


def _cross_check(cfg: dict):
    s, c = cfg.get("settings", {}), cfg.get("controller", {})
    if "fnn_centres" in c and "fnn_width" in c:
        try:
            _rules(c["fnn_centres"], c["fnn_width"])
        except ValueError:
            raise ConfigError(
                f"controller.fnn_width = {_show(c['fnn_width'])} does not fit controller.fnn_centres "
                f"({len(c['fnn_centres'])} rules): allowed one width, one per rule, or one row of 4 per rule"
            ) from None
    if "dt" in s and c:
        times = {k: c[k] for k in ("T_x", "T_y", "T_theta", "T_w") if k in c}
        if times:
            shortest = min(times, key=lambda name: times[name])
            if s["dt"] >= times[shortest]:
                raise ConfigError(
                    f"settings.dt = {s['dt']} is out of range: allowed 0 < dt < controller.{shortest} = {times[shortest]}"
                )
    if "dt" in s and "t_final" in s:
        if s["t_final"] < s["dt"]:
            raise ConfigError(f"settings.t_final = {s['t_final']} is out of range: allowed t_final >= settings.dt = {s['dt']}")
        if s["t_final"] / s["dt"] > MAX_SAMPLES:
            raise ConfigError(
                f"settings.t_final = {s['t_final']} is out of range: allowed t_final/dt <= {MAX_SAMPLES:.0e} samples "
                f"(dt = {s['dt']})"
            )
        n = int(round(s["t_final"] / s["dt"]))
        segments = s.get("checkpoint_segments", 0)
        if segments and n % segments:
            raise ConfigError(
                f"settings.checkpoint_segments = {segments} is out of range: allowed a divisor of the "
                f"sample count {n} (t_final/dt), or 0"
            )


# ---------------------------------------------------------------------------------------------
# Layering
# ---------------------------------------------------------------------------------------------


def merge(base: dict, override: dict) -> dict:
    """Deep-merge ``override`` into a copy of ``base`` (two levels: section.key)."""
    out = copy.deepcopy(base)
    for section, table in override.items():
        if isinstance(table, dict) and isinstance(out.get(section), dict):
            out[section].update(copy.deepcopy(table))
        else:
            out[section] = copy.deepcopy(table)
    return out


def parse_set(item: str) -> tuple[str, str, Any]:
    """Parse ``SECTION.KEY=VALUE`` with VALUE in TOML syntax (a bare word is taken as a string)."""
    if "=" not in item:
        raise ConfigError(f"--set {_name(item)} is malformed: allowed SECTION.KEY=VALUE, e.g. controller.T_y=0.4")
    path, raw = item.split("=", 1)
    path, raw = path.strip(), raw.strip()
    section, dot, key = path.partition(".")
    if not dot or not key or "." in key:
        raise ConfigError(f"--set {_name(path)} is malformed: allowed SECTION.KEY=VALUE, e.g. controller.T_y=0.4")
    if section not in SCHEMA:
        raise ConfigError(f"--set {_name(path)}: [{_name(section)}] is not a known section: allowed {sorted(SCHEMA)}{did_you_mean(section, SCHEMA)}")
    if key not in SCHEMA[section]:
        _unknown(path, SCHEMA[section])
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw.lower() in ("none",):
            value = "none"
        elif raw and all(ch.isalnum() or ch in "_-" for ch in raw):
            value = raw  # a bare word: controller=smc
        else:
            raise ConfigError(f"--set {_name(path)}: {raw!r} is not a TOML value: allowed e.g. 0.4, [0.5, 0.3, 0.4], \"smc\"") from None
    return section, key, value


def read_toml(path) -> dict:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"--config {path} does not exist") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"--config {path} is not valid TOML: {err}") from None


def resolve(preset: str | None = None, file_data: dict | None = None, sets=(), extra_sections=()) -> dict:
    """Preset (default 'paper', or the file's ``preset``) -> file -> ``--set``; validated.

    ``extra_sections`` names top-level tables (such as ``sweep``) that are left for the
    caller and not part of the config returned.
    """
    file_data = copy.deepcopy(file_data or {})
    for name in extra_sections:
        file_data.pop(name, None)
    file_preset = file_data.pop("preset", None)
    if file_preset is not None and not isinstance(file_preset, str):
        raise ConfigError(f"preset = {_show(file_preset)} has the wrong type: allowed a preset name")
    base = load_preset(preset or file_preset or "paper")
    for section in file_data:
        if section not in SCHEMA:
            raise ConfigError(
                f"[{section}] is not a known section: allowed {sorted(SCHEMA)}{did_you_mean(section, list(SCHEMA) + ['preset'])}"
            )
    overrides = validate(file_data)
    for item in sets:
        section, key, value = parse_set(item) if isinstance(item, str) else item
        overrides.setdefault(section, {})
        overrides[section].update(validate({section: {key: value}})[section])
    return validate(merge(base, overrides))


# ---------------------------------------------------------------------------------------------
# Building pytrees
# ---------------------------------------------------------------------------------------------


def _rules(centres, widths):
    c = np.atleast_1d(np.asarray(centres, float))  # a scalar is one rule
    if c.ndim == 1:  # one centre per rule, the same on every input (the paper's rule base)
        c = np.repeat(c[:, None], 4, axis=1)
    w = np.asarray(widths, float)
    w = np.broadcast_to(w[:, None] if w.ndim == 1 else w, c.shape).copy()
    return c, w


def build_params(cfg: dict):
    """Traced :class:`~fmomr_jax.params.Params` (float64 arrays) from a validated config."""
    import jax.numpy as jnp

    from . import params as P

    def arr(x):
        return jnp.asarray(np.asarray(x, float))

    c = cfg["controller"]
    centres, widths = _rules(c["fnn_centres"], c["fnn_width"])
    ctrl = {k: arr(v) for k, v in c.items() if k not in ("fnn_centres", "fnn_width")}
    noise = cfg["noise"]
    return P.Params(
        robot=P.RobotParams(**{k: arr(v) for k, v in cfg["robot"].items()}),
        controller=P.ControllerParams(fnn_centres=arr(centres), fnn_width=arr(widths), **ctrl),
        filter=P.FilterParams(**{k: arr(v) for k, v in cfg["filter"].items()}),
        noise=P.NoiseParams(
            position_std=arr(noise["position_std"]),
            velocity_std=arr(noise["velocity_std"]),
            seed=jnp.asarray(noise["seed"], jnp.int32),
        ),
        limits=P.LimitParams(**{k: arr(v) for k, v in cfg["limits"].items()}),
        initial=P.InitialParams(**{k: arr(v) for k, v in cfg["initial"].items()}),
        reference=P.ReferenceParams(**{k: arr(v) for k, v in cfg["reference"].items()}),
    )


def build_settings(cfg: dict):
    from .params import Settings

    s = dict(cfg["settings"])
    s["noise"] = bool(cfg["noise"]["enabled"])
    return Settings(**s)


@dataclass
class Config:
    """A validated config: ``data`` (nested dict), and the pytrees built from it."""

    data: dict

    @property
    def params(self):
        return build_params(self.data)

    @property
    def settings(self):
        return build_settings(self.data)

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps(self.data)


def load_config(preset: str | None = None, config: str | Path | dict | None = None, sets=(),
                extra_sections=()) -> Config:
    """Resolve and validate a config: ``preset`` -> ``config`` (a TOML path or dict) -> ``sets``.

    Raises:
      ConfigError: one line naming the field, the value and the allowed range.
    """
    file_data = read_toml(config) if isinstance(config, (str, Path)) else (config or {})
    return Config(resolve(preset, file_data, sets, extra_sections))


def paper_config(**sets) -> Config:
    """Shortcut: the paper preset with dotted overrides, ``paper_config(**{"controller.T_y": 0.4})``."""
    return load_config("paper", sets=[(*k.split("."), v) for k, v in sets.items()])


def field_is_traced(path: str) -> bool:
    section, _, key = path.partition(".")
    return section in SCHEMA and section != "settings" and key in SCHEMA[section] and (section, key) != ("noise", "enabled")


__all__ = ["ConfigError", "Config", "load_config", "SCHEMA", "validate", "resolve", "parse_set"]
