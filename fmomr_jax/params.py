"""Traced parameters (pytrees) and static settings.

Every leaf of :class:`Params` is an array that may carry a leading batch axis for ``vmap``;
changing a value never recompiles. :class:`Settings` holds the structure (sample time and
count, integrator substeps, discretization, controller kind, ...): it is hashable, and a
change recompiles. Section and field names match the TOML config (``fmomr simulate``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, dataclass_transform

import jax
import jax.numpy as jnp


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
class ControllerParams:
    """Gains (Table 3) of the outer law (11), inner law (20), T1FNN (16)-(19) and baselines."""

    T_x: Any
    T_y: Any
    T_theta: Any
    m_x: Any
    m_y: Any
    m_theta: Any
    sigma_x: Any
    sigma_y: Any
    sigma_theta: Any
    T_w: Any
    m_w: Any
    sigma_w: Any
    k_d: Any
    gamma_r: Any
    fnn_centres: Any  # Float[Array, "K 4"]
    fnn_width: Any  # Float[Array, "K 4"]
    # Baselines of Sec. 5.1 (MODEL.md section 9): FP outer loop and SMC inner loop.
    kp_x: Any
    kp_y: Any
    kp_theta: Any
    smc_gain: Any
    smc_boundary: Any


@_pytree
class FilterParams:
    """Kalman filter (21)-(25): diagonals of Q (velocity noise) and R (position noise)."""

    Q: Any  # Float[Array, "3"]
    R: Any  # Float[Array, "3"]


@_pytree
class NoiseParams:
    """Injected measurement noise (standard deviations) and its seed."""

    position_std: Any  # Float[Array, "3"], on measured (X, Y, theta)
    velocity_std: Any  # Float[Array, "3"], on measured world velocity
    seed: Any  # Int[Array, ""]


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
class ReferenceParams:
    radius: Any
    rate: Any


@_pytree
class Params:
    """Every traced value of one closed loop. The last four are the components a user may
    bring (:mod:`fmomr_jax.components`); ``None`` is the paper's part chosen by the settings."""

    robot: RobotParams
    controller: ControllerParams
    filter: FilterParams
    noise: NoiseParams
    limits: LimitParams
    initial: InitialParams
    reference: ReferenceParams
    outer: Any = None  # an OuterLaw in place of the controller's outer loop
    inner: Any = None  # an InnerLaw in place of the controller's inner loop
    disturbance: Any = None  # a Disturbance added to the uncertainty F of (4)
    predefined_time: Any = None  # a PredefinedTimeFunction for both loops, fields over (x, y, theta, w)


SECTIONS = ("robot", "controller", "filter", "noise", "limits", "initial", "reference")


@dataclass(frozen=True)
class Settings:
    """Static configuration: hashable; a change means a new compiled function.

    Attributes mirror the ``[settings]`` table of the TOML config.
    """

    dt: float = 1e-3
    t_final: float = 10.0
    substeps: int = 1
    discretization: str = "exact"  # 'exact' | 'explicit' (MODEL.md section 8)
    controller: str = "ptc"  # 'ptc' | 'ptc_no_fnn' | 'smc' | 'fpfnnsmc'
    band: float = 0.02
    uncertainty: str | Callable = "paper"  # 'paper' | 'paper_alt' | 'none' | F(omega, t)
    reference: str | Callable = "circle"  # 'circle' | 'line' | 'figure8' | f(t, r, w)
    coupling: bool = False  # the w e_y, -w e_x terms of (8)
    filter: bool = True  # Kalman filter on the position feedback
    noise: bool = False  # inject measurement noise (the [noise] enabled key)
    dtype: str = "float64"
    plant: str = "dynamic"  # 'dynamic' (4) | 'kinematic' (perfect velocity tracking)
    saturation: str = "hard"  # 'hard' clip | 'smooth' L tanh(x/L) (for gradients)
    record: bool = False  # keep the time series (else metrics only)
    divergence_position: float = 1e3  # m of tracking error beyond which a run is diverged
    divergence_wheel_speed: float = 1e6  # rad/s beyond which a run is diverged
    checkpoint_segments: int = 0  # > 0: scan in segments under jax.checkpoint (gradients)

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))

    def replace(self, **changes) -> "Settings":
        return dataclasses.replace(self, **changes)


def replace(params: Params, **sections) -> Params:
    """Return ``params`` with some fields replaced, by dotted path: ``replace(p, **{"controller.T_x": 2.0})``."""
    out = params
    for path, value in sections.items():
        section, _, key = path.partition(".")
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
    section, key = path.split(".")
    return getattr(getattr(params, section), key)


def field_paths() -> list[str]:
    """All traced field paths, ``section.key``."""
    paths = []
    for section in SECTIONS:
        cls = {f.name: f.type for f in dataclasses.fields(Params)}[section]
        cls = globals()[cls] if isinstance(cls, str) else cls
        paths += [f"{section}.{f.name}" for f in dataclasses.fields(cls)]
    return paths


def cast(params: Params, dtype) -> Params:
    """Cast every floating leaf to ``dtype`` (integers, such as the seed, stay)."""

    def _cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(_cast, params)
