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

import jax
import jax.numpy as jnp


def log_firing(inputs, centres, widths):
    """log f_k = -sum_j ((x_j - c_kj)/s_kj)^2, ``Float[Array, "K"]``."""
    return -jnp.sum(((inputs[None, :] - centres) / widths) ** 2, axis=-1)


def normalised_firing(inputs, centres, widths):
    """zeta (18): softmax of the log-firing; finite and summing to 1 for any finite input."""
    return jax.nn.softmax(log_firing(inputs, centres, widths))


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
