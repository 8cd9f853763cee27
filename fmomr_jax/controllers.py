"""Control laws: the outer position loop (7), (8), (11), the inner wheel-speed loop (12)-(15),
(20), and the baselines of Sec. 5.1 (MODEL.md section 9).

Outer loop (11), body-frame error e = (e_x, e_y, e_th):
    v_x = phi_x(e_x)/T_x + X_d' cos th + Y_d' sin th   [+ w_z e_y with coupling]
    v_y = phi_y(e_y)/T_y + Y_d' cos th - X_d' sin th   [- w_z e_x with coupling]
    w_z = phi_th(e_th)/T_th + th_d'
where phi(e)/T is replaced by the exact-flow rate under the default discretization.

Inner loop (20), e_w = omega_d - omega:
    tau = M (omega_d' + G) + D omega + F_hat(omega) + k_d e_w,   G_i = phi_w(e_w,i)/T_w

Baselines (**Choice**, the paper gives neither laws nor gains):
    FP outer:  v = K_p e + the same feedforward;
    SMC inner: tau = M (omega_d' + lambda_s sat(e_w / boundary)) + D omega + k_d e_w;
    'smc' = FP + SMC, 'fpfnnsmc' = FP + SMC + F_hat from the same network and law (19).
"""

from __future__ import annotations

import jax.numpy as jnp

from .predefined_time import RATES

CONTROLLERS = ("ptc", "ptc_no_fnn", "smc", "fpfnnsmc")


def uses_network(controller: str) -> bool:
    """Whether the controller adds the T1FNN compensation F_hat (and adapts it)."""
    return controller in ("ptc", "fpfnnsmc")


def uses_predefined_time(controller: str) -> bool:
    return controller in ("ptc", "ptc_no_fnn")


def saturate(x, limit, mode: str = "hard"):
    """Clip x to [-limit, limit]; ``limit = inf`` is no limit.

    'smooth' uses limit * tanh(x / limit), whose gradient never vanishes (for tuning; always
    verify tuned gains with the hard limit).
    """
    if mode == "hard":
        return jnp.clip(x, -limit, limit)
    finite = jnp.isfinite(limit)
    safe_limit = jnp.where(finite, limit, jnp.ones_like(limit))
    return jnp.where(finite, safe_limit * jnp.tanh(x / safe_limit), x)


def outer_law(error, feedforward, gains, *, controller, discretization, coupling, dt):
    """Commanded body twist (v_x, v_y, w_z) from the body-frame error and the feedforward.

    ``gains`` = (T, m, sigma, kp), each ``Float[Array, "3"]`` over (x, y, theta).
    """
    T, m, sigma, kp = gains
    if uses_predefined_time(controller):
        # One axis at a time (performance): with (T, m, sigma) per axis, a batched (B, 3) rate
        # reads them at stride 3 and XLA's CPU code for it did not vectorise (13 % of the loop).
        rate = RATES[discretization]
        feedback = jnp.stack([rate(error[i], T[i], m[i], sigma[i], dt) for i in range(3)])
    else:
        feedback = kp * error
    twist = feedback + feedforward
    if coupling:
        w_z = twist[2]
        twist = twist + jnp.stack([w_z * error[1], -w_z * error[0], jnp.zeros_like(w_z)])
    return twist


def inner_law(wheel_error, wheel_speed, wheel_speed_d_dot, network_term, inertia, damping, p, *,
              controller, discretization, dt):
    """Wheel torques tau from (20) (or the SMC baseline), before any torque limit."""
    if uses_predefined_time(controller):
        G = RATES[discretization](wheel_error, p.T_w, p.m_w, p.sigma_w, dt)
    else:
        G = p.smc_gain * jnp.clip(wheel_error / p.smc_boundary, -1.0, 1.0)
    tau = inertia @ (wheel_speed_d_dot + G) + damping * wheel_speed + p.k_d * wheel_error
    if uses_network(controller):
        tau = tau + network_term
    return tau
