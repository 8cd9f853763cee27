"""Type-1 fuzzy neural network (T1FNN), equations (16)-(19).

Rule k (k = 1..K) has a centre c_kj and width s_kj on each input j (inputs: the four
wheel speeds). Membership (17): mu_kj = exp(-((x_j - c_kj)/s_kj)^2); firing f_k = prod_j
mu_kj; normalised firing (18) zeta_k = f_k / sum_l f_l; output F_hat = theta^T zeta with
theta of shape (K, 4). Any (K, 4) rule base works: the paper's five rules share one centre
on every input; a full grid (5^4 = 625 rules) is another centre array.

zeta is computed as a softmax of the log-firing: the plain product underflows to 0/0 once
|omega| is beyond about 170 rad/s in float64 (sooner in float32).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..registry import register
from .components import Compensator, component, param


def log_firing(inputs, centres, widths):
    """The log-firing of each rule, log f_k = -sum_j ((x_j - c_kj)/s_kj)^2 (16)-(17).

    The sum over the inputs is written out (performance): as a reduction over a minor axis of
    four it compiled to a separate library call on CPU, a large share of the loop's time
    (docs/performance.md).

    Args:
      inputs: the network's inputs x, the wheel speeds omega, ``Float[Array, "4"]``, rad/s.
      centres: c, ``Float[Array, "K 4"]``, rad/s (:func:`rule_base`).
      widths: s, ``Float[Array, "K 4"]``, rad/s, positive.

    Returns:
      log f, ``Float[Array, "K"]``.
    """
    return -sum(((inputs[j] - centres[:, j]) / widths[:, j]) ** 2 for j in range(centres.shape[-1]))


def normalised_firing(inputs, centres, widths):
    """zeta (18): the softmax of the log-firing; finite and summing to 1 for any finite input.

    Args:
      inputs: the network's inputs x, the wheel speeds omega, ``Float[Array, "4"]``, rad/s.
      centres: c, ``Float[Array, "K 4"]``, rad/s (:func:`rule_base`).
      widths: s, ``Float[Array, "K 4"]``, rad/s, positive.

    Returns:
      zeta, ``Float[Array, "K"]``.
    """
    log_f = log_firing(inputs, centres, widths)
    rules = log_f.shape[0]
    if rules > 16:
        return jax.nn.softmax(log_f)
    # A few rules (the paper's five): max and sum written out (performance). As reductions over
    # a minor axis of five they compiled, on CPU, to a library call costing 16 % of the loop.
    # The shift by the max changes no value of zeta, so it needs no gradient.
    top = jax.lax.stop_gradient(functools.reduce(jnp.maximum, [log_f[k] for k in range(rules)]))
    firing = jnp.exp(log_f - top)
    return firing / sum(firing[k] for k in range(rules))


def network_output(weights, zeta):
    """The network's output F_hat = theta^T zeta (16).

    Args:
      weights: theta, ``Float[Array, "K 4"]``, N m.
      zeta: the normalised firing, ``Float[Array, "K"]``.

    Returns:
      F_hat, ``Float[Array, "4"]``, N m per wheel.
    """
    return zeta @ weights


def adapt(weights, zeta, wheel_error, gamma_r, dt):
    """One sample of the adaptation law (19): theta' = (1/Gamma_r) zeta e_w^T.

    Follows from the Lyapunov function (32); integrated once per sample (forward Euler).

    Args:
      weights: theta, ``Float[Array, "K 4"]``, N m.
      zeta: the normalised firing at this sample, ``Float[Array, "K"]``.
      wheel_error: e_w = omega_d - omega, ``Float[Array, "4"]``, rad/s.
      gamma_r: Gamma_r > 0 (``compensator.gamma_r``, Table 3: 0.01).
      dt: the sample time Ts, s.

    Returns:
      theta one sample later, ``Float[Array, "K 4"]``.
    """
    return weights + (dt / gamma_r) * zeta[:, None] * wheel_error[None, :]


def grid_centres(levels, n_inputs: int = 4):
    """Centres of a full grid rule base: every combination of ``levels`` on each input.

    Args:
      levels: the centres on one input, ``Float[Array, "L"]``, rad/s.
      n_inputs: the inputs (4 wheel speeds).

    Returns:
      ``Float[Array, "L^n_inputs n_inputs"]``: 625 rules of 4 for the paper's five levels.
    """
    levels = jnp.asarray(levels)
    mesh = jnp.meshgrid(*([levels] * n_inputs), indexing="ij")
    return jnp.stack([g.reshape(-1) for g in mesh], axis=-1)


def rule_base(centres, widths):
    """The (K, 4) centres and widths of a config's ``fnn_centres`` and ``fnn_width``: K
    centres are the same on every input (the paper's rule base), K rows of 4 are used as they
    are; one width, K widths or K rows of 4 are broadcast to the centres' shape.

    Args:
      centres: K numbers, or K rows of 4, rad/s.
      widths: one number, K numbers, or K rows of 4, rad/s.

    Returns:
      (centres, widths), NumPy arrays of shape (K, 4).
    """
    c = np.atleast_1d(np.asarray(centres, float))  # a scalar is one rule
    if c.ndim == 1:
        c = np.repeat(c[:, None], 4, axis=1)
    w = np.asarray(widths, float)
    w = np.broadcast_to(w[:, None] if w.ndim == 1 else w, c.shape).copy()
    return c, w


@register("compensator", "t1fnn")
@component
class T1FNN(Compensator):
    """The paper's compensator: F_hat = theta^T zeta (16)-(18), adapted by (19) once per sample
    (docs/model.md §7). Its state is the weights theta, ``Float[Array, "K 4"]`` in N m, zero at
    t = 0. ``components.controller = "ptc"`` or ``"fpfnnsmc"`` includes it; the config's
    ``[compensator]`` section holds its fields."""

    gamma_r: Any = param(low=0.0, doc="adaptation gain Gamma_r of (19)")
    fnn_centres: Any = param(rules=True, doc="K centres (same on every input) or K rows of 4")
    fnn_width: Any = param(rules=True, low=0.0, doc="a width, K widths or K rows of 4")

    def init(self, dtype):
        return jnp.zeros(jnp.shape(self.fnn_centres), dtype)

    def compensate(self, state, wheel_speed, wheel_error, context):
        zeta = normalised_firing(wheel_speed, self.fnn_centres, self.fnn_width)
        return network_output(state, zeta), adapt(state, zeta, wheel_error, self.gamma_r, context.dt)

    @classmethod
    def from_section(cls, values: dict):
        centres, widths = rule_base(values["fnn_centres"], values["fnn_width"])
        return cls(gamma_r=jnp.asarray(float(values["gamma_r"])), fnn_centres=jnp.asarray(centres),
                   fnn_width=jnp.asarray(widths))
