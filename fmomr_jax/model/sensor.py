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

:class:`DelayedGaussianNoise` (``"delayed_gaussian"``) is the same noise on a measurement
``latency`` samples old (docs/model.md §9.1): it keeps the last samples' true pose and velocity
in a ring buffer, its state in the loop's carry.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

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

    config_section: ClassVar[str] = "noise"  # the config's [noise]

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


MAX_LATENCY = 32
"""The longest latency, in samples, of the default ring buffer (``DelayedGaussianNoise.max_latency``):
32 ms at the paper's Ts = 1 ms, beyond the latency of a motion-capture or camera pipeline
(a few to some 30 ms), for a buffer of 33 x 6 numbers per run in the loop's carry. A longer
latency takes a longer buffer, from Python: ``DelayedGaussianNoise(..., max_latency=n)``."""


@register("sensor", "delayed_gaussian")
@component
class DelayedGaussianNoise(GaussianNoise):
    """The paper's Gaussian noise on a measurement ``latency`` samples old (docs/model.md §9.1;
    ``components.sensor = "delayed_gaussian"``, the ``[noise]`` section with ``latency``).

    At sample k it reports the true pose and velocity of sample k - L (L = ``latency``) with the
    noise drawn at k (the stream of :class:`GaussianNoise`, the same seed the same draw at k);
    for k < L, before any sample that old, the start pose and zero velocity. L = 0 is
    :class:`GaussianNoise`, bit for bit. L is traced: a sweep varies it and a new value never
    recompiles; the buffer's length ``max_latency + 1`` is static.
    """

    latency: Any = param(0, low=0, high=MAX_LATENCY, low_open=False, high_open=False, integer=True, unit="samples",
                         doc="the measurement's age L, in samples")
    max_latency: int = static(MAX_LATENCY, doc="the longest latency the ring buffer holds, in samples")

    def value_schema(self):
        """Its fields, the latency's range this buffer's: 0 <= latency <= ``max_latency`` (the
        config's is the default buffer's). A traced latency is clipped in :meth:`observe`."""
        fields = super().value_schema()
        return {**fields, "latency": dataclasses.replace(fields["latency"], high=self.max_latency)}

    def init(self, pose, dtype):
        """The ring buffer at t = 0: every slot the start pose and zero velocity.

        Args:
          pose: the start pose (X, Y, theta), ``Float[Array, "3"]``.
          dtype: the loop's float dtype.

        Returns:
          The buffer, ``Float[Array, "max_latency+1 6"]``: row j holds the true pose and
          velocity of the last sample k with k mod (max_latency + 1) = j.
        """
        row = jnp.concatenate([jnp.asarray(pose, dtype), jnp.zeros(3, dtype)])
        return jnp.tile(row, (self.max_latency + 1, 1))

    def observe(self, state, pose, velocity, k, context):
        """The noisy measurement of sample k - L, and the buffer with sample k written in.

        Args:
          state: the ring buffer after t_{k-1}.
          pose: the true world pose at t_k, ``Float[Array, "3"]``.
          velocity: the world velocity at t_k, ``Float[Array, "3"]``.
          k: the sample index, an int32 scalar (the noise is drawn at k).
          context: the :class:`~fmomr_jax.model.controllers.LoopContext`.

        Returns:
          ``(measured pose, measured velocity, next buffer)``.
        """
        slots = self.max_latency + 1
        latency = jnp.clip(self.latency, 0, self.max_latency)
        buffer = state.at[jnp.mod(k, slots)].set(jnp.concatenate([pose, velocity]))
        # For k < L the slot (k - L) mod slots has not been written since t = 0 (L < slots): it
        # still holds the start pose and zero velocity.
        past = buffer[jnp.mod(k - latency, slots)]
        measured, measured_velocity = self.measure(past[:3], past[3:], k, context)
        return measured, measured_velocity, buffer


__all__ = ["DelayedGaussianNoise", "GaussianNoise", "MAX_LATENCY"]
