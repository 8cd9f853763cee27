"""The shipped actuator: a one-sample computation delay (docs/model.md §9.1).

The paper's loop applies the command computed from the measurement at t_k over the same
sample [t_k, t_{k+1}). A controller that needs the sample time to compute cannot: its command
is ready at t_{k+1} and acts from then on. :class:`OneSampleDelay` models that delay: the
command of t_k (after the limits) is applied over [t_{k+1}, t_{k+2}), and over the first sample
[t_0, t_1), before any command is ready, the applied actuation is zero.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..registry import register
from .components import Actuation, Actuator, component


@register("actuator", "one_sample_delay")
@component
class OneSampleDelay(Actuator):
    """The command computed at t_k applied over [t_{k+1}, t_{k+2}) (``components.actuator =
    "one_sample_delay"``; docs/model.md §9.1). Its state is the command waiting to be applied,
    zero at t = 0: the plant receives no torque (and a zero twist and omega_d) over the first
    sample. It has no parameters."""

    def init(self, dtype):
        """The state at t = 0: the zero actuation, applied over [t_0, t_1).

        Args:
          dtype: the loop's float dtype.

        Returns:
          An :class:`~fmomr_jax.model.components.Actuation` of zeros of ``dtype``.
        """
        return Actuation(jnp.zeros(4, dtype), jnp.zeros(3, dtype), jnp.zeros(4, dtype))

    def apply(self, state, command, context):
        """The command of the last sample, and this sample's, held for the next.

        Args:
          state: the command computed at t_{k-1} (zeros at k = 0).
          command: the command computed at t_k.
          context: the :class:`~fmomr_jax.model.controllers.LoopContext` (unused).

        Returns:
          ``(state, command)``: the applied actuation and the next state.
        """
        del context
        return Actuation(*state), Actuation(*command)


__all__ = ["OneSampleDelay"]
