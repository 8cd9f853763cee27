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
    limits: LimitParams
    initial: InitialParams
    reference: Any  # a Reference: Circle (37), Line, Figure8, or a user's
    sensor: Any  # a Sensor: GaussianNoise (noise, its seed; off unless [noise] enabled), or a user's
    outer: Any  # an OuterLaw: PaperOuter (11), ProportionalOuter (FP), or a user's
    inner: Any  # an InnerLaw: PaperInner (20), SlidingModeInner (SMC), or a user's
    plant: Any  # a Plant: DynamicPlant (4) with its uncertainty (38), KinematicPlant, or a user's
    compensator: Any = None  # a Compensator (the T1FNN (16)-(19)); None: no compensation
    estimator: Any = None  # an Estimator (the Kalman filter (21)-(25)); None: the measured pose fed back
    disturbance: Any = None  # a Disturbance added to the uncertainty F of (4)
    predefined_time: Any = None  # the PredefinedTimeFunction of the four loops: PaperPredefinedTime (h (10)) or a user's


def _aliases():
    """The config's sections that stand for components' fields: section -> (key -> kind, the
    classes whose fields they are; None: any). ``[controller]`` is the paper's one table of its
    laws' gains (an input alias: each key is one kind's), ``[filter]`` and ``[noise]`` the
    config's names of the Kalman filter's and the noise's sections."""
    from .model.controllers import CONTROLLER_KEYS
    from .model.kalman import KalmanFilter
    from .model.sensor import GaussianNoise

    return {"controller": (CONTROLLER_KEYS, None),
            "filter": ({key: "estimator" for key in KalmanFilter.schema()}, (KalmanFilter,)),
            "noise": ({key: "sensor" for key in GaussianNoise.schema()}, (GaussianNoise,))}


@dataclass(frozen=True)
class Settings:
    """Static configuration: hashable; a change means a new compiled function.

    Attributes mirror the ``[settings]`` table of the TOML config.
    """

    dt: float = 1e-3
    t_final: float = 10.0
    substeps: int = 1
    discretization: str = "exact"  # 'exact' | 'explicit' (docs/model.md)
    # No controller here: the laws are the components Params holds. The config's
    # components.controller chooses which of the paper's it makes (controllers.BUNDLES).
    band: float = 0.02
    # No uncertainty or plant here: the plant is a component of Params (the config's
    # components.plant chooses DynamicPlant (4), with plant.uncertainty its F, or KinematicPlant).
    # The reference is a component of Params (the config's components.reference chooses it); the
    # Python API may still pass a function f(t, radius, rate) here, with the component's radius, rate.
    reference: Callable | None = None
    coupling: bool = False  # the w e_y, -w e_x terms of (8)
    # No filter switch: the estimator is a component of Params (the config's
    # components.estimator chooses the Kalman filter or none).
    dtype: str = "float64"
    saturation: str = "hard"  # 'hard' clip | 'smooth' L tanh(x/L) (for gradients)
    record: bool = False  # keep the time series (else metrics only)
    divergence_position: float = 1e3  # m of tracking error beyond which a run is diverged
    divergence_wheel_speed: float = 1e6  # rad/s beyond which a run is diverged
    checkpoint_segments: int = 0  # > 0: scan in segments under jax.checkpoint (gradients)

    def __post_init__(self):
        if self.reference is not None and not callable(self.reference):
            raise TypeError(f"settings.reference = {self.reference!r}: allowed None or a function f(t, radius, rate); "
                            f"a named reference is a component of the params (load_config(sets=["
                            f"'components.reference={self.reference}']))")

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))

    def replace(self, **changes) -> "Settings":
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
    (``controller.T_x``, the paper's name, is the same field: :func:`resolve_path`)."""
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
    section, key = resolve_path(params, path).split(".")
    return getattr(getattr(params, section), key)


def cast(params: Params, dtype) -> Params:
    """Cast every floating leaf to ``dtype`` (integers, such as the seed, stay)."""

    def _cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(_cast, params)
