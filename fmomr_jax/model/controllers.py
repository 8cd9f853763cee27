"""Control laws: the outer position loop (7), (8), (11), the inner wheel-speed loop (12)-(15),
(20), and the baselines of Sec. 5.1 (docs/model.md §5, §6, §10).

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

import jax.numpy as jnp

from ..registry import register
from .components import Component, InnerLaw, OuterLaw, component, describe, param
from .fuzzy import T1FNN
from .predefined_time import PaperPredefinedTime

CONTROLLERS = ("ptc", "ptc_no_fnn", "smc", "fpfnnsmc")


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


def loop_function(context, law: str):
    """The loop's predefined-time function (``context.function``), or one line saying it is missing."""
    if context.function is None:
        raise ValueError(f"{law} needs a predefined-time function: params.predefined_time is None; allowed "
                         f"a PredefinedTimeFunction (fmomr_jax.PaperPredefinedTime for the paper's h)")
    return context.function


def predefined_time_rate(function, e, T, context):
    """phi(e)/T of one loop's predefined-time function (6), or under the default ``exact``
    discretization the rate that moves e along the nominal solution for one sample (docs/model.md §4):
    the function's :meth:`~fmomr_jax.PredefinedTimeFunction.rate`."""
    return function.rate(e, T, context)


def band_entry_times(function, e0, band, T):
    """t_b = T (g(|e0|) - g(band)) per axis (x, y, theta) of the loops' predefined-time function."""
    joint = function.axes()
    if joint is not None:
        return joint.band_entry_time(e0, band, T)
    return jnp.stack([function.loop(i).band_entry_time(e0[i], band, T[i]) for i in range(3)])


def add_coupling(twist, error):
    """The w_z e_y, -w_z e_x terms of (8): the body frame turns under the error."""
    w_z = twist[2]
    return twist + jnp.stack([w_z * error[1], -w_z * error[0], jnp.zeros_like(w_z)])


def wheel_torque(inputs, G, k_d):
    """tau = M (omega_d' + G) + D omega + k_d e_w + F_hat, the common form of (20) and the SMC
    baseline, with G the law's own rate term."""
    tau = inputs.inertia @ (inputs.wheel_speed_d_dot + G) + inputs.damping * inputs.wheel_speed + k_d * inputs.wheel_error
    return tau + inputs.network_term


# ---------------------------------------------------------------------------------------------
# The paper's laws as components (what a user's law replaces, written the same way)
# ---------------------------------------------------------------------------------------------


class LoopContext(NamedTuple):
    """What a component may need from the loop beyond its inputs: all static but ``function``,
    ``k`` and ``t``. A law of time (the prescribed-time law of :mod:`fmomr_jax.model.laws`)
    reads ``t``."""

    dt: float  # the sample time Ts
    discretization: str  # settings.discretization: 'exact' | 'explicit'
    function: Any  # the loops' predefined-time function (params.predefined_time): loop(i) is loop i's
    substeps: int = 1  # settings.substeps: the plant's integrator steps per sample
    k: Any = None  # the sample index, an int32 scalar (None outside the loop's step)
    t: Any = None  # t_k = k Ts, s, a scalar of the loop's dtype (None outside the loop's step)


@register("outer", "paper")
@component
class PaperOuter(OuterLaw):
    """The paper's position law (11): v = phi(e)/T + the feedforward per axis, with phi the
    loop's predefined-time function (``predefined_time``: the paper's h, with its m and sigma,
    unless a user's g replaces it). It owns the predefined times; the function owns its shape."""

    T_x: Any = param(low=0.0, unit="s", doc="predefined time of x", above_dt=True)
    T_y: Any = param(low=0.0, unit="s", doc="predefined time of y", above_dt=True)
    T_theta: Any = param(low=0.0, unit="s", doc="predefined time of theta", above_dt=True)

    def twist(self, error, feedforward, context):
        function = loop_function(context, describe(type(self)))
        # One axis at a time (performance): with the times per axis, a batched (B, 3) rate reads
        # them at stride 3 and XLA's CPU code for it did not vectorise (13 % of the loop).
        # The times stacked and indexed: the same program as the hand-written loop's, so a
        # gradient sums in the same order and tuning gives bit for bit the numbers it gave.
        T = self.settling_bound()
        feedback = jnp.stack([
            predefined_time_rate(function.loop(i), error[i], T[i], context)
            for i in range(3)])
        return feedback + feedforward

    def band_entry_time(self, e0, band, context):
        function = loop_function(context, describe(type(self)))
        return band_entry_times(function, e0, band, self.settling_bound())


@register("inner", "paper")
@component
class PaperInner(InnerLaw):
    """The paper's wheel-speed law (20): G = phi_w(e_w)/T_w of the loops' predefined-time
    function (its wheel loop), the network term added as the compensator adapts it."""

    T_w: Any = param(low=0.0, unit="s", doc="predefined time of the wheel speeds", above_dt=True)
    k_d: Any = param(low=0.0, low_open=False)

    def torque(self, inputs, context):
        function = loop_function(context, describe(type(self)))
        G = predefined_time_rate(function.loop(3), inputs.wheel_error, self.T_w, context)
        return wheel_torque(inputs, G, self.k_d)


@register("outer", "proportional")
@component
class ProportionalOuter(PaperOuter):
    """The FP baseline of Sec. 5.1: v = K_p e + the feedforward (docs/model.md §10). It keeps the
    paper's predefined times (and the loops' predefined-time function gives their curve) as the
    promise a comparison holds it to (the ``bound`` and ``predicted`` metrics, as for the law it
    is compared with); the law itself uses K_p alone."""

    kp_x: Any = param(low=0.0, low_open=False, unit="1/s")
    kp_y: Any = param(low=0.0, low_open=False, unit="1/s")
    kp_theta: Any = param(low=0.0, low_open=False, unit="1/s")

    def twist(self, error, feedforward, context):
        return jnp.stack([self.kp_x, self.kp_y, self.kp_theta]) * error + feedforward


@register("inner", "sliding_mode")
@component
class SlidingModeInner(InnerLaw):
    """The SMC baseline of Sec. 5.1: tau = M (omega_d' + lambda_s sat(e_w / boundary)) + D omega
    + k_d e_w, plus the compensator's term (docs/model.md §10)."""

    k_d: Any = param(low=0.0, low_open=False)
    smc_gain: Any = param(low=0.0, low_open=False, unit="rad/s^2", doc="lambda_s")
    smc_boundary: Any = param(low=0.0, unit="rad/s", doc="boundary layer")

    def torque(self, inputs, context):
        G = self.smc_gain * jnp.clip(inputs.wheel_error / self.smc_boundary, -1.0, 1.0)
        return wheel_torque(inputs, G, self.k_d)


#: The components each ``components.controller`` is made of (None: no compensator). Every one
#: of them holds the loops' predefined-time function too (``predefined_time``, the paper's h
#: unless ``[components]`` names another).
BUNDLES: dict[str, dict[str, Any]] = {
    "ptc": {"outer": PaperOuter, "inner": PaperInner, "compensator": T1FNN},
    "ptc_no_fnn": {"outer": PaperOuter, "inner": PaperInner, "compensator": None},
    "smc": {"outer": ProportionalOuter, "inner": SlidingModeInner, "compensator": None},
    "fpfnnsmc": {"outer": ProportionalOuter, "inner": SlidingModeInner, "compensator": T1FNN},
}

#: The paper's components by kind. A config's ``[outer]``, ``[inner]``, ``[compensator]`` and
#: ``[predefined_time]`` sections hold the fields of all of a kind's (one file serves every
#: ``components.controller``); the components a controller is made of read their own.
PAPER_CLASSES: dict[str, tuple[type[Component], ...]] = {
    "outer": (PaperOuter, ProportionalOuter),
    "inner": (PaperInner, SlidingModeInner),
    "compensator": (T1FNN,),
    "predefined_time": (PaperPredefinedTime,),
}

#: ``[controller]`` key -> the one section it stands for: ``controller.T_y`` is ``outer.T_y``,
#: ``controller.m_y`` is ``predefined_time.m_y``, ``controller.gamma_r`` is ``compensator.gamma_r``.
#: The config reads ``[controller]`` (and ``controller.KEY`` paths) as this alias, on input only.
CONTROLLER_KEYS: dict[str, str] = {
    key: kind for kind, classes in PAPER_CLASSES.items() for cls in classes for key in cls.schema()
}


def paper_section(kind: str) -> dict:
    """The config section of the paper's components of ``kind``: the fields of all of them."""
    out: dict = {}
    for cls in PAPER_CLASSES[kind]:
        out.update(cls.schema())
    return out
