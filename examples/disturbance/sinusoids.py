"""Example (c): a user's disturbance model with traced parameters.

A sum of one sinusoid per wheel on top of the paper's uncertainty F of (4):

    d_i(omega, t) = amplitude_i sin(2 pi frequency_i t + phase_i) + drag_i omega_i |omega_i|

Every field is a 4-vector (one per wheel) and traced: a sweep draws them per run, the tuner
could differentiate through them, and a new value never recompiles.
"""

import math
from typing import Any

import jax.numpy as jnp

import fmomr_jax as fm


@fm.component
class WheelSinusoids(fm.Disturbance):
    amplitude: Any = fm.param((50.0, 50.0, 50.0, 50.0), low=0.0, low_open=False, size=4, unit="N m")
    frequency: Any = fm.param((1.0, 1.0, 1.0, 1.0), low=0.0, low_open=False, size=4, unit="Hz")
    phase: Any = fm.param((0.0, 0.0, 0.0, 0.0), size=4, unit="rad")
    drag: Any = fm.param((0.0, 0.0, 0.0, 0.0), low=0.0, low_open=False, size=4, unit="N m s^2")

    def torque(self, wheel_speed, t):
        return (self.amplitude * jnp.sin(2 * math.pi * self.frequency * t + self.phase)
                + self.drag * wheel_speed * jnp.abs(wheel_speed))
