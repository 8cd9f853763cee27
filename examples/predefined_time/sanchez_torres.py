"""A user's predefined-time function, written outside the package: the exponential class of
Sanchez-Torres et al., "A class of predefined-time stable dynamical systems" (IMA J. Math.
Control Inf. 35, 2018),

    g(r) = 1 - exp(-r^p),   0 < p < 1,        g^-1(y) = (-ln(1 - y))^(1/p),

in both of the paper's loops, in place of its h (10). The law it induces (docs/components.md,
"A predefined-time function: the contract") is

    e' = -(1/T) sign(e) / g'(|e|) = -(1/(p T)) exp(|e|^p) |e|^(1-p) sign(e),

Sanchez-Torres et al.'s own form: g(|e(t)|) falls at rate 1/T, so e reaches 0 at
t* = T g(|e0|) < T from every e0.

The paper's h is this class rescaled: h(r; m, sigma) = g((r^(2m) / (2 sigma^2))^(1/p)) with
p = 2m, so at sigma = 1/sqrt(2) the two are the same function (tests/test_examples.py runs
both loops and compares them).

Named in a config as ``components.predefined_time = "sanchez_torres:SanchezTorres"``, found
next to the config file. Its one field is ``predefined_time.p``, a value per loop over
(x, y, theta, w), valid for ``--set``, ``[sweep.vary]`` and ``[tune] fields``.
"""

from typing import Any

import jax.numpy as jnp

import fmomr_jax as fm


@fm.component
class SanchezTorres(fm.PredefinedTimeFunction):
    p: Any = fm.param(0.5, low=0.0, high=1.0, doc="exponent p of Sanchez-Torres et al. 2018")

    def g(self, r):
        # r = 0 gives 0 ** p = 0 and g = 0; the loop's exact step never differentiates there.
        return -jnp.expm1(-(r**self.p))

    def g_inverse(self, y):
        # Closed form: faster than the numeric inverse the base class falls back to.
        return (-jnp.log1p(-y)) ** (1.0 / self.p)
