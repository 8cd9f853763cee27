"""The paper's sensor: Gaussian noise on the measured pose and world velocity (MODEL.md).

At sample k the two noise vectors are ``normal(fold_in(key(seed), k), (2, 3))``: a stream per
run (a sweep gives each run its own seed) that does not depend on how runs are batched. With
``enabled`` off (the ``[noise] enabled`` key) the measurement is the true pose and velocity.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ..registry import register
from .components import Sensor, component, param, static


@register("sensor", "gaussian")
@component
class GaussianNoise(Sensor):
    """Additive white Gaussian noise, standard deviations per axis, on the measured pose and
    on the measured world velocity."""

    position_std: Any = param(low=0.0, low_open=False, size=3)
    velocity_std: Any = param(low=0.0, low_open=False, size=3)
    seed: Any = param(low=0, high=2**31 - 1, low_open=False, high_open=False, integer=True)
    enabled: bool = static(True, doc="draw the noise (the [noise] enabled key)")

    def measure(self, pose, velocity, k, context):
        dtype = pose.dtype
        if self.enabled:
            noise = jax.random.normal(jax.random.fold_in(jax.random.key(self.seed), k), (2, 3), dtype)
            position_noise = self.position_std * noise[0]
            velocity_noise = self.velocity_std * noise[1]
        else:
            position_noise = velocity_noise = jnp.zeros(3, dtype)
        return pose + position_noise, velocity + velocity_noise

    @classmethod
    def from_section(cls, values: dict):
        return dataclasses.replace(super().from_section(values), enabled=bool(values.get("enabled", True)))
