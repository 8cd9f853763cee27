"""A user's plant: the paper's wheel dynamics (4) with motors that deliver less torque than the
controller commands, one efficiency per wheel.

    M omega' + D omega + F(omega, t) = eta * tau,   0 < eta_i <= 1

The controller's model (the inner law's M and D, the network) is unchanged, so this is a model
mismatch between the controller and the plant. ``efficiency`` is traced: a sweep draws it per
run, the tuner or the falsifier could differentiate through it, and a new value never
recompiles. At eta = 1 the loop is the paper's, bitwise (tests/test_examples.py).
"""

from typing import Any

import fmomr_jax as fm


@fm.component
class WeakActuators(fm.DynamicPlant):
    efficiency: Any = fm.param((1.0, 1.0, 1.0, 1.0), low=0.0, high=1.0, high_open=False, size=4,
                               doc="share of the commanded torque each wheel's motor delivers")

    def advance(self, pose, wheel_speed, inputs, context):
        delivered = inputs._replace(torque=self.efficiency * inputs.torque)
        return super().advance(pose, wheel_speed, delivered, context)
