"""A user's outer law, written outside the package: the predefined-time law of the class in
Sanchez-Torres et al. (2018) / Jimenez-Rodriguez et al. (2020), per axis,

    e' = -(pi / (alpha T)) (|e|^(1 - alpha/2) + |e|^(1 + alpha/2)) sign(e),   0 < alpha < 2,

whose error reaches 0 at t* = T g(|e0|) < T from any e0, with g(r) = (2/pi) arctan(r^(alpha/2))
(d/dt g(|e|) is exactly -1/T). Under ``settings.discretization = "exact"`` (the default) the
law is sampled exactly with the package's :func:`~fmomr_jax.model.predefined_time.exact_rate_from`
and this g and its inverse; under ``"explicit"`` it is held over each sample as written, and
chatters about e = 0 with amplitude about (Ts/T)^(2/alpha).

Named in a config as ``components.outer = "bounded_arctan:BoundedArctanLaw"``, found next to
the config file; its fields are ``outer.T_x`` ... ``outer.alpha_theta``, valid for ``--set``,
``[sweep.vary]`` and ``[tune] fields``.
"""

import math
from typing import Any

import jax.numpy as jnp

import fmomr_jax as fm
from fmomr_jax.model.predefined_time import exact_rate_from


@fm.component
class BoundedArctanLaw(fm.OuterLaw):
    T_x: Any = fm.param(1.0, low=0.0, unit="s", doc="settling bound of x", above_dt=True)
    T_y: Any = fm.param(0.5, low=0.0, unit="s", doc="settling bound of y", above_dt=True)
    T_theta: Any = fm.param(1.0, low=0.0, unit="s", doc="settling bound of theta", above_dt=True)
    alpha_x: Any = fm.param(1.0, low=0.0, high=2.0)
    alpha_y: Any = fm.param(1.0, low=0.0, high=2.0)
    alpha_theta: Any = fm.param(1.0, low=0.0, high=2.0)

    def alphas(self):
        return jnp.stack([self.alpha_x, self.alpha_y, self.alpha_theta])

    def twist(self, error, feedforward, context):
        T, alpha = self.settling_bound(), self.alphas()
        if context.discretization == "exact":
            rate = jnp.stack([
                exact_rate_from(lambda r, a=alpha[i]: (2 / math.pi) * jnp.arctan(r ** (a / 2)),
                                lambda y, a=alpha[i]: jnp.tan((math.pi / 2) * y) ** (2 / a),
                                error[i], T[i], context.dt)
                for i in range(3)])
            return rate + feedforward
        r = jnp.abs(error)
        safe = jnp.where(r > 0, r, 1.0)  # r^(1 - alpha/2) has an infinite slope at 0: keep NaN out of gradients
        rate = (math.pi / (alpha * T)) * (safe ** (1 - alpha / 2) + safe ** (1 + alpha / 2))
        return jnp.where(r > 0, jnp.sign(error) * rate, 0.0) + feedforward

    def band_entry_time(self, e0, band, context):
        """The nominal t_b = T (g(|e0|) - g(band)), 0 inside the band."""
        T, alpha = self.settling_bound(), self.alphas()
        g = lambda r: (2 / math.pi) * jnp.arctan(r ** (alpha / 2))  # noqa: E731
        return T * jnp.maximum(g(jnp.abs(e0)) - g(band), 0.0)
