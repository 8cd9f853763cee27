"""The paper's sensor: Gaussian noise on the measured pose and world velocity (docs/model.md §8.1).

At sample k the two noise vectors are ``normal(fold_in(key(seed), k), (2, 3))``: a stream per
run (a sweep gives each run its own seed) that does not depend on how runs are batched. With
``enabled`` off (the ``[noise] enabled`` key) the measurement is the true pose and velocity.

In a batch whose runs share the seed (the explorer's starts, :func:`~fmomr_jax.simulate_initial_conditions`),
the draw is materialised (:func:`~fmomr_jax.engine.fastmath.materialise`, chosen by
:meth:`GaussianNoise.for_batch`): left to itself, XLA copies the PRNG's hash rounds and the
inverse error function into every fusion that reads the noise and computes them there once per
run, although every run has the same draw; materialised, the explorer's batch runs markedly
faster (docs/performance.md). Where each run has its own seed (a sweep) the draw is per run
anyway, and materialising it was slower, so it is left as it is.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ..engine.fastmath import materialise
from ..registry import register
from .components import Sensor, component, param, static


@register("sensor", "gaussian")
@component
class GaussianNoise(Sensor):
    """Additive white Gaussian noise, standard deviations per axis, on the measured pose and
    on the measured world velocity (docs/model.md §8.1; ``components.sensor = "gaussian"``, the
    config's ``[noise]`` section)."""

    position_std: Any = param(low=0.0, low_open=False, size=3)
    velocity_std: Any = param(low=0.0, low_open=False, size=3)
    seed: Any = param(low=0, high=2**31 - 1, low_open=False, high_open=False, integer=True)
    enabled: bool = static(True, doc="draw the noise (the [noise] enabled key)")
    shared_draw: bool = static(False, doc="every run of the batch has this seed: draw once (for_batch)")

    def measure(self, pose, velocity, k, context):
        dtype = pose.dtype
        if self.enabled:
            noise = jax.random.normal(jax.random.fold_in(jax.random.key(self.seed), k), (2, 3), dtype)
            if self.shared_draw:
                noise = materialise(noise, k)  # computed once, not once per consumer and run
            position_noise = self.position_std * noise[0]
            velocity_noise = self.velocity_std * noise[1]
        else:
            position_noise = velocity_noise = jnp.zeros(3, dtype)
        return pose + position_noise, velocity + velocity_noise

    def for_batch(self, varying):
        """A shared seed is drawn once per sample for the whole batch (the module's docstring)."""
        return dataclasses.replace(self, shared_draw="seed" not in varying)

    @classmethod
    def from_section(cls, values: dict):
        return dataclasses.replace(super().from_section(values), enabled=bool(values.get("enabled", True)))
