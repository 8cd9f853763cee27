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

import jax
import jax.numpy as jnp


def log_firing(inputs, centres, widths):
    """log f_k = -sum_j ((x_j - c_kj)/s_kj)^2, ``Float[Array, "K"]``.

    The sum over the inputs is written out (performance): as a reduction over a minor axis of
    four it compiled to a separate library call that took 14 % of the loop's time on CPU.
    """
    return -sum(((inputs[j] - centres[:, j]) / widths[:, j]) ** 2 for j in range(centres.shape[-1]))


def normalised_firing(inputs, centres, widths):
    """zeta (18): softmax of the log-firing; finite and summing to 1 for any finite input."""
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
    """F_hat = theta^T zeta, ``Float[Array, "4"]`` from weights ``Float[Array, "K 4"]``."""
    return zeta @ weights


def adapt(weights, zeta, wheel_error, gamma_r, dt):
    """One sample of the adaptation law (19): theta' = (1/Gamma_r) zeta e_w^T.

    Follows from the Lyapunov function (32); integrated once per sample (forward Euler).
    """
    return weights + (dt / gamma_r) * zeta[:, None] * wheel_error[None, :]


def grid_centres(levels, n_inputs: int = 4):
    """Centres of a full grid rule base: every combination of ``levels`` on each input."""
    levels = jnp.asarray(levels)
    mesh = jnp.meshgrid(*([levels] * n_inputs), indexing="ij")
    return jnp.stack([g.reshape(-1) for g in mesh], axis=-1)
