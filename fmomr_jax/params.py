"""Traced parameters (pytrees) and static settings.

Every leaf of :class:`Params` is an array that may carry a leading batch axis for ``vmap``;
changing a value never recompiles. :class:`Settings` holds the structure (sample time and
count, integrator substeps, discretization, plant, ...): it is hashable, and a change
recompiles. Section and field names match the TOML config (``fmomr simulate``).

Each type checks itself (docs/getting-started.md#what-is-checked-where): :class:`Settings`
every field when it is made or replaced, and :class:`RobotParams`, :class:`LimitParams` and
:class:`InitialParams` their concrete values when made, against the :class:`~fmomr_jax.fields.Field`
each field declares; the config reads its ``[settings]``, ``[robot]``, ``[limits]`` and
``[initial]`` schema from them, so a value gets one check and one message wherever it comes from.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
from dataclasses import dataclass
from typing import Any, Callable, dataclass_transform

import jax
import jax.numpy as jnp
import numpy as np

from .errors import ConfigError
from .fields import FIELD_KEY, Field, check_array, check_fields, check_known, check_value, is_concrete, mark_passed
from .registry import KINDS


def _field(field: Field, default: Any = dataclasses.MISSING):
    """A dataclass field that declares its config :class:`~fmomr_jax.fields.Field`."""
    return dataclasses.field(default=default, metadata={FIELD_KEY: field})


def schema_of(cls) -> dict[str, Field]:
    """The :class:`~fmomr_jax.fields.Field` each field of ``cls`` declares, by name."""
    return {f.name: f.metadata[FIELD_KEY] for f in dataclasses.fields(cls) if FIELD_KEY in f.metadata}


@dataclass_transform(frozen_default=True, field_specifiers=(_field, dataclasses.field))
def _pytree(section: str):
    """A frozen dataclass and JAX pytree whose concrete values are checked when it is made
    (against the fields it declares, named ``section.KEY``). JAX rebuilds it without
    ``__init__`` (its own unflatten, as a component's), so a tracer or an ``in_axes`` tree
    never meets the check."""

    def wrap(cls):
        cls = dataclass(frozen=True)(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        schema = schema_of(cls)
        init = cls.__init__

        def __init__(self, *args, **kwargs):
            init(self, *args, **kwargs)
            check_fields(self, section, schema)

        if schema:  # Params itself declares no field of its own: its parts check themselves
            __init__.__doc__ = init.__doc__
            cls.__init__ = __init__  # type: ignore[misc]

        def unflatten(_, children):
            obj = object.__new__(cls)
            for n, v in zip(names, children):
                object.__setattr__(obj, n, v)
            return obj

        jax.tree_util.register_pytree_with_keys(
            cls, lambda o: ([(jax.tree_util.GetAttrKey(n), getattr(o, n)) for n in names], None), unflatten,
            lambda o: ([getattr(o, n) for n in names], None))
        return cls

    return wrap


class _Section:
    """Base of the robot's, the limits' and the start's types: the schema of their fields."""

    @classmethod
    def schema(cls) -> dict[str, Field]:
        """The :class:`~fmomr_jax.fields.Field` of each field, by name (the config's section)."""
        return dict(_section_fields(cls))  # type: ignore[arg-type]


@functools.lru_cache(maxsize=None)
def _section_fields(cls) -> dict[str, Field]:
    return schema_of(cls)


def _pos(**kw) -> Field:
    return Field("float", low=0.0, **kw)


@_pytree("robot")
class RobotParams(_Section):
    """Robot constants (Table 2). Lengths in m, mass in kg, inertias in kg m^2."""

    lx: Any = _field(_pos(doc="m"))
    ly: Any = _field(_pos(doc="m"))
    mass: Any = _field(_pos(doc="kg"))
    radius: Any = _field(_pos(doc="wheel radius, m"))
    I_z: Any = _field(_pos(doc="yaw inertia, kg m^2"))  # inside Y of (3)
    I_w: Any = _field(_pos(doc="wheel inertia, kg m^2"))  # on the diagonal of (3)
    damping: Any = _field(Field("vector", size=4, low=0.0, low_open=False))  # D of (4), diagonal, Float[Array, "4"]


@_pytree("limits")
class LimitParams(_Section):
    """Saturation limits; ``inf`` means none (the default)."""

    twist: Any = _field(Field("vector", size=3, low=0.0, allow_inf=True))  # Float[Array, "3"], |v_x|, |v_y|, |w_z|
    wheel_speed: Any = _field(Field("vector", size=4, low=0.0, allow_inf=True))  # Float[Array, "4"], |omega_d|
    torque: Any = _field(Field("vector", size=4, low=0.0, allow_inf=True))  # Float[Array, "4"], |tau|


@_pytree("initial")
class InitialParams(_Section):
    """The start: the pose (X, Y, theta) and the wheel speeds."""

    pose: Any = _field(Field("vector", size=3, doc="[x, y, theta], m, m, rad"))  # Float[Array, "3"]
    wheel_speed: Any = _field(Field("vector", size=4, doc="rad/s"))  # Float[Array, "4"]


@_pytree("params")
class Params:
    """Every traced value of one closed loop. The parts of the loop are components
    (:mod:`fmomr_jax.model.components`), one field per kind (:data:`~fmomr_jax.registry.KINDS`),
    each owning its parameters: the paper's (the laws of :data:`~fmomr_jax.model.controllers.BUNDLES`,
    made by the config from ``components.controller`` and their sections, and so on) or a user's."""

    robot: RobotParams
    """The robot's constants (``[robot]``: lx, ly, radius in m, mass in kg, I_z and I_w in
    kg m^2, damping ``Float[Array, "4"]``)."""
    limits: LimitParams
    """The saturation limits (``[limits]``): twist ``Float[Array, "3"]`` (m/s, m/s, rad/s),
    wheel_speed ``Float[Array, "4"]`` (rad/s), torque ``Float[Array, "4"]`` (N m); inf: none."""
    initial: InitialParams
    """The start (``[initial]``): pose ``Float[Array, "3"]`` (m, m, rad), wheel_speed
    ``Float[Array, "4"]`` (rad/s)."""
    reference: Any
    """A :class:`~fmomr_jax.Reference`: the circle (37), a line, a figure 8, or a user's."""
    sensor: Any
    """A :class:`~fmomr_jax.Sensor`: the Gaussian noise (``[noise]``; off unless enabled), or a user's."""
    outer: Any
    """An :class:`~fmomr_jax.OuterLaw`: :class:`~fmomr_jax.PaperOuter` (11),
    :class:`~fmomr_jax.ProportionalOuter` (FP), or a user's."""
    inner: Any
    """An :class:`~fmomr_jax.InnerLaw`: :class:`~fmomr_jax.PaperInner` (20),
    :class:`~fmomr_jax.SlidingModeInner` (SMC), or a user's."""
    plant: Any
    """A :class:`~fmomr_jax.Plant`: :class:`~fmomr_jax.DynamicPlant` (4) with its uncertainty
    (38), :class:`~fmomr_jax.KinematicPlant`, or a user's."""
    compensator: Any = None
    """A :class:`~fmomr_jax.Compensator` (the :class:`~fmomr_jax.T1FNN` (16)-(19)); None: no
    compensation."""
    estimator: Any = None
    """An :class:`~fmomr_jax.Estimator` (the :class:`~fmomr_jax.KalmanFilter` (21)-(25)); None: the
    measured pose is fed back."""
    disturbance: Any = None
    """A :class:`~fmomr_jax.Disturbance` added to the uncertainty F of (4); None: none."""
    predefined_time: Any = None
    """The :class:`~fmomr_jax.PredefinedTimeFunction` of the four loops:
    :class:`~fmomr_jax.PaperPredefinedTime` (h (10)) or a user's."""
    actuator: Any = None
    """An :class:`~fmomr_jax.Actuator` between the controller's command and the plant
    (:class:`~fmomr_jax.OneSampleDelay`: a computation delay, docs/model.md §9.1); None: the plant
    receives the command."""


def _aliases():
    """The config's sections that stand for components' fields: section -> (key -> kind, the
    classes whose fields they are; None: any). ``[controller]`` is the paper's one table of its
    laws' gains (an input alias: each key is one kind's), ``[filter]`` and ``[noise]`` the
    config's names of the Kalman filter's and the noise's sections."""
    from .model.controllers import CONTROLLER_KEYS
    from .model.kalman import KalmanFilter
    from .model.sensor import DelayedGaussianNoise, GaussianNoise

    # [noise] holds the delayed noise's latency too: the paper's noise has no such field, so a
    # path naming it there is refused (resolve_path).
    return {"controller": (CONTROLLER_KEYS, None),
            "filter": ({key: "estimator" for key in KalmanFilter.schema()}, (KalmanFilter,)),
            "noise": ({key: "sensor" for key in DelayedGaussianNoise.schema()}, (GaussianNoise,))}


MAX_SAMPLES = 100_000_000
"""The most samples a run may have: ``t_final / dt`` above this is a typo, not a simulation."""


def check_samples(settings: dict) -> None:
    """The checks of :class:`Settings` that tie its fields together, on those of its fields a
    (partial) ``[settings]`` table gives: ``dt <= t_final``, at most :data:`MAX_SAMPLES`
    samples, a whole number of samples, and ``checkpoint_segments`` dividing them. The config
    and :class:`Settings` both call it: one check, one message.

    Raises:
      ConfigError: one line naming the field, the value and what is allowed.
    """
    if "dt" not in settings or "t_final" not in settings:
        return
    dt, t_final = settings["dt"], settings["t_final"]
    if t_final < dt:
        raise ConfigError(f"settings.t_final = {t_final} is out of range: allowed t_final >= settings.dt = {dt}")
    ratio = t_final / dt
    if ratio > MAX_SAMPLES:
        raise ConfigError(f"settings.t_final = {t_final} is out of range: allowed t_final/dt <= {MAX_SAMPLES:.0e} "
                          f"samples (dt = {dt})")
    n = int(round(ratio))
    # t_final/dt in floating point is within a few ulps of the sample count it stands for.
    if abs(ratio - n) > 1e-6:
        raise ConfigError(f"settings.t_final = {t_final} is out of range: allowed a whole number of samples of "
                          f"settings.dt = {dt} (t_final/dt = {ratio:.6g})")
    segments = settings.get("checkpoint_segments", 0)
    if segments and n % segments:
        raise ConfigError(f"settings.checkpoint_segments = {segments} is out of range: allowed a divisor of the "
                          f"sample count {n} (t_final/dt), or 0")


@dataclass(frozen=True)
class Settings:
    """Static configuration: hashable; a change means a new compiled function.

    Attributes mirror the ``[settings]`` table of the TOML config. Every field is checked
    when the settings are made and by :meth:`replace` (its range or choices, and
    :func:`check_samples`): a bad value raises :class:`~fmomr_jax.ConfigError` with the line
    the config gives for it.
    """

    dt: float = _field(_pos(doc="sample time Ts, s"), 1e-3)
    """The sample time Ts, s."""
    t_final: float = _field(_pos(doc="horizon, s"), 10.0)
    """The horizon, s: ``n_steps = round(t_final / dt)`` samples, a whole number."""
    substeps: int = _field(Field("int", low=1, high=1000, low_open=False, high_open=False,
                                 doc="RK4 substeps per sample"), 1)
    """RK4 steps per sample of the plant."""
    discretization: str = _field(Field("choice", choices=("exact", "explicit")), "exact")
    """``"exact"`` (the exact-flow rate, docs/model.md §4) or ``"explicit"`` (the literal law)."""
    # No controller here: the laws are the components Params holds. The config's
    # components.controller chooses which of the paper's it makes (controllers.BUNDLES).
    band: float = _field(_pos(doc="settling band, in the signal's unit"), 0.02)
    """The absolute settling band b, in the error's unit (m or rad) (docs/model.md §11)."""
    # No uncertainty or plant here: the plant is a component of Params (the config's
    # components.plant chooses DynamicPlant (4), with plant.uncertainty its F, or KinematicPlant).
    # The reference is a component of Params (the config's components.reference chooses it); the
    # Python API may still pass a function f(t, radius, rate) here, with the component's radius, rate.
    reference: Callable | None = None
    """None (the reference component of the params), or a function ``f(t, radius, rate)``
    returning ``(pose_d, pose_d_dot)`` (Python API only)."""
    coupling: bool = _field(Field("bool"), False)
    """Add the coupling terms w e_y, -w e_x of (8) (docs/model.md §5)."""
    # No filter switch: the estimator is a component of Params (the config's
    # components.estimator chooses the Kalman filter or none).
    dtype: str = _field(Field("choice", choices=("float64", "float32")), "float64")
    """``"float64"`` or ``"float32"``: the dtype of the loop's arrays."""
    saturation: str = _field(Field("choice", choices=("hard", "smooth")), "hard")
    """``"hard"`` (clip to the limits) or ``"smooth"`` (L tanh(x/L), for gradients)."""
    record: bool = _field(Field("bool"), False)
    """Keep the time series (``SimulationResult.series``); else the metrics only."""
    divergence_position: float = _field(_pos(), 1e3)
    """The tracking error, m, beyond which a run is diverged (docs/model.md §12)."""
    divergence_wheel_speed: float = _field(_pos(), 1e6)
    """The wheel speed, rad/s, beyond which a run is diverged."""
    checkpoint_segments: int = _field(Field("int", low=0, low_open=False), 0)
    """> 0: the scan in that many segments under ``jax.checkpoint`` (gradients with bounded
    memory); it must divide the number of samples."""

    def __post_init__(self):
        if self.reference is not None and not callable(self.reference):
            raise TypeError(f"settings.reference = {self.reference!r}: allowed None or a function f(t, radius, rate); "
                            f"a named reference is a component of the params (load_config(sets=["
                            f"'components.reference={self.reference}']))")
        values = {}
        for name, field in _section_fields(Settings).items():
            value = getattr(self, name)
            if isinstance(value, np.generic):  # a NumPy scalar is the number it holds
                value = value.item()
            elif isinstance(value, numbers.Integral) and not isinstance(value, bool) and field.kind == "int":
                value = int(value)
            values[name] = check_value(f"settings.{name}", value, field)
            object.__setattr__(self, name, values[name])  # normalised: 1 -> 1.0, as the config's
        check_samples(values)

    @classmethod
    def schema(cls) -> dict[str, Field]:
        """The :class:`~fmomr_jax.fields.Field` of each field (the config's ``[settings]``)."""
        return dict(_section_fields(cls))  # type: ignore[arg-type]

    @property
    def n_steps(self) -> int:
        """The number of samples, ``round(t_final / dt)``."""
        return int(round(self.t_final / self.dt))

    def replace(self, **changes) -> "Settings":
        """These settings with some fields changed: ``settings.replace(record=True)``.

        Args:
          **changes: field name -> new value.

        Returns:
          New :class:`Settings` (a new compiled function where they are used).

        Raises:
          ConfigError: a value out of its range or choices (one line, as the config's), or a
            field :class:`Settings` does not have (with the nearest one).
        """
        check_known("settings", changes, (f.name for f in dataclasses.fields(self)))
        return dataclasses.replace(self, **changes)


def resolve_path(params: Params, path: str) -> str:
    """The path in ``params`` of a config path: ``controller.KEY`` (the paper's one table of
    its laws' gains, an input alias) is ``outer.KEY``, ``inner.KEY``, ``compensator.KEY`` or
    ``predefined_time.KEY``, the one kind that has KEY; ``filter.KEY`` is the Kalman filter's
    ``estimator.KEY`` and ``noise.KEY`` the noise's ``sensor.KEY``; any other path is itself.

    Raises:
      ValueError: a component's path (or an alias of one) where that component is absent or
        does not have KEY.
    """
    section, _, key = path.partition(".")
    aliases = _aliases()
    if section not in aliases and (section not in KINDS or not key):
        return path
    from .model.components import describe

    keys, classes = aliases[section] if section in aliases else ({key: section}, None)
    kind = keys.get(key)
    part = getattr(params, kind) if kind else None
    if (kind is None or part is None or (classes is not None and not isinstance(part, classes))
            or key not in type(part).schema()):
        held = "none" if part is None else describe(type(part))
        where = f"the {kind} component is {held}" if kind else "no component of the paper has it"
        raise ValueError(f"{path}: {where}; allowed the parameters of the components the params hold "
                         f"({', '.join(k + '.*' for k in KINDS if getattr(params, k) is not None)})")
    return f"{kind}.{key}"


def leaf_path(key_path) -> str:
    """The dotted name of a leaf from its pytree key path (``jax.tree_util.tree_leaves_with_path``):
    ``outer.T_y``, ``initial.pose``."""
    return ".".join(str(getattr(k, "name", getattr(k, "key", k))) for k in key_path)


POSE_COLUMNS = ("initial.pose.x", "initial.pose.y", "initial.pose.theta")
"""The columns of ``initial.pose`` in a table (sweeps, DataFrames): one per coordinate."""


def config_path(params: Params, path: str) -> str:
    """The config's name of a path in ``params``: a parameter of the paper's Kalman filter or
    noise is ``filter.KEY`` or ``noise.KEY``; any other path (``outer.T_y``,
    ``predefined_time.m_y``) is itself, the one name inputs and outputs use."""
    section, _, key = path.partition(".")
    part = getattr(params, section, None) if section in KINDS else None
    for alias, (keys, classes) in _aliases().items():
        if classes is None:
            continue  # [controller]: on input only
        if part is not None and isinstance(part, classes) and keys.get(key) == section:
            return f"{alias}.{key}"
    return path


def replace(params: Params, **sections) -> Params:
    """Return ``params`` with some fields replaced, by dotted path: ``replace(p, **{"outer.T_x": 2.0})``
    (``controller.T_x``, the paper's name, is the same field: :func:`resolve_path`).

    Args:
      params: the :class:`Params`.
      **sections: dotted path (``SECTION.KEY`` as in a config, or a whole ``SECTION``) -> new
        value: a number or an array, with a leading batch axis for :func:`~fmomr_jax.simulate_batch`.
        A field keeps its dtype.

    Returns:
      New :class:`Params` (the old ones are unchanged).

    Raises:
      ValueError: a path of a component the params do not hold, or that it does not have.
    """
    out = params
    for path, value in sections.items():
        section, _, key = resolve_path(out, path).partition(".")
        sub = getattr(out, section)
        if key:
            # The value as given, before the cast below (2**31 as an int32 leaf would overflow).
            schema = sub.value_schema() if hasattr(sub, "value_schema") else getattr(type(sub), "schema", dict)()
            checked = key in schema and is_concrete(value)
            if checked:
                check_array(config_path(out, f"{section}.{key}"), value, schema[key])
            # Keep the leaf's dtype (a weakly typed Python float would change the signature).
            old = getattr(sub, key)
            new = jnp.asarray(value, dtype=jnp.asarray(old).dtype)
            if checked and (new.dtype == jnp.float64 or jnp.issubdtype(new.dtype, jnp.integer)):
                mark_passed(new, schema[key])  # an exact cast of the value checked (float32 may round)
            sub = dataclasses.replace(sub, **{key: new})
        else:
            sub = value
        out = dataclasses.replace(out, **{section: sub})
    return out


def get_field(params: Params, path: str):
    """The value of one field by dotted path, the inverse of :func:`replace`.

    Args:
      params: the :class:`Params`.
      path: ``SECTION.KEY`` as in a config (``outer.T_y``, ``controller.m_y``, ``filter.Q``).

    Returns:
      The field's array (with its batch axis, if any).

    Raises:
      ValueError: a path of a component the params do not hold, or that it does not have.
    """
    section, key = resolve_path(params, path).split(".")
    return getattr(getattr(params, section), key)


def cast(params: Params, dtype) -> Params:
    """Cast every floating leaf to ``dtype`` (integers, such as the seed, stay)."""

    def _cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(_cast, params)
