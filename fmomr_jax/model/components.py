"""Components: the parts of the closed loop a user brings in a file of their own.

A component is a frozen dataclass registered as a JAX pytree (the pattern of diffrax's terms
and brax's environments, without a framework: docs/architecture.md says why). Its
parameters, declared with :func:`param`, are traced leaves: vmapped over by a sweep,
differentiated by the tuner, changed without recompiling. Its options, declared with
:func:`static`, are part of the pytree's structure: a change compiles once more. The class
itself is static too, so one compiled loop serves every value of a component's parameters.

A parameter's range and unit are where the config's validation comes from: the section of a
component (``[outer]`` for the outer law) is checked by the same engine as the built-in ones
(:mod:`fmomr_jax.fields`), and its fields are valid ``--set``, ``[sweep.vary]`` and
``[tune] fields`` paths.

The kinds a user can replace (:data:`~fmomr_jax.registry.KINDS`), each a base class with the call the loop makes:

- :class:`OuterLaw` (``outer``): body twist from the body-frame error, in place of (11);
- :class:`InnerLaw` (``inner``): wheel torques, in place of (20);
- :class:`Compensator` (``compensator``): an adaptive estimate of the uncertainty added to the
  inner law's torque, in place of the T1FNN (16)-(19);
- :class:`Reference` (``reference``): the trajectory to track, in place of the circle (37);
- :class:`Sensor` (``sensor``): the measured pose and velocity, in place of the paper's
  Gaussian measurement noise; it may carry a state (a buffer of past samples: a latency);
- :class:`Estimator` (``estimator``): the pose fed back to the outer law, from the measured
  pose and velocity, in place of the Kalman filter (21)-(25);
- :class:`Plant` (``plant``): the robot over one sample, in place of the wheel dynamics (4)
  integrated by RK4 (or the kinematic plant);
- :class:`Disturbance` (``disturbance``): an extra torque d(omega, t) on the wheels, added to
  the uncertainty F of (4);
- :class:`Actuator` (``actuator``): the path from the controller's command (after the limits)
  to the plant, with a state of its own (a computation delay, a motor's lag); none by default;
- :class:`~fmomr_jax.model.predefined_time.PredefinedTimeFunction` (``predefined_time``): the g of
  both predefined-time laws in place of the paper's h.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from typing import Any, ClassVar, NamedTuple, dataclass_transform

import jax
import jax.numpy as jnp

from ..fields import Field, check_fields, check_known

_FIELD = "fmomr_field"
_STATIC = "fmomr_static"


def param(default: Any = dataclasses.MISSING, *, low: float | None = None, high: float | None = None,
          low_open: bool = True, high_open: bool = True, size: int = 0, rules: bool = False, integer: bool = False,
          unit: str = "", doc: str = "", above_dt: bool = False):
    """A traced parameter of a component, with its allowed range and unit.

    The range and unit are what the config checks a value against (``--set``,
    ``[sweep.vary]``, ``[tune] fields``), and the tuner's reparameterisation keeps a tuned value
    inside the range.

    Args:
      default: a number (or a tuple of ``size`` numbers); without one the config must give it.
      low: the lower end of the range; None: unbounded below.
      high: the upper end of the range; None: unbounded above.
      low_open: ``low`` itself is outside the range (``low < x``); False: ``low <= x``.
      high_open: ``high`` itself is outside the range.
      size: n > 0 makes it a vector of n (a config may give one number for all).
      rules: a (K, 4) rule-base array (K numbers, the same on every input, or K rows of 4).
      integer: an integer (a seed), an int32 leaf.
      unit: the unit shown in messages and the explorer (``"s"``, ``"m/s"``).
      doc: one line on what it is.
      above_dt: a time that must be longer than the sample time (a predefined time T): the
        config refuses ``settings.dt`` >= it, and the tuner keeps it above dt.

    Returns:
      A ``dataclasses.field`` carrying the config field; use it as a class attribute's default
      in a :func:`component`.
    """
    kind = "rules" if rules else "int" if integer else "vector" if size else "float"
    spec = Field(kind, size=size, low=low, high=high, low_open=low_open, high_open=high_open, unit=unit, doc=doc,
                 above_dt=above_dt)
    return dataclasses.field(default=default, metadata={_FIELD: spec})


def static(default: Any = dataclasses.MISSING, *, doc: str = ""):
    """A static option of a component (hashable: a string, a number, a tuple): part of the
    compiled structure, so a change compiles once more. Not settable from a config file.

    Args:
      default: the option's default; without one the component's constructor needs it.
      doc: one line on what it is.

    Returns:
      A ``dataclasses.field``; use it as a class attribute's default in a :func:`component`.
    """
    return dataclasses.field(default=default, metadata={_STATIC: doc})


@dataclass_transform(frozen_default=True, field_specifiers=(param, static, dataclasses.field))
def component(cls):
    """Make ``cls`` a frozen dataclass and a JAX pytree: :func:`param` fields (and undecorated
    ones) are its traced leaves, :func:`static` fields its structure. Use it as a class
    decorator on a subclass of one of the interfaces (:class:`OuterLaw`, ...).

    Args:
      cls: the class.

    Returns:
      The same class, now a frozen dataclass registered as a pytree (its structure includes
      the class, so a compiled loop never serves another component class).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    statics = [f.name for f in fields if _STATIC in f.metadata]
    data = [f.name for f in fields if _STATIC not in f.metadata]
    # A custom node, not jax.tree_util.register_dataclass: under jax 0.10.2 two dataclass nodes
    # of different classes with the same field names compare equal as tree structures (their
    # hashes differ), so on a hash collision a jit cache could run the program compiled for
    # another component class. A custom node's structure includes its class.

    def flatten_with_keys(obj):
        return [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data], tuple(getattr(obj, n) for n in statics)

    def flatten(obj):
        return [getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in statics)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for n, v in zip(data, children):
            object.__setattr__(obj, n, v)
        for n, v in zip(statics, aux):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    # Made or replaced (dataclasses.replace calls __init__), its concrete values are checked
    # against their param(...) declarations; JAX's unflatten above bypasses __init__, so a
    # tracer or an in_axes tree never meets the check.
    init = cls.__init__

    def __init__(self, *args, **kwargs):
        init(self, *args, **kwargs)
        check_values(self)

    __init__.__signature__ = inspect.signature(init)  # type: ignore[attr-defined]
    __init__.__doc__ = init.__doc__
    cls.__init__ = __init__  # type: ignore[misc]
    return cls


def section_name(cls) -> str:
    """The config section a component's fields are named in: its kind's (``outer``), or the
    paper's name for it (``filter`` for the Kalman filter, ``noise`` for the paper's noise)."""
    return getattr(cls, "config_section", "") or cls.kind


def check_values(part) -> bool:
    """Check a component's concrete parameter values against their :func:`param` declarations,
    entry by entry (a batch too), then its own cross-field check (:meth:`Component.validate`).
    Tracers (inside a user's ``jit``, ``grad`` or ``vmap``) are not checked: their values are
    abstract. Called when a component is made or replaced, and by
    :func:`fmomr_jax.validation.check_params` at each entry point.

    Raises:
      ConfigError: the line the config gives for that value (``predefined_time.m_y = 0.7 is out
        of range: allowed 0.0 < m_y < 0.5``).
    """
    cls = type(part)
    return check_fields(part, section_name(cls), part.value_schema(), _declared(cls), part.validate)  # type: ignore[arg-type]


@functools.lru_cache(maxsize=None)
def _declared(cls) -> frozenset:
    """The names of a component class's fields declared with :func:`param`."""
    return frozenset(f.name for f in dataclasses.fields(cls) if _FIELD in f.metadata)


class Component:
    """Base of every component: its parameters' schema and defaults, from its fields."""

    kind: ClassVar[str] = ""

    @classmethod
    def schema(cls) -> dict[str, Field]:
        """The config field of each traced parameter (a plain field: any finite number)."""
        return dict(_schema(cls))  # type: ignore[arg-type]

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Default of each traced parameter that has one."""
        out = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if _STATIC in f.metadata or f.default is dataclasses.MISSING:
                continue
            out[f.name] = list(f.default) if isinstance(f.default, tuple) else f.default
        return out

    def value_schema(self) -> dict[str, Field]:
        """The field each traced parameter's concrete values are checked against, by name: its
        config section's (:func:`section_schema`). A component whose range depends on one of its
        static options (a buffer's length) overrides it.

        Returns:
          ``{name: Field}``.
        """
        return section_schema(self.kind, type(self))

    def replace(self, **changes):
        """This component with some parameters (or options) changed, checked as when it is made:
        ``law.replace(T_y=0.4)``.

        Args:
          **changes: field name -> new value.

        Returns:
          A new component of the same class.

        Raises:
          ConfigError: a value out of its range (the config's line for it), or a field the
            class does not have (with the nearest one).
        """
        check_known(section_name(type(self)), changes, (f.name for f in dataclasses.fields(self)))  # type: ignore[arg-type]
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def validate(self) -> None:
        """Checks of this component's values that tie its fields together, where a field's own
        range (:func:`param`) is not enough: none by default. Called after the fields' own
        checks when the component is made or replaced, and at each entry point; a value that
        is a tracer is not checked (:func:`fmomr_jax.fields.is_concrete` says which are).

        Raises:
          ConfigError: one line naming the field, the value and what is allowed.
        """

    def for_batch(self, varying: frozenset):
        """This component for a batch whose runs differ in the traced fields named in ``varying``
        and share the others: itself, unless knowing that lets it compute something once for
        every run (:class:`~fmomr_jax.model.sensor.GaussianNoise`: a shared seed's draw). Called by
        :func:`~fmomr_jax.simulate_batch` and the falsifier inside ``vmap``, on one run's
        component; the result must compute the same values (its static fields may differ)."""
        return self

    @classmethod
    def from_section(cls, values: dict):
        """An instance from its validated config section (``{name: value}``, extra keys
        ignored): each traced parameter a float64 array. A component whose parameters need
        more than that (a rule base made of two fields) overrides it."""
        import numpy as np

        def value(name, field):
            if field.kind == "int":  # a seed: an int32 leaf (a sweep gives each run its own)
                return jnp.asarray(int(values[name]), jnp.int32)
            return jnp.asarray(np.asarray(values[name], float))

        return cls(**{name: value(name, field) for name, field in cls.schema().items()})


@functools.lru_cache(maxsize=None)
def _schema(cls) -> dict[str, Field]:
    """A component class's fields, made once per class (a class's fields never change)."""
    return {f.name: f.metadata.get(_FIELD, Field("float")) for f in dataclasses.fields(cls)
            if _STATIC not in f.metadata}


def static_fields(cls) -> tuple[str, ...]:
    """The names of a component's :func:`static` options."""
    return tuple(f.name for f in dataclasses.fields(cls) if _STATIC in f.metadata)


def section_schema(kind: str, cls) -> dict[str, Field]:
    """The config section of a component of ``kind``: its fields. A predefined-time function
    serves the four loops, so each of its parameters is a vector over (x, y, theta, w), unless
    the class names a field per loop itself (``vector_fields = False``)."""
    return dict(_section_schema(kind, cls))


@functools.lru_cache(maxsize=None)
def _section_schema(kind: str, cls) -> dict[str, Field]:
    fields = cls.schema()
    if kind == "predefined_time" and getattr(cls, "vector_fields", True):
        fields = {k: dataclasses.replace(f, kind="vector", size=4, doc=(f.doc + "; over x, y, theta, w").lstrip("; "))
                  for k, f in fields.items()}
    return fields


def describe(cls) -> str:
    """``module:Class``, how an error names a component."""
    return f"{cls.__module__}:{cls.__qualname__}"


class OuterLaw(Component):
    """The position loop: in place of (11).

    The loop calls :meth:`twist` once per sample with the body-frame error of the filtered
    feedback and the reference's velocity in the body frame; it then adds the coupling terms
    (when ``settings.coupling``) and applies the twist and wheel-speed limits.
    """

    kind: ClassVar[str] = "outer"

    def twist(self, error, feedforward, context):
        """Commanded body twist (v_x, v_y, w_z), ``Float[Array, "3"]``.

        Args:
          error: body-frame error (e_x, e_y, e_theta), ``Float[Array, "3"]``.
          feedforward: reference velocity in the body frame, ``Float[Array, "3"]``.
          context: :class:`~fmomr_jax.model.controllers.LoopContext`: ``dt`` (Ts, a Python float),
            ``discretization`` and the loops' predefined-time ``function`` (``function.loop(i)``
            is axis i's).
        """
        raise NotImplementedError(f"{describe(type(self))} must define twist(error, feedforward, context)")

    def settling_bound(self):
        """The settling bound per axis (x, y, theta) that the metrics verify (``bound``,
        ``within_bound``): by default the fields ``T_x``, ``T_y``, ``T_theta``; a law
        without them returns its own (``inf``: no promise)."""
        names = ("T_x", "T_y", "T_theta")
        if not all(hasattr(self, n) for n in names):
            raise TypeError(f"{describe(type(self))} has no fields T_x, T_y, T_theta: define "
                            f"settling_bound(self) returning the bound per axis, Float[Array, \"3\"]")
        return jnp.stack([jnp.asarray(getattr(self, n)) for n in names])

    def bound_labels(self) -> tuple[str, str, str]:
        """What reports call the bound on x, y and theta: the sweep's verdict line says
        ``y settled at 0.118 s <= T_y = 0.5 s``.

        The default depends on where the bound comes from. If the law uses the default
        :meth:`settling_bound` (the fields ``T_x``, ``T_y``, ``T_theta``), the labels are those
        field names. If the law has its own ``settling_bound``, the labels are ``the law's bound
        on x``, ``... on y`` and ``... on theta``. To get other labels, override this method
        (``return ("T", "T", "T")``). It is called on the host, on a concrete law, when a report
        is made.

        Returns:
          Three non-empty strings, for x, y and theta.
        """
        names = ("T_x", "T_y", "T_theta")
        if type(self).settling_bound is OuterLaw.settling_bound and all(hasattr(self, n) for n in names):
            return names
        return ("the law's bound on x", "the law's bound on y", "the law's bound on theta")

    def band_entry_time(self, e0, band, context):
        """The predicted time to enter the band from e0, per axis (the ``predicted`` metric);
        NaN by default (the law makes no prediction).

        Args:
          e0: the initial body-frame error, ``Float[Array, "3"]``, m, m, rad.
          band: the settling band b (``settings.band``).
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          The time per axis, ``Float[Array, "3"]``, s.
        """
        del band, context
        return jnp.full_like(e0, math.nan)


class InnerInputs(NamedTuple):
    """What the loop gives an :class:`InnerLaw` each sample (all ``Float[Array, "4"]`` but M)."""

    wheel_error: Any
    """e_w = omega_d - omega, rad/s."""
    wheel_speed: Any
    """omega, the true wheel speeds, rad/s."""
    wheel_speed_d_dot: Any
    """omega_d', the backward difference of omega_d over one sample (0 at k = 0), rad/s^2."""
    network_term: Any
    """The compensator's F_hat (the T1FNN's (16)-(18)), N m; 0 without a compensator."""
    inertia: Any
    """M of (3), ``Float[Array, "4 4"]``, kg m^2."""
    damping: Any
    """The diagonal of D of (4), N m s/rad."""


class InnerLaw(Component):
    """The wheel-speed loop: in place of (20). The loop applies the torque limit after it."""

    kind: ClassVar[str] = "inner"

    def torque(self, inputs: InnerInputs, context):
        """Wheel torques tau, before the torque limit.

        Args:
          inputs: the :class:`InnerInputs` of this sample.
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          tau, ``Float[Array, "4"]``, N m.
        """
        raise NotImplementedError(f"{describe(type(self))} must define torque(inputs, context)")


class Compensator(Component):
    """An adaptive estimate F_hat of the wheels' uncertainty, added to the inner law's torque:
    in place of the T1FNN (16)-(19). It carries a state (the T1FNN's weights theta), started by
    :meth:`init` and advanced once per sample by :meth:`compensate`."""

    kind: ClassVar[str] = "compensator"

    def init(self, dtype):
        """The state at t = 0.

        Args:
          dtype: the loop's float dtype (``settings.dtype``).

        Returns:
          A pytree of arrays of ``dtype`` (the T1FNN: zero weights, ``Float[Array, "K 4"]``).
        """
        raise NotImplementedError(f"{describe(type(self))} must define init(dtype)")

    def compensate(self, state, wheel_speed, wheel_error, context):
        """The term added to the torque at t_k, and the state after the sample's adaptation.

        Args:
          state: the state at t_k.
          wheel_speed: omega at t_k, ``Float[Array, "4"]``, rad/s (the T1FNN's inputs).
          wheel_error: e_w at t_k, ``Float[Array, "4"]``, rad/s (what (19) adapts on).
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          ``(F_hat, next state)``: F_hat ``Float[Array, "4"]`` in N m, from the state at t_k.
        """
        raise NotImplementedError(f"{describe(type(self))} must define compensate(state, wheel_speed, "
                                  f"wheel_error, context)")


class Reference(Component):
    """The trajectory to track: in place of the paper's circle (37). Called once per sample
    (and once more, at t_{k+1}, by the divergence check)."""

    kind: ClassVar[str] = "reference"

    def at(self, t):
        """The reference at time t.

        Args:
          t: the time, s, a scalar.

        Returns:
          ``(pose_d, pose_d_dot)``: (X_d, Y_d, theta_d) in the world frame (m, m, rad) and its
          time derivative, each ``Float[Array, "3"]``.
        """
        raise NotImplementedError(f"{describe(type(self))} must define at(t)")


class Sensor(Component):
    """The measurement: in place of the paper's Gaussian noise on the measured pose and world
    velocity (docs/model.md §8.1). Called once per sample, before the estimator.

    A sensor defines :meth:`measure`. One with a memory (a latency: the pose of some samples
    ago, docs/model.md §9.1) also defines :meth:`init`, its state at t = 0, and
    :meth:`observe`, which the loop calls: by default it calls :meth:`measure` and keeps the
    state (None: a stateless sensor adds nothing to the loop's carry)."""

    kind: ClassVar[str] = "sensor"

    def init(self, pose, dtype):
        """The state at t = 0, from the start pose: None (no state) by default.

        Args:
          pose: the start pose (X, Y, theta), ``Float[Array, "3"]``.
          dtype: the loop's float dtype.

        Returns:
          A pytree of arrays of ``dtype`` (the delayed sensor: a ring buffer of past samples),
          or None.
        """
        del pose, dtype
        return None

    def observe(self, state, pose, velocity, k, context):
        """The measurement at t_k and the state after it; by default :meth:`measure`, the state
        unchanged.

        Args:
          state: the state after t_{k-1} (:meth:`init`'s at k = 0).
          pose: the true world pose (X, Y, theta) at t_k, ``Float[Array, "3"]``, m and rad.
          velocity: the world velocity from the wheel speeds (2), turned with the estimated
            heading, ``Float[Array, "3"]``, m/s and rad/s.
          k: the sample index, an int32 scalar.
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          ``(measured pose, measured velocity, next state)``: two ``Float[Array, "3"]`` and a
          state of :meth:`init`'s shapes.
        """
        measured, measured_velocity = self.measure(pose, velocity, k, context)
        return measured, measured_velocity, state

    def measure(self, pose, velocity, k, context):
        """The measurement at t_k.

        Args:
          pose: the true world pose (X, Y, theta) at t_k, ``Float[Array, "3"]``, m and rad.
          velocity: the world velocity from the wheel speeds (2), turned with the estimated
            heading, ``Float[Array, "3"]``, m/s and rad/s.
          k: the sample index, an int32 scalar (a noise stream is drawn from it).
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          ``(measured pose, measured velocity)``, each ``Float[Array, "3"]``.
        """
        raise NotImplementedError(f"{describe(type(self))} must define measure(pose, velocity, k, context)")


class Estimator(Component):
    """The position feedback: the pose the outer law sees, estimated from the measured pose and
    velocity once per sample, in place of the Kalman filter (21)-(25). It carries a state (the
    filter's covariance), started by :meth:`init` and advanced by :meth:`estimate`."""

    kind: ClassVar[str] = "estimator"

    def init(self, pose, dtype):
        """The state at t = 0, from the start pose.

        Args:
          pose: the start pose (X, Y, theta), ``Float[Array, "3"]``.
          dtype: the loop's float dtype.

        Returns:
          A pytree of arrays of ``dtype`` (the Kalman filter: the diagonal of H, R).
        """
        raise NotImplementedError(f"{describe(type(self))} must define init(pose, dtype)")

    def estimate(self, state, last_estimate, measured, velocity, first, context):
        """``(estimate, next state, gain)`` at t_k.

        Args:
          state: the estimator's state after t_{k-1}.
          last_estimate: the estimate at t_{k-1} (the start pose at k = 0), ``Float[Array, "3"]``.
          measured: the measured pose at t_k, ``Float[Array, "3"]``.
          velocity: the measured world velocity over [t_{k-1}, t_k], ``Float[Array, "3"]``.
          first: a boolean scalar, true at k = 0 (there is no interval before it).
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          ``(estimate, next state, gain)``: the pose fed back, ``Float[Array, "3"]``; the state;
          the gain per axis, ``Float[Array, "3"]``, recorded as ``kalman_gain`` (an estimator
          without one returns ones).
        """
        raise NotImplementedError(f"{describe(type(self))} must define estimate(state, last_estimate, measured, "
                                  f"velocity, first, context)")


class Disturbance(Component):
    """An external torque on the wheels, d(omega, t), added to the uncertainty F of (4):
    M omega' + D omega + F(omega, t) + d(omega, t) = tau. Evaluated at every RK4 stage."""

    kind: ClassVar[str] = "disturbance"

    def torque(self, wheel_speed, t):
        """d(omega, t), evaluated at every RK4 stage.

        Args:
          wheel_speed: omega, ``Float[Array, "4"]``, rad/s.
          t: the time, s.

        Returns:
          d, ``Float[Array, "4"]``, N m.
        """
        raise NotImplementedError(f"{describe(type(self))} must define torque(wheel_speed, t)")


class Actuation(NamedTuple):
    """The actuation of one sample: the controller's command after the twist, wheel-speed and
    torque limits (what an :class:`Actuator` receives), or what the actuator applies to the
    plant (what it returns)."""

    torque: Any
    """tau, ``Float[Array, "4"]``, N m."""
    twist: Any
    """The body twist (v_x, v_y, w_z), ``Float[Array, "3"]``, m/s and rad/s."""
    wheel_speed_d: Any
    """omega_d = J twist (1), ``Float[Array, "4"]``, rad/s."""


class Actuator(Component):
    """The path from the controller's command to the plant: the loop passes the command of t_k
    (after the limits) to :meth:`apply` and the plant receives what it returns, held over the
    sample (docs/model.md §9.1). It may carry a state, started by :meth:`init` (a delay line, a
    motor's lag). Without an actuator (``params.actuator`` None, the paper's loop) the plant
    receives the command itself. The inner law's omega_d' (the backward difference) and e_w
    stay those of the computed omega_d."""

    kind: ClassVar[str] = "actuator"

    def init(self, dtype):
        """The state at t = 0: None (no state) by default.

        Args:
          dtype: the loop's float dtype.

        Returns:
          A pytree of arrays of ``dtype`` (:class:`~fmomr_jax.model.actuator.OneSampleDelay`:
          an :class:`Actuation` of zeros), or None.
        """
        del dtype
        return None

    def apply(self, state, command: Actuation, context):
        """What the plant receives over [t_k, t_{k+1}), and the state after the sample.

        Args:
          state: the state after t_{k-1} (:meth:`init`'s at k = 0).
          command: the :class:`Actuation` the controller computed at t_k, after the limits.
          context: the :class:`~fmomr_jax.model.controllers.LoopContext` (``context.k``,
            ``context.t``, ``context.dt``).

        Returns:
          ``(applied, next state)``: the :class:`Actuation` the plant receives (each field of
          the command's shape and dtype), and a state of :meth:`init`'s shapes.
        """
        raise NotImplementedError(f"{describe(type(self))} must define apply(state, command, context)")


class PlantInputs(NamedTuple):
    """What the loop gives a :class:`Plant` for one sample: the actuation, held over it, and the
    robot's constants (computed once per run, outside the scan). The actuation is the command
    after the limits, or, with an :class:`Actuator`, what the actuator applies."""

    torque: Any
    """tau, ``Float[Array, "4"]``, N m, after the torque limit (and the actuator)."""
    twist: Any
    """The body twist (v_x, v_y, w_z), ``Float[Array, "3"]``, m/s and rad/s, after the twist
    limit (and the actuator)."""
    wheel_speed_d: Any
    """omega_d = J twist (1), ``Float[Array, "4"]``, rad/s, after the wheel-speed limit (and the
    actuator)."""
    t: Any
    """t_k, the start of the sample, s."""
    heading: Any
    """(sin theta, cos theta) of the true heading at t_k (the first RK4 stage's)."""
    robot: Any
    """The robot's ``RobotParams`` (radius, lx, ly, mass, I_z, I_w, damping)."""
    forward_jacobian: Any
    """Jf of (2), ``Float[Array, "3 4"]``: body twist = Jf omega."""
    inertia_inv: Any
    """M^-1 of (3), ``Float[Array, "4 4"]``, 1/(kg m^2)."""
    load: Any
    """The torque F(omega, t) on the wheels, a function: the plant's own forces plus the
    disturbance."""


class Plant(Component):
    """The robot over one sample: in place of the wheel dynamics (4) integrated by RK4.

    :meth:`advance` moves the true pose and wheel speeds from t_k to t_{k+1} under the held
    inputs; :meth:`forces` is the plant's own uncertainty F(omega, t) of (4) (the loop adds the
    disturbance to it and passes the sum as ``inputs.load``; it is recorded as ``uncertainty``).
    """

    kind: ClassVar[str] = "plant"
    holds_twist: ClassVar[bool] = False
    """True for a plant whose body moves with the twist held over the sample (the kinematic
    one): the estimator's velocity over the sample is then the one measured at its end, not the
    trapezoid of both ends."""

    def forces(self, wheel_speed, t):
        """The plant's own uncertainty F(omega, t) of (4): none by default.

        Args:
          wheel_speed: omega, ``Float[Array, "4"]``, rad/s.
          t: the time, s.

        Returns:
          F, ``Float[Array, "4"]``, N m.
        """
        return jnp.zeros_like(wheel_speed)

    def advance(self, pose, wheel_speed, inputs: PlantInputs, context):
        """The true state one sample later, the inputs held over the sample.

        Args:
          pose: the world pose (X, Y, theta) at t_k, ``Float[Array, "3"]``, m and rad.
          wheel_speed: omega at t_k, ``Float[Array, "4"]``, rad/s.
          inputs: the :class:`PlantInputs` of the sample.
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`: ``context.dt`` is the
            sample, ``context.substeps`` the integrator's steps.

        Returns:
          ``(pose, wheel_speed)`` at t_{k+1}, ``Float[Array, "3"]`` and ``Float[Array, "4"]``.
        """
        raise NotImplementedError(f"{describe(type(self))} must define advance(pose, wheel_speed, inputs, context)")


__all__ = ["Actuation", "Actuator", "Compensator", "Component", "Disturbance", "Estimator", "InnerInputs", "InnerLaw",
           "OuterLaw", "Plant", "PlantInputs", "Reference", "Sensor", "check_values", "component", "describe", "param",
           "section_name", "section_schema", "static", "static_fields"]
