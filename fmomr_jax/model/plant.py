"""The plant: how the robot moves over one sample under the held inputs (a component).

- :class:`DynamicPlant` (``components.plant = "dynamic"``): the wheel dynamics (4),
  M omega' + D omega + F(omega, t) = tau, with the pose from the forward kinematics (2),
  integrated over the sample by classical RK4 (``settings.substeps`` equal steps, the torque
  held). F is the uncertainty (38) in the reading ``plant.uncertainty`` chooses
  (:mod:`fmomr_jax.model.dynamics`), plus the disturbance component when there is one.
- :class:`KinematicPlant` (``"kinematic"``): perfect velocity tracking, the body moves with the
  commanded twist held over the sample, and the wheels follow omega_d at once. F plays no part.

A user's plant (a wheel-slip model, a plant whose mass differs from the controller's model)
derives from :class:`~fmomr_jax.model.components.Plant` and is named in ``[components]``:
``plant = "mylab.plants:SlipPlant"``, with its traced fields in ``[plant]``. :func:`rk4` is
public for it to use.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ..engine.fastmath import matvec, sincos_at
from ..registry import register
from .components import Disturbance, Plant, PlantInputs, component, param, static
from .dynamics import resolve_uncertainty, wheel_acceleration
from .kinematics import rotate_to_world


def rk4(f, y, t, h, substeps, first=None):
    """Classical RK4 for y' = f(y, t) over [t, t + h] in ``substeps`` equal steps (the input
    held); ``y`` any pytree of arrays. Fourth order: tests/test_kinematics_dynamics.py.

    ``first``: f(y, t), when the caller has it already (the first stage of the first substep).
    """
    dh = h / substeps
    for i in range(substeps):
        ti = t + i * dh
        k1 = first if i == 0 and first is not None else f(y, ti)
        k2 = f(jax.tree_util.tree_map(lambda a, b: a + 0.5 * dh * b, y, k1), ti + 0.5 * dh)
        k3 = f(jax.tree_util.tree_map(lambda a, b: a + 0.5 * dh * b, y, k2), ti + 0.5 * dh)
        k4 = f(jax.tree_util.tree_map(lambda a, b: a + dh * b, y, k3), ti + dh)
        y = jax.tree_util.tree_map(
            lambda a, b1, b2, b3, b4: a + (dh / 6.0) * (b1 + 2 * b2 + 2 * b3 + b4), y, k1, k2, k3, k4
        )
    return y


@register("plant", "dynamic")
@component
class DynamicPlant(Plant):
    """The wheel dynamics (4) under the held torque, RK4 over the sample (the paper's plant,
    ``components.plant = "dynamic"``; docs/model.md §1.3, §9)."""

    uncertainty: Any = static("paper", doc="F(omega, t) of (38): 'paper', 'paper_alt', 'none' (the "
                                           "plant.uncertainty key), or a jittable function")

    def forces(self, wheel_speed, t):
        return resolve_uncertainty(self.uncertainty)(wheel_speed, t)

    def advance(self, pose, wheel_speed, inputs: PlantInputs, context):
        def f(y, t, heading=None):
            pose_, omega_ = y
            # The heading's sine and cosine at t_k come with the inputs (the recorded error's).
            heading = sincos_at(pose_[2], context.k) if heading is None else heading
            return (
                rotate_to_world(*heading, matvec(inputs.forward_jacobian, omega_)),
                wheel_acceleration(omega_, inputs.torque, t, inputs.inertia_inv, inputs.robot.damping, inputs.load),
            )

        y0 = (pose, wheel_speed)
        return rk4(f, y0, inputs.t, context.dt, context.substeps, first=f(y0, inputs.t, inputs.heading))

    @classmethod
    def from_section(cls, values: dict):
        """Its traced fields (a subclass's) from its section, and ``uncertainty`` from the
        config's ``plant.uncertainty``.

        Args:
          values: the validated ``[plant]`` section, ``{name: value}`` (``uncertainty``
            defaults to ``"paper"``).

        Returns:
          The plant.
        """
        uncertainty = values.get("uncertainty", "paper")
        resolve_uncertainty(uncertainty)  # a name it knows, or a function
        return dataclasses.replace(super().from_section(values), uncertainty=uncertainty)


@register("plant", "kinematic")
@component
class KinematicPlant(Plant):
    """Perfect velocity tracking: the pose moves with the commanded twist (RK4 over the sample,
    for the turning heading), and the wheel speeds are omega_d at the end of the sample
    (``components.plant = "kinematic"``: it checks the outer loop against t_b)."""

    holds_twist = True

    def advance(self, pose, wheel_speed, inputs: PlantInputs, context):
        def f(y, t, heading=None):
            heading = sincos_at(y[0][2], context.k) if heading is None else heading
            return (rotate_to_world(*heading, inputs.twist), jnp.zeros_like(y[1]))

        y0 = (pose, wheel_speed)
        pose, _ = rk4(f, y0, inputs.t, context.dt, context.substeps, first=f(y0, inputs.t, inputs.heading))
        wheel_speed = inputs.wheel_speed_d
        return pose, wheel_speed



PLANT_CLASSES = {"dynamic": DynamicPlant, "kinematic": KinematicPlant}
"""The paper's plants, by the name ``components.plant`` gives."""

__all__ = ["PLANT_CLASSES", "DynamicPlant", "KinematicPlant", "rk4"]


@register("disturbance", "wheel_sinusoid")
@component
class WheelSinusoid(Disturbance):
    """A sinusoidal torque on each wheel, d_i(t) = amplitude_i sin(2 pi frequency_i t + phase_i)
    (``components.disturbance = "wheel_sinusoid"``): a periodic load the controller does not
    model, added to the uncertainty F of (4). Every field is a 4-vector, one entry per wheel,
    and traced (a sweep may draw it; a new value never recompiles). The defaults are a 2e3 N m,
    2 Hz load with the wheels a quarter period apart."""

    amplitude: Any = param((2e3, 2e3, 2e3, 2e3), low=0.0, low_open=False, size=4, unit="N m",
                           doc="the peak torque per wheel")
    frequency: Any = param((2.0, 2.0, 2.0, 2.0), low=0.0, low_open=False, size=4, unit="Hz")
    phase: Any = param((0.0, 1.5707963267948966, 3.141592653589793, 4.71238898038469), size=4, unit="rad")

    def torque(self, wheel_speed, t):
        """d(t) = amplitude sin(2 pi frequency t + phase), ``Float[Array, "4"]``, N m.

        Args:
          wheel_speed: omega, ``Float[Array, "4"]``, rad/s (unused: the load depends on time only).
          t: the time, s.

        Returns:
          d, ``Float[Array, "4"]``, N m.
        """
        del wheel_speed
        return self.amplitude * jnp.sin(2.0 * jnp.pi * self.frequency * t + self.phase)
