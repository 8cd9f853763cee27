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

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..registry import register
from .components import InnerLaw, OuterLaw, component, param
from .fuzzy import T1FNN
from .predefined_time import RATES, band_entry_time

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


def axis_function(function, i: int):
    """Axis ``i``'s predefined-time function: its parameters are vectors over (x, y, theta, w)."""
    return jax.tree_util.tree_map(lambda a: a[i], function)


def band_entry_times(function, e0, band, T):
    """t_b = T (g(|e0|) - g(band)) per axis (x, y, theta) of a predefined-time function."""
    return jnp.stack([axis_function(function, i).band_entry_time(e0[i], band, T[i]) for i in range(3)])


def predefined_time_rate(function, e, T, m, sigma, *, discretization, dt):
    """phi(e)/T (or its exact-flow form) of ``function``; ``None`` is the paper's h with (m, sigma)."""
    if function is None:
        return RATES[discretization](e, T, m, sigma, dt)
    if discretization == "exact":
        return function.exact_rate(e, T, dt)
    return function.explicit_rate(e, T, dt)


def add_coupling(twist, error):
    """The w_z e_y, -w_z e_x terms of (8): the body frame turns under the error."""
    w_z = twist[2]
    return twist + jnp.stack([w_z * error[1], -w_z * error[0], jnp.zeros_like(w_z)])


def outer_law(error, feedforward, gains, *, controller, discretization, coupling, dt, function=None):
    """Commanded body twist (v_x, v_y, w_z) from the body-frame error and the feedforward.

    ``gains`` = (T, m, sigma, kp), each ``Float[Array, "3"]`` over (x, y, theta); ``function``:
    the predefined-time function g (parameters over x, y, theta, w), ``None`` for the paper's h.
    """
    T, m, sigma, kp = gains
    if uses_predefined_time(controller):
        # One axis at a time (performance): with (T, m, sigma) per axis, a batched (B, 3) rate
        # reads them at stride 3 and XLA's CPU code for it did not vectorise (13 % of the loop).
        feedback = jnp.stack([
            predefined_time_rate(None if function is None else axis_function(function, i), error[i], T[i], m[i],
                                 sigma[i], discretization=discretization, dt=dt)
            for i in range(3)])
    else:
        feedback = kp * error
    twist = feedback + feedforward
    if coupling:
        twist = add_coupling(twist, error)
    return twist


def inner_law(wheel_error, wheel_speed, wheel_speed_d_dot, network_term, inertia, damping, p, *,
              controller, discretization, dt, function=None):
    """Wheel torques tau from (20) (or the SMC baseline), before any torque limit."""
    if uses_predefined_time(controller):
        G = predefined_time_rate(None if function is None else axis_function(function, 3), wheel_error, p.T_w,
                                 p.m_w, p.sigma_w, discretization=discretization, dt=dt)
    else:
        G = p.smc_gain * jnp.clip(wheel_error / p.smc_boundary, -1.0, 1.0)
    tau = inertia @ (wheel_speed_d_dot + G) + damping * wheel_speed + p.k_d * wheel_error
    if uses_network(controller):
        tau = tau + network_term
    return tau


# ---------------------------------------------------------------------------------------------
# The paper's laws as components (what a user's law replaces, written the same way)
# ---------------------------------------------------------------------------------------------


class LoopContext(NamedTuple):
    """What a component may need from the loop beyond its inputs: all static but ``function``
    and ``k``."""

    dt: float  # the sample time Ts
    discretization: str  # settings.discretization: 'exact' | 'explicit'
    function: Any  # the predefined-time function of [components], None for the paper's h
    substeps: int = 1  # settings.substeps: the plant's integrator steps per sample
    k: Any = None  # the sample index, an int32 scalar (None outside the loop's step)


@register("outer", "paper")
@component
class PaperOuter(OuterLaw):
    """The paper's position law (11) with the predefined-time function of the loop: the same
    computation as ``settings.controller = "ptc"``'s outer loop, gains in its own fields."""

    T_x: Any = param(low=0.0, unit="s", doc="predefined time of x", above_dt=True)
    T_y: Any = param(low=0.0, unit="s", doc="predefined time of y", above_dt=True)
    T_theta: Any = param(low=0.0, unit="s", doc="predefined time of theta", above_dt=True)
    m_x: Any = param(low=0.0, high=0.5)
    m_y: Any = param(low=0.0, high=0.5)
    m_theta: Any = param(low=0.0, high=0.5)
    sigma_x: Any = param(low=0.0)
    sigma_y: Any = param(low=0.0)
    sigma_theta: Any = param(low=0.0)

    def twist(self, error, feedforward, context):
        gains = (jnp.stack([self.T_x, self.T_y, self.T_theta]), jnp.stack([self.m_x, self.m_y, self.m_theta]),
                 jnp.stack([self.sigma_x, self.sigma_y, self.sigma_theta]), None)
        return outer_law(error, feedforward, gains, controller="ptc", discretization=context.discretization,
                         coupling=False, dt=context.dt, function=context.function)

    def band_entry_time(self, e0, band, context):
        T = self.settling_bound()
        if context.function is not None:
            return band_entry_times(context.function, e0, band, T)
        return band_entry_time(e0, band, T, jnp.stack([self.m_x, self.m_y, self.m_theta]),
                               jnp.stack([self.sigma_x, self.sigma_y, self.sigma_theta]))


@register("inner", "paper")
@component
class PaperInner(InnerLaw):
    """The paper's wheel-speed law (20), the network term added as the controller adapts it."""

    T_w: Any = param(low=0.0, unit="s", doc="predefined time of the wheel speeds", above_dt=True)
    m_w: Any = param(low=0.0, high=0.5)
    sigma_w: Any = param(low=0.0)
    k_d: Any = param(low=0.0, low_open=False)

    def torque(self, inputs, context):
        return inner_law(inputs.wheel_error, inputs.wheel_speed, inputs.wheel_speed_d_dot, inputs.network_term,
                         inputs.inertia, inputs.damping, self, controller="ptc",
                         discretization=context.discretization, dt=context.dt, function=context.function)


@register("outer", "proportional")
@component
class ProportionalOuter(PaperOuter):
    """The FP baseline of Sec. 5.1: v = K_p e + the feedforward (MODEL.md section 9). It keeps
    the paper's T, m and sigma as the promise a comparison holds it to (the ``bound`` and
    ``predicted`` metrics, as for the law it is compared with); the law itself uses K_p alone."""

    kp_x: Any = param(low=0.0, low_open=False, unit="1/s")
    kp_y: Any = param(low=0.0, low_open=False, unit="1/s")
    kp_theta: Any = param(low=0.0, low_open=False, unit="1/s")

    def twist(self, error, feedforward, context):
        gains = (None, None, None, jnp.stack([self.kp_x, self.kp_y, self.kp_theta]))
        return outer_law(error, feedforward, gains, controller="smc", discretization=context.discretization,
                         coupling=False, dt=context.dt)


@register("inner", "sliding_mode")
@component
class SlidingModeInner(InnerLaw):
    """The SMC baseline of Sec. 5.1: tau = M (omega_d' + lambda_s sat(e_w / boundary)) + D omega
    + k_d e_w, plus the compensator's term (MODEL.md section 9)."""

    k_d: Any = param(low=0.0, low_open=False)
    smc_gain: Any = param(low=0.0, low_open=False, unit="rad/s^2", doc="lambda_s")
    smc_boundary: Any = param(low=0.0, unit="rad/s", doc="boundary layer")

    def torque(self, inputs, context):
        return inner_law(inputs.wheel_error, inputs.wheel_speed, inputs.wheel_speed_d_dot, inputs.network_term,
                         inputs.inertia, inputs.damping, self, controller="fpfnnsmc",
                         discretization=context.discretization, dt=context.dt)


#: The components each ``settings.controller`` is made of (None: no compensator). Their
#: parameters are the config's ``[controller]`` section, under the same names.
BUNDLES: dict[str, dict[str, Any]] = {
    "ptc": {"outer": PaperOuter, "inner": PaperInner, "compensator": T1FNN},
    "ptc_no_fnn": {"outer": PaperOuter, "inner": PaperInner, "compensator": None},
    "smc": {"outer": ProportionalOuter, "inner": SlidingModeInner, "compensator": None},
    "fpfnnsmc": {"outer": ProportionalOuter, "inner": SlidingModeInner, "compensator": T1FNN},
}

PAPER_CLASSES = (PaperOuter, ProportionalOuter, PaperInner, SlidingModeInner, T1FNN)

#: ``[controller]`` key -> the kind of the component that owns it (``controller.T_y`` is the
#: outer law's ``T_y``, ``controller.gamma_r`` the compensator's).
CONTROLLER_KEYS: dict[str, str] = {
    key: cls.kind for cls in PAPER_CLASSES for key in cls.schema()
}


def controller_schema():
    """The ``[controller]`` section: the fields of the paper's components, one section for all."""
    out = {}
    for cls in PAPER_CLASSES:
        out.update(cls.schema())
    return out

