"""Configuration: presets, TOML files and ``--set`` overrides, validated before anything compiles.

A config is a nested dictionary with the sections ``components`` (which parts the loop is
made of: the paper's ``controller``, ``estimator``, ``sensor``, ``reference``, ``plant``, or a
user's class of any kind), ``settings`` (the fields of :class:`~fmomr_jax.params.Settings`;
static, like ``components``: a change recompiles) and ``robot``, ``outer``, ``inner``,
``compensator``, ``predefined_time``, ``filter``, ``noise``, ``limits``, ``initial``,
``reference``, ``plant`` (the components' values). A component's parameters are its section's
keys, one name each (``outer.T_y``, ``predefined_time.m_y``). Read as aliases on input: the
paper's single ``[controller]`` table of all the laws' gains (:func:`canonical_path`), and the
component choices ``[settings]`` once held (:data:`SETTINGS_ALIASES`). Layering: preset -> file
(which may name ``preset = "..."``) -> ``--set``.

Every value is checked against :data:`SCHEMA`; a bad one raises :class:`ConfigError` with one
line naming the field, the value and the allowed range.
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError, did_you_mean
from .fields import Field, check_above_dt, check_value
from .fields import show_value as _show
from .model.actuator import OneSampleDelay  # noqa: F401 - registers "one_sample_delay"
from .model.components import describe, section_schema
from .model.controllers import BUNDLES, CONTROLLER_KEYS, CONTROLLERS, PAPER_CLASSES, paper_section
from .model.dynamics import UNCERTAINTY_MODELS
from .model.fuzzy import rule_base
from .model.kalman import KalmanFilter
from .model.plant import PLANT_CLASSES, DynamicPlant
from .model.predefined_time import PaperPredefinedTime
from .model.reference import REFERENCE_CLASSES
from .model.sensor import DelayedGaussianNoise, GaussianNoise
from .paper.presets import preset as load_preset
from .params import InitialParams, LimitParams, RobotParams, Settings, check_samples
from .registry import KINDS, lookup


def _name(text) -> str:
    """User text as typed, or its repr when it holds control characters (one line, always)."""
    text = str(text)
    return text if text.isprintable() else repr(text)


# ---------------------------------------------------------------------------------------------
# Schema
# ---------------------------------------------------------------------------------------------


def _pos(**kw):
    return Field("float", low=0.0, **kw)


SCHEMA: dict[str, dict[str, Field]] = {
    # The types' own fields: each checks itself (fmomr_jax.params), and the config with them.
    "settings": Settings.schema(),
    "robot": RobotParams.schema(),
    # The parameters of the paper's laws, network and predefined-time function, each in the
    # section of its kind: the fields of every paper component of that kind (one file serves
    # every components.controller; the components a controller is made of read their own).
    **{kind: paper_section(kind) for kind in PAPER_CLASSES},
    "filter": KalmanFilter.schema(),  # the Kalman filter's fields: filter.Q is its Q
    # The paper's sensor's fields (noise.seed is its seed), its switch and two aliases, and the
    # delayed sensor's latency (read by components.sensor = "delayed_gaussian" alone).
    "noise": {
        "enabled": Field("bool"),
        **DelayedGaussianNoise.schema(),
        "position_covariance": Field("vector", size=3, low=0.0, low_open=False),
        "velocity_covariance": Field("vector", size=3, low=0.0, low_open=False),
    },
    "limits": LimitParams.schema(),
    "initial": InitialParams.schema(),
    "reference": REFERENCE_CLASSES["circle"].schema(),  # radius, rate: every shipped reference's
    # The paper's plants: the dynamic one reads F of (38) in this reading (the kinematic one none).
    "plant": {"uncertainty": Field("choice", choices=tuple(UNCERTAINTY_MODELS),
                                   doc="F(omega, t) of (38), read by a dynamic plant")},
    # Which components the loop is made of: the paper's controller (its outer and inner laws and
    # compensator), and for each kind a registered name or "module:Class". A paper's choice
    # (PAPER_CHOICES) keeps the paper's section ([filter], [noise], [reference], [plant]); any other
    # component adds a section of its own ([outer], ...) made from its fields (schema_for).
    "components": {
        "controller": Field("choice", choices=CONTROLLERS,
                            doc="the paper's controller: its outer and inner laws and compensator"),
        **{kind: Field("component", doc="a registered name or an import path \"module:Class\"") for kind in KINDS},
        "search_path": Field("paths", doc="directories to import components from (the config file's own is added)"),
    },
}

# Keys accepted in a file but not kept in the resolved config (aliases folded in).
_ALIASES = {("noise", "position_covariance"): "position_std", ("noise", "velocity_covariance"): "velocity_std"}

PAPER_SECTIONS = {"estimator": "filter", "sensor": "noise"}
"""The config's section of the paper's Kalman filter and noise, by kind (any other component's
section is its kind's)."""

PAPER_CHOICES: dict[str, dict[str, Any]] = {
    "estimator": {"kalman": KalmanFilter, "none": None},
    "sensor": {"gaussian": GaussianNoise, "delayed_gaussian": DelayedGaussianNoise},
    "reference": dict(REFERENCE_CLASSES),
    "plant": dict(PLANT_CLASSES),
}
"""The paper's components a ``[components]`` key chooses by name, each read from the paper's
section of its kind (``[filter]``, ``[noise]``, ``[reference]``, ``[plant]``); ``"none"``: no
estimator (the loop feeds back the measurement)."""

SETTINGS_ALIASES = {"controller": ("components", "controller"), "filter": ("components", "estimator"),
                    "reference": ("components", "reference"), "plant": ("components", "plant"),
                    "uncertainty": ("plant", "uncertainty")}
"""The component choices ``[settings]`` held before they moved: input aliases of the one name
each has now (``settings.filter = false`` is ``components.estimator = "none"``)."""

STATIC_PATHS = frozenset({("noise", "enabled"), ("plant", "uncertainty")})
"""Keys of component sections that are static options, not traced values (a change recompiles)."""


def is_static_path(path: str) -> bool:
    """Whether a config path is static (a change recompiles): ``settings.*``, a component
    choice (``components.*``), or a component's static option (:data:`STATIC_PATHS`)."""
    section, _, key = path.partition(".")
    return section in ("settings", "components") or (section, key) in STATIC_PATHS


def validate_value(path: str, value: Any, schema=None) -> Any:
    """Check one value against its field in ``schema`` (default :data:`SCHEMA`); return it
    normalised (floats, full-length lists)."""
    section, _, key = path.partition(".")
    field = (schema or SCHEMA)[section][key]
    if field.kind == "component":
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{path} = {_show(value)} has the wrong type: allowed {field.doc}")
        return value
    if field.kind == "paths":
        if isinstance(value, str):
            value = [value]
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise ConfigError(f"{path} = {_show(value)} has the wrong type: allowed a directory or a list of them")
        return list(value)
    return check_value(path, value, field)


# ---------------------------------------------------------------------------------------------
# Components: the sections their fields make
# ---------------------------------------------------------------------------------------------


def component_classes(components: dict | None) -> dict[str, Any]:
    """The class each kind named in a ``[components]`` table resolves to."""
    components = components or {}
    search_path = components.get("search_path", [])
    out = {}
    for kind in KINDS:
        spec = components.get(kind)
        if spec is None or is_paper_choice(kind, spec):
            continue
        out[kind] = lookup(kind, spec, search_path)
    return out


def is_paper_choice(kind: str, spec) -> bool:
    """Whether ``components.<kind> = spec`` chooses one of the paper's components by name
    (:data:`PAPER_CHOICES`), read from the paper's section of its kind."""
    return isinstance(spec, str) and spec in PAPER_CHOICES.get(kind, ())


def schema_for(data: dict | None) -> dict[str, dict[str, Field]]:
    """:data:`SCHEMA` plus a section for each component ``data["components"]`` names."""
    classes = component_classes((data or {}).get("components"))
    if not classes:
        return SCHEMA
    return {**SCHEMA, **{kind: _section_of(kind, cls) for kind, cls in classes.items()}}


def _section_of(kind: str, cls) -> dict[str, Field]:
    """A user's component's section: its fields, and a dynamic plant's reading of F (38)."""
    fields = section_schema(kind, cls)
    if kind == "plant" and issubclass(cls, DynamicPlant):
        fields = {**fields, **SCHEMA["plant"]}
    return fields


ALIAS_SECTION = "controller"
"""The paper's one table of its laws' gains, read on input as the sections of their kinds."""


def canonical_path(path: str, schema=None, named: dict | None = None) -> str:
    """The one name of a config path: ``controller.KEY`` (an input alias, the paper's single
    table of gains) is ``KIND.KEY``, the section of the one component kind that has KEY
    (:data:`~fmomr_jax.model.controllers.CONTROLLER_KEYS`): ``controller.T_y`` is ``outer.T_y``,
    ``controller.m_y`` is ``predefined_time.m_y``. Any other path is itself.

    ``named``: the ``[components]`` table, for an error to name the component that lacks KEY.

    Raises:
      ConfigError: ``controller.KEY`` with a KEY no component of the paper has, or one the
        component of that kind in ``schema`` (a user's, say) does not have: one line.
    """
    section, dot, key = str(path).partition(".")
    if section == "settings" and key in SETTINGS_ALIASES:
        return ".".join(SETTINGS_ALIASES[key])
    if section != ALIAS_SECTION or not dot:
        return path
    kind = CONTROLLER_KEYS.get(key)
    if kind is None:
        raise ConfigError(f"{_name(path)} is not a known key: allowed controller.KEY for KEY in "
                          f"{sorted(CONTROLLER_KEYS)}, or the section of its kind{did_you_mean(key, CONTROLLER_KEYS)}")
    target = f"{kind}.{key}"
    if schema is not None and kind in schema and key not in schema[kind]:
        which = (named or {}).get(kind, "the one [components] names")
        raise ConfigError(f"{_name(path)} is {target}: the {kind} component is {which}, which has no {key}; "
                          f"its fields are {', '.join(schema[kind]) or 'none'}")
    return target


def setting_alias_value(path: str, value):
    """The value an old ``settings.KEY`` (:data:`SETTINGS_ALIASES`) stands for under its one
    name: ``settings.filter = true/false`` is ``components.estimator = "kalman"/"none"``; the
    others keep their value."""
    if path != "settings.filter":
        return value
    if not isinstance(value, bool):
        raise ConfigError(f"settings.filter = {_show(value)} has the wrong type: allowed true or false "
                          f"(its one name: components.estimator = \"kalman\" or \"none\")")
    return "kalman" if value else "none"


def setting_alias(section: str, key: str, value) -> tuple[str, str, Any]:
    """``(section, key, value)`` under its one name: an old ``settings.KEY``
    (:data:`SETTINGS_ALIASES`) with its value (:func:`setting_alias_value`); any other itself."""
    if section != "settings" or key not in SETTINGS_ALIASES:
        return section, key, value
    return (*SETTINGS_ALIASES[key], setting_alias_value(f"settings.{key}", value))


def fold_settings_aliases(data: dict) -> dict:
    """``data`` with the component choices of its ``[settings]`` (:data:`SETTINGS_ALIASES`)
    moved to their one names; a choice given both ways is an error."""
    table = data.get("settings")
    if not isinstance(table, dict) or not SETTINGS_ALIASES.keys() & table.keys():
        return data
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for key in [k for k in out["settings"] if k in SETTINGS_ALIASES]:
        section, target, value = setting_alias("settings", key, out["settings"].pop(key))
        _put_alias(out, f"settings.{key}", section, target, value, f"settings.{key}")
    return out


def _put_alias(out: dict, alias: str, section: str, key: str, value, alias_name: str) -> None:
    """``out[section][key] = value``, given as ``alias``; the key given both ways is an error."""
    into = out.setdefault(section, {})
    if not isinstance(into, dict):
        raise ConfigError(f"[{section}] = {_show(into)} has the wrong type: allowed a table of keys")
    if key in into:
        raise ConfigError(f"{alias} and {section}.{key} are both given: allowed one of them "
                          f"({section}.{key}; {alias_name} is its alias)")
    into[key] = value


def fold_alias(data: dict, schema=None, named: dict | None = None) -> dict:
    """``data`` (a config's sections) with its ``[controller]`` table moved, key by key, to the
    sections of their kinds (:func:`canonical_path`); a key given both ways is an error."""
    table = data.get(ALIAS_SECTION)
    if table is None:
        return data
    if not isinstance(table, dict):
        raise ConfigError(f"[{ALIAS_SECTION}] = {_show(table)} has the wrong type: allowed a table of keys")
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items() if k != ALIAS_SECTION}
    for key, value in table.items():
        kind, _, _ = canonical_path(f"{ALIAS_SECTION}.{key}", schema, named).partition(".")
        _put_alias(out, f"{ALIAS_SECTION}.{key}", kind, key, value, f"[{ALIAS_SECTION}]")
    return out


def _unknown(path, choices, what: str = ""):
    section, _, key = str(path).partition(".")
    # A typo of a moved settings key (settings.controler) is told the key's one name.
    moved = {k: ".".join(v) for k, v in SETTINGS_ALIASES.items()} if section == "settings" else {}
    close = did_you_mean(key, [*choices, *moved])
    for old, new in moved.items():
        close = close.replace(f"'{old}'", f"{new!r} (settings.{old}, its alias)")
    raise ConfigError(f"{what}{_name(path)} is not a known key: allowed {sorted(choices)}{close}")


def _section_hint(section, schema) -> str:
    """A component's section before its component is named says so; else the closest name."""
    if section in KINDS:
        return f" (name its component first: components.{section} = \"module:Class\")"
    return did_you_mean(section, schema)


def _unknown_section(section, schema):
    known = sorted({*schema, ALIAS_SECTION})  # [controller]: the alias of the laws' sections
    raise ConfigError(f"[{_name(section)}] is not a known section: allowed {known}"
                      f"{_section_hint(section, known)}")


def validate(data: dict, schema=None) -> dict:
    """Validate a whole nested config; return a normalised deep copy. Cross-field checks too.

    ``schema``: default :func:`schema_for` the config's own ``[components]``.
    """
    schema = schema or schema_for(data)
    out: dict[str, dict] = {}
    for section, table in data.items():
        if section not in schema:
            _unknown_section(section, schema)
        if not isinstance(table, dict):
            raise ConfigError(f"[{section}] = {_show(table)} has the wrong type: allowed a table of keys")
        out[section] = {}
        for (sec, alias), target in _ALIASES.items():
            if sec == section and alias in table and target in table:
                raise ConfigError(f"{section}.{alias} and {section}.{target} are both given: allowed one of them")
        for key, value in table.items():
            if key not in schema[section]:
                _unknown(f"{section}.{key}", schema[section])
            path = f"{section}.{key}"
            value = validate_value(path, value, schema)
            if (section, key) in _ALIASES:
                key = _ALIASES[(section, key)]
                value = [math.sqrt(v) for v in value]
            out[section][key] = value
    _cross_check(out, schema)
    return out


def _cross_check(cfg: dict, schema: dict):
    s, c = cfg.get("settings", {}), cfg.get("compensator", {})
    if "fnn_centres" in c and "fnn_width" in c:
        try:
            rule_base(c["fnn_centres"], c["fnn_width"])
        except ValueError:
            raise ConfigError(
                f"compensator.fnn_width = {_show(c['fnn_width'])} does not fit compensator.fnn_centres "
                f"({len(c['fnn_centres'])} rules): allowed one width, one per rule, or one row of 4 per rule"
            ) from None
    if "dt" in s:
        # Every predefined time (a field declared above_dt: the paper's T_x ... T_w, a user
        # law's own) must be longer than the sample.
        check_above_dt(s["dt"], {f"{section}.{key}": value for section, table in cfg.items() if section != "settings"
                                 for key, value in table.items()
                                 if getattr(schema.get(section, {}).get(key), "above_dt", False)})
    check_samples(s)  # Settings' own check of dt, t_final and checkpoint_segments together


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


def check_path(path: str, schema, what: str = "") -> None:
    """``path`` is SECTION.KEY of ``schema``; else one line naming the allowed sections or keys."""
    section, _, key = path.partition(".")
    if section not in schema:
        raise ConfigError(f"{what}{_name(path)}: [{_name(section)}] is not a known section: allowed "
                          f"{sorted(schema)}{_section_hint(section, schema)}")
    if key not in schema[section]:
        _unknown(path, schema[section], what)


def parse_set(item: str, schema=SCHEMA, alias: bool = True) -> tuple[str, str, Any]:
    """Parse ``SECTION.KEY=VALUE`` with VALUE in TOML syntax (a bare word is taken as a string).

    ``schema``: the sections and keys allowed (None: syntax only, the caller checks the path).
    ``alias``: return ``controller.KEY`` as the one name it stands for (:func:`canonical_path`)."""
    if "=" not in item:
        raise ConfigError(f"--set {_name(item)} is malformed: allowed SECTION.KEY=VALUE, e.g. outer.T_y=0.4")
    path, raw = item.split("=", 1)
    path, raw = path.strip(), raw.strip()
    section, dot, key = path.partition(".")
    if not dot or not key or "." in key:
        raise ConfigError(f"--set {_name(path)} is malformed: allowed SECTION.KEY=VALUE, e.g. outer.T_y=0.4")
    written = (section, key)
    if alias:
        path = canonical_path(path, schema)
        section, _, key = path.partition(".")
    if schema is not None:
        check_path(path, schema, what="--set ")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw.lower() in ("none",):
            value = "none"
        elif raw and all(ch.isalnum() or ch in "_-.:/" for ch in raw):
            value = raw  # a bare word: controller=smc, components.outer=mylab.laws:MyLaw
        else:
            raise ConfigError(f"--set {_name(path)}: {raw!r} is not a TOML value: allowed e.g. 0.4, [0.5, 0.3, 0.4], \"smc\"") from None
    if alias:
        value = setting_alias(*written, value)[2]  # settings.filter = false is estimator "none"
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


def read_job_file(source, section: str, what: str, example: str, allowed: str) -> tuple[dict, dict]:
    """A job file (a config plus one table, ``[sweep]`` or ``[falsify]``), a path or a dict:
    ``(data, table)``, or one line naming what is missing. ``what``: how an error names the file
    ("sweep file"); ``example``: a shipped file; ``allowed``: the table's keys, in words."""
    if isinstance(source, (str, Path)) and not Path(source).is_file():
        raise ConfigError(f"{what} {source} does not exist: allowed a TOML file such as {example}")
    data = read_toml(source) if isinstance(source, (str, Path)) else dict(source)
    table = data.get(section)
    if table is None:
        name = str(source) if isinstance(source, (str, Path)) else what.split()[0]
        raise ConfigError(f"{name}: no [{section}] table: allowed a config file with [{section}] {allowed}")
    return data, table


def _components_table(file_data: dict, sets, base_dir) -> dict:
    """The ``[components]`` of the file and ``--set components.*``, validated; the search path
    made absolute against the file's directory, and that directory added to it."""
    table = dict(file_data.get("components") or {}) if isinstance(file_data.get("components"), dict) else {}
    for section, key, value in sets:
        if section == "components":
            table[key] = value
    if not table:
        return {}
    table = validate({"components": table}, SCHEMA)["components"]
    root = Path(base_dir) if base_dir is not None else Path.cwd()
    paths = [str((root / p).resolve()) for p in table.get("search_path", [])]
    imports = any(isinstance(spec, str) and ":" in spec for kind, spec in table.items() if kind in KINDS)
    if imports and base_dir is not None and str(Path(base_dir).resolve()) not in paths:
        paths.append(str(Path(base_dir).resolve()))  # a component next to the file is found
    if paths:
        table["search_path"] = paths
    return table


def with_component_defaults(cfg: dict, schema=None) -> dict:
    """Each component section completed (in place) with its class's defaults; a parameter
    without one must be given. The components are the ones the config holds (those
    ``[components]`` names, else the paper's its settings choose); ``schema``: default
    :func:`schema_for` ``cfg``."""
    schema = schema or schema_for(cfg)
    named = component_classes(cfg.get("components"))
    held = components_of(cfg, named) if "settings" in cfg else named
    for kind, cls in held.items():
        # The paper's estimator and sensor are read from sections of another name ([filter],
        # [noise]): the delayed noise's latency (default 0) is filled in there.
        section = kind if kind in named or kind in schema else PAPER_SECTIONS.get(kind)
        if cls is None or section not in schema:  # absent
            continue
        given = cfg.setdefault(section, {})
        for key, value in cls.defaults().items():
            given.setdefault(key, validate_value(f"{section}.{key}", value, schema))
        fields = section_schema(kind, cls)
        missing = [k for k in fields if k not in given]
        if missing:
            owner = cfg["components"][kind] if kind in named else describe(cls)
            raise ConfigError(f"{section}.{missing[0]} is missing: {owner} has no default for it, "
                              f"allowed {fields[missing[0]].range_text(missing[0])}")
    return cfg


def resolve(preset: str | None = None, file_data: dict | None = None, sets=(), extra_sections=(),
            base_dir=None) -> dict:
    """Preset (default 'paper', or the file's ``preset``) -> file -> ``--set``; validated.

    ``extra_sections`` names top-level tables (such as ``sweep``) that are left for the
    caller and not part of the config returned. ``base_dir``: the config file's directory,
    where a component named by import path may also be found.
    """
    file_data = copy.deepcopy(file_data or {})
    for name in extra_sections:
        file_data.pop(name, None)
    file_preset = file_data.pop("preset", None)
    if file_preset is not None and not isinstance(file_preset, str):
        raise ConfigError(f"preset = {_show(file_preset)} has the wrong type: allowed a preset name")
    base = load_preset(preset or file_preset or "paper")
    sets = [parse_set(item, None, alias=False) if isinstance(item, str) else tuple(item) for item in sets]
    # The component choices [settings] held before they moved to [components] and [plant].
    file_data = fold_settings_aliases(file_data)
    sets = [setting_alias(*item) for item in sets]
    components = _components_table(file_data, sets, base_dir)
    if components:
        file_data["components"] = components
    for kind in component_classes(components):
        base.pop(kind, None)  # the preset's section is the paper's component's, not the user's
    schema = schema_for(file_data)
    # [controller] and controller.KEY: the paper's one table of gains, each key its kind's.
    file_data = fold_alias(file_data, schema, components)
    canonical = []
    for section, key, value in sets:
        try:
            canonical.append((*canonical_path(f"{section}.{key}", schema, components).split("."), value))
        except ConfigError as err:
            raise ConfigError(f"--set {err}") from None
    sets = canonical
    for section in file_data:
        if section not in schema:
            _unknown_section(section, schema)
    overrides = validate(file_data, schema)
    for section, key, value in sets:
        check_path(f"{section}.{key}", schema, what="--set ")
        if section == "components":
            continue  # already in the table above
        overrides.setdefault(section, {})
        overrides[section].update(validate({section: {key: value}}, schema)[section])
    return validate(with_component_defaults(merge(base, overrides), schema), schema)


# ---------------------------------------------------------------------------------------------
# Building pytrees
# ---------------------------------------------------------------------------------------------


def components_of(cfg: dict, named: dict | None = None) -> dict[str, Any]:
    """The class of each component a config's params hold, by kind (None: absent): the ones
    ``[components]`` names (``named``: :func:`component_classes` of it, when the caller has
    it), else the paper's that ``components`` chooses: the bundle of ``controller`` (``BUNDLES``)
    and the paper's estimator, sensor, reference and plant (:data:`PAPER_CHOICES`)."""
    named = component_classes(cfg.get("components")) if named is None else named
    chosen = cfg["components"]
    bundle = {**BUNDLES[chosen["controller"]], "predefined_time": PaperPredefinedTime,
              **{kind: choices[chosen[kind]] for kind, choices in PAPER_CHOICES.items()
                 if is_paper_choice(kind, chosen.get(kind))}}
    return {kind: named.get(kind, bundle.get(kind)) for kind in KINDS}


def build_params(cfg: dict):
    """Traced :class:`~fmomr_jax.params.Params` (float64 arrays) from a validated config."""
    import jax.numpy as jnp

    from . import params as P

    def arr(x):
        return jnp.asarray(np.asarray(x, float))

    named = component_classes(cfg.get("components"))

    def section(kind):
        # [plant] holds the reading of F of (4) for a dynamic plant, the paper's or a user's that
        # derives from it (DynamicPlant.from_section).
        return cfg.get(kind, {}) if kind in named else cfg.get(PAPER_SECTIONS.get(kind, kind), {})

    parts = {kind: None if cls is None else cls.from_section(section(kind))
             for kind, cls in components_of(cfg, named).items()}
    return P.Params(
        robot=P.RobotParams(**{k: arr(v) for k, v in cfg["robot"].items()}),
        limits=P.LimitParams(**{k: arr(v) for k, v in cfg["limits"].items()}),
        initial=P.InitialParams(**{k: arr(v) for k, v in cfg["initial"].items()}),
        **parts,
    )


def build_settings(cfg: dict):
    from .params import Settings
    from .process import require_dtype

    require_dtype(cfg["settings"]["dtype"])  # float64 without x64: one line, not a silent float32
    return Settings(**cfg["settings"])


class _FrozenDict(dict):
    """A config's table that refuses changes: the params and settings of a :class:`Config` are
    built from its data once, so a change to the data afterwards would silently not reach
    them. ``copy.deepcopy`` gives plain, changeable dicts and lists, to build another Config."""

    def _refuse(self, *_, **__):
        raise TypeError("a Config is frozen: its params and settings are built from its data once; change a "
                        "copy (copy.deepcopy(cfg.data)) and make another Config, or use load_config(sets=[...])")

    __setitem__ = __delitem__ = _refuse
    clear = pop = popitem = setdefault = update = __ior__ = _refuse  # type: ignore[assignment]

    def __deepcopy__(self, memo):
        return {k: copy.deepcopy(v, memo) for k, v in self.items()}

    def __copy__(self):
        return dict(self)

    def __reduce__(self):  # pickles (Dask) as the plain dict, frozen again on the other side
        return (_freeze, (copy.deepcopy(self),))


class _FrozenList(list):
    """A config's array that refuses changes (see :class:`_FrozenDict`)."""

    _refuse = _FrozenDict._refuse
    __setitem__ = __delitem__ = __iadd__ = __imul__ = _refuse  # type: ignore[assignment]
    append = clear = extend = insert = pop = remove = reverse = sort = _refuse  # type: ignore[assignment]

    def __deepcopy__(self, memo):
        return [copy.deepcopy(v, memo) for v in self]

    def __copy__(self):
        return list(self)

    def __reduce__(self):
        return (_freeze, (copy.deepcopy(self),))


def _freeze(value):
    if isinstance(value, dict):
        return _FrozenDict({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return _FrozenList(_freeze(v) for v in value)
    return value


class Config:
    """A validated config: ``data`` (nested dict), and the pytrees built from it, once.

    Frozen: ``data`` refuses changes (a change would not reach the params and settings already
    built). To change a value, ``load_config(..., sets=["SECTION.KEY=VALUE"])``, or
    ``Config(validate(d))`` with ``d = copy.deepcopy(cfg.data)`` changed.
    """

    __slots__ = ("_data", "_params", "_settings")
    _data: dict
    _params: Any
    _settings: Any

    def __init__(self, data: dict):
        object.__setattr__(self, "_data", _freeze(data))
        object.__setattr__(self, "_params", None)
        object.__setattr__(self, "_settings", None)

    def __setattr__(self, name, value):
        raise AttributeError(f"a Config is frozen: cannot set {name!r}")

    def __eq__(self, other):
        return isinstance(other, Config) and self._data == other._data

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Config({dict(self._data)!r})"

    def __reduce__(self):
        return (Config, (copy.deepcopy(self._data),))

    @property
    def data(self) -> dict:
        """The validated config, section -> key -> value (read-only)."""
        return self._data

    @property
    def params(self):
        """The :class:`~fmomr_jax.params.Params` of :attr:`data`, built on first use."""
        if self._params is None:
            import jax

            # Concrete arrays even when first read inside a jit or scan: a cached tracer would leak.
            with jax.ensure_compile_time_eval():
                object.__setattr__(self, "_params", build_params(self._data))
        return self._params

    @property
    def settings(self):
        """The :class:`~fmomr_jax.params.Settings` of :attr:`data`, built on first use."""
        if self._settings is None:
            object.__setattr__(self, "_settings", build_settings(self._data))
        return self._settings

    def to_toml(self) -> str:
        """The config as TOML text: a file ``load_config`` reads back to the same config."""
        import tomli_w

        return tomli_w.dumps(copy.deepcopy(self._data))


def is_config_file(source) -> bool:
    """Whether ``load_config``'s first argument names a config file (or its content), not a preset:
    a ``Path``, a dict, or text ending in ``.toml`` or holding a path separator (no preset does)."""
    if isinstance(source, (Path, dict)):
        return True
    return isinstance(source, str) and (source.lower().endswith(".toml") or "/" in source or "\\" in source)


def load_config(preset: str | Path | dict | None = None, config: str | Path | dict | None = None, sets=(),
                extra_sections=(), base_dir=None) -> Config:
    """Resolve and validate a config: ``preset`` -> ``config`` (a TOML path or dict) -> ``sets``.

    The first argument is a preset's name (``"paper"``) or a config file: ``load_config("my.toml")``
    and ``load_config(Path("my.toml"))`` read the file (with the preset it names, default
    ``"paper"``), as ``load_config(config="my.toml")`` does. A file is a ``Path``, a dict, or text
    ending in ``.toml`` or holding a path separator.

    A component named by import path is looked for in ``components.search_path`` and the config
    file's directory (``base_dir`` for a dict), on ``sys.path``, and in the current directory.
    Importing it runs its code with your rights: name only code you trust.

    Args:
      preset: ``"paper"`` (Tables 2-3, the paper's noise, band 0.05) or ``"nominal"`` (the same,
        noise-free, band 0.02); or a config file, as ``config``. None: the file's ``preset``,
        else ``"paper"``.
      config: a TOML file (``str`` or ``Path``) or its content as a dict, overriding the preset;
        it may name its base ``preset``.
      sets: ``"SECTION.KEY=VALUE"`` overrides, VALUE in TOML syntax (``fmomr --set``), applied
        last; or ``(section, key, value)`` tuples.
      extra_sections: top-level tables of the file that are not config (``"sweep"``,
        ``"tune"``), left out of it.
      base_dir: where a component named by import path may also be found, for a dict config
        (a file's own directory otherwise).

    Returns:
      The validated :class:`Config`: ``cfg.params`` and ``cfg.settings`` for
      :func:`~fmomr_jax.simulate`.

    Raises:
      ConfigError: one line naming the field, the value and the allowed range.
    """
    if is_config_file(preset):
        if config is not None:
            raise ConfigError(f"load_config({_name(preset)!r}, config={_name(config)!r}): two config files: "
                              f"allowed a preset name and a file, or one file")
        preset, config = None, preset
    assert preset is None or isinstance(preset, str)  # a file went to config above
    file_data = read_toml(config) if isinstance(config, (str, Path)) else (config or {})
    if isinstance(config, (str, Path)) and base_dir is None:
        base_dir = Path(config).parent
    out = Config(resolve(preset, file_data, sets, extra_sections, base_dir))
    check_sets_read(out, sets)
    return out


def traced_set_paths(sets, schema) -> list[str]:
    """The paths of the ``sets`` (``"SECTION.KEY=VALUE"`` or tuples) that set a traced value, an
    alias named as the field it sets (``noise.position_covariance`` is ``noise.position_std``)."""
    out = []
    for item in sets:
        section, key, _ = parse_set(item, None) if isinstance(item, str) else tuple(item)
        if field_is_traced(f"{section}.{key}", schema):
            out.append(f"{section}.{_ALIASES.get((section, key), key)}")
    return out


def check_sets_read(cfg: Config, sets) -> None:
    """Refuse a ``--set`` of a traced value the loop as configured does not read (one line,
    :func:`~fmomr_jax.engine.reads.check_read`): it would change nothing."""
    from .engine.reads import check_read

    paths = traced_set_paths(sets, schema_for(cfg.data)) if sets else []
    if paths:
        params, settings = cfg.params, cfg.settings
        for path in paths:
            check_read(params, settings, path, "--set ")


def paper_config(**sets) -> Config:
    """Shortcut: the paper preset with dotted overrides, ``paper_config(**{"outer.T_y": 0.4})``."""
    return load_config("paper", sets=[(*k.split("."), v) for k, v in sets.items()])


INPUT_SECTIONS = frozenset(SCHEMA) | frozenset(KINDS)
"""Every section a config (and so a sweep table's input column) can have."""


def field_is_traced(path: str, schema=None) -> bool:
    schema = schema or SCHEMA
    section, _, key = path.partition(".")
    return section in schema and key in schema[section] and not is_static_path(path)


__all__ = ["ConfigError", "Config", "load_config", "SCHEMA", "schema_for", "validate", "resolve", "parse_set"]
