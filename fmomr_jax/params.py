"""Traced parameters (pytrees) and static settings.

Every leaf of :class:`Params` is an array that may carry a leading batch axis for ``vmap``;
changing a value never recompiles. :class:`Settings` holds the structure (sample time and
count, integrator substeps, discretization, plant, ...): it is hashable, and a
change recompiles. Section and field names match the TOML config (``fmomr simulate``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, dataclass_transform

import jax
import jax.numpy as jnp

from .registry import KINDS


@dataclass_transform(frozen_default=True)
def _pytree(cls):
    cls = dataclass(frozen=True)(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=[])


@_pytree
class RobotParams:
    """Robot constants (Table 2). Lengths in m, mass in kg, inertias in kg m^2."""

    lx: Any
    ly: Any
    mass: Any
    radius: Any
    I_z: Any  # yaw inertia, inside Y of (3)
    I_w: Any  # wheel inertia, on the diagonal of (3)
    damping: Any  # D of (4), diagonal, Float[Array, "4"]


@_pytree
class LimitParams:
    """Saturation limits; ``inf`` means none (the default)."""

    twist: Any  # Float[Array, "3"], |v_x|, |v_y|, |w_z|
    wheel_speed: Any  # Float[Array, "4"], |omega_d|
    torque: Any  # Float[Array, "4"], |tau|


@_pytree
class InitialParams:
    pose: Any  # Float[Array, "3"]
    wheel_speed: Any  # Float[Array, "4"]


@_pytree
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


@dataclass(frozen=True)
class Settings:
    """Static configuration: hashable; a change means a new compiled function.

    Attributes mirror the ``[settings]`` table of the TOML config.
    """

    dt: float = 1e-3
    """The sample time Ts, s."""
    t_final: float = 10.0
    """The horizon, s: ``n_steps = round(t_final / dt)`` samples."""
    substeps: int = 1
    """RK4 steps per sample of the plant."""
    discretization: str = "exact"
    """``"exact"`` (the exact-flow rate, docs/model.md §4) or ``"explicit"`` (the literal law)."""
    # No controller here: the laws are the components Params holds. The config's
    # components.controller chooses which of the paper's it makes (controllers.BUNDLES).
    band: float = 0.02
    """The absolute settling band b, in the error's unit (m or rad) (docs/model.md §11)."""
    # No uncertainty or plant here: the plant is a component of Params (the config's
    # components.plant chooses DynamicPlant (4), with plant.uncertainty its F, or KinematicPlant).
    # The reference is a component of Params (the config's components.reference chooses it); the
    # Python API may still pass a function f(t, radius, rate) here, with the component's radius, rate.
    reference: Callable | None = None
    """None (the reference component of the params), or a function ``f(t, radius, rate)``
    returning ``(pose_d, pose_d_dot)`` (Python API only)."""
    coupling: bool = False
    """Add the coupling terms w e_y, -w e_x of (8) (docs/model.md §5)."""
    # No filter switch: the estimator is a component of Params (the config's
    # components.estimator chooses the Kalman filter or none).
    dtype: str = "float64"
    """``"float64"`` or ``"float32"``: the dtype of the loop's arrays."""
    saturation: str = "hard"
    """``"hard"`` (clip to the limits) or ``"smooth"`` (L tanh(x/L), for gradients)."""
    record: bool = False
    """Keep the time series (``SimulationResult.series``); else the metrics only."""
    divergence_position: float = 1e3
    """The tracking error, m, beyond which a run is diverged (docs/model.md §12)."""
    divergence_wheel_speed: float = 1e6
    """The wheel speed, rad/s, beyond which a run is diverged."""
    checkpoint_segments: int = 0
    """> 0: the scan in that many segments under ``jax.checkpoint`` (gradients with bounded
    memory); it must divide the number of samples."""

    def __post_init__(self):
        if self.reference is not None and not callable(self.reference):
            raise TypeError(f"settings.reference = {self.reference!r}: allowed None or a function f(t, radius, rate); "
                            f"a named reference is a component of the params (load_config(sets=["
                            f"'components.reference={self.reference}']))")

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
        """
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
            # Keep the leaf's dtype (a weakly typed Python float would change the signature).
            old = getattr(sub, key)
            sub = dataclasses.replace(sub, **{key: jnp.asarray(value, dtype=jnp.asarray(old).dtype)})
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
