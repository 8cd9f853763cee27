"""The closed loop written again in plain NumPy: the oracle the JAX loop is checked against,
and the baseline it is measured against.

Written from docs/model.md, sharing no code with the JAX loop (it imports NumPy only), for every
setting the JAX loop has (``tests/test_oracle.py`` compares them branch by branch):

- controller ``ptc`` | ``ptc_no_fnn`` | ``smc`` | ``fpfnnsmc`` (sections 4, 5, 9);
- discretization ``exact`` (the exact-flow rate, section 8) | ``explicit`` (phi(e)/T);
- plant ``dynamic`` (4) with uncertainty ``paper`` | ``paper_alt`` | ``none`` (38), or
  ``kinematic`` (the body moves with the commanded twist); RK4 with ``substeps`` substeps;
- saturation ``hard`` (clip) | ``smooth`` (L tanh(x/L)); limits on twist, wheel speed, torque;
- the coupling terms of (8); reference ``circle`` | ``line`` | ``figure8``;
- the predefined-time function of both laws: the paper's h, or the arctangent family
  g(r) = ((2/pi) arctan r)^(1 - rho2) (``components.predefined_time = "arctan"``);
- Kalman filter (21)-(25) on or off; injected measurement noise, from samples the caller
  passes (``noise``), so that both loops can be fed the same draws.

Two implementations:

- :func:`simulate_batched`: what a careful NumPy user writes. The batch is the minor (last)
  axis of every array (pose ``(3, B)``, wheel speeds ``(4, B)``, network weights
  ``(K, 4, B)``), each step is a handful of whole-array operations, there is no Python loop
  over runs, and the 3x4 and 4x4 products are ``@`` on ``(4, B)`` blocks. Every setting.
- :func:`simulate_scalar`: the naive per-run loop, Python floats and ``math``, one run after
  another; the benchmark's configuration only (:data:`SCALAR_SUPPORTED`).

Both take one shared parameter set (float64) and per-run starts, and return the metrics of
``fmomr_jax.engine.metrics.finalize`` and the final state. Sample k, in order: measurement and filter
(21)-(25) -> outer law (11) -> omega_d = J v (1) -> inner law (20) with the T1FNN (16)-(18)
-> adaptation (19) -> RK4 over the sample -> divergence check (flag and freeze); metrics
from the true error at t_k.
"""

from __future__ import annotations

import dataclasses
import math
import types
from dataclasses import dataclass
from typing import Any

import numpy as np

STATUS_OK, STATUS_DIVERGED, STATUS_NONFINITE = 0, 1, 2

CONTROLLERS = ("ptc", "ptc_no_fnn", "smc", "fpfnnsmc")
NETWORK = ("ptc", "fpfnnsmc")  # controllers that add F_hat and adapt it
PREDEFINED_TIME = ("ptc", "ptc_no_fnn")  # controllers with the predefined-time laws
CHOICES = {"discretization": ("exact", "explicit"), "plant": ("dynamic", "kinematic"),
           "saturation": ("hard", "smooth"), "reference": ("circle", "line", "figure8"),
           "uncertainty": ("paper", "paper_alt", "none"), "dtype": ("float64",)}
SCALAR_SUPPORTED = {"controller": "ptc", "discretization": "exact", "filter": True, "noise": False,
                    "uncertainty": "paper", "reference": "circle", "plant": "dynamic", "saturation": "hard",
                    "coupling": False, "substeps": 1, "function": "paper"}


@dataclass(frozen=True)
class LoopConstants:
    """Everything the loop needs, as NumPy float64 (one shared parameter set) and plain settings."""

    dt: float
    n_steps: int
    band: float
    t_final: float
    J: np.ndarray  # (4, 3), inverse kinematics (1)
    Jf: np.ndarray  # (3, 4), forward kinematics (2)
    M: np.ndarray  # (4, 4), inertia (3)
    M_inv: np.ndarray  # (4, 4)
    damping: np.ndarray  # (4,)
    T: np.ndarray  # (3,) outer predefined times (x, y, theta)
    m: np.ndarray  # (3,)
    sigma: np.ndarray  # (3,)
    kp: np.ndarray  # (3,) FP baseline gains
    T_w: float
    m_w: float
    sigma_w: float
    k_d: float
    gamma_r: float
    smc_gain: float
    smc_boundary: float
    centres: np.ndarray  # (K, 4)
    widths: np.ndarray  # (K, 4)
    Q: np.ndarray  # (3,)
    R: np.ndarray  # (3,)
    position_std: np.ndarray  # (3,)
    velocity_std: np.ndarray  # (3,)
    limit_twist: np.ndarray  # (3,)
    limit_wheel_speed: np.ndarray  # (4,)
    limit_torque: np.ndarray  # (4,)
    ref_radius: float
    ref_rate: float
    divergence_position: float
    divergence_wheel_speed: float
    # Static choices (the Settings of the JAX loop).
    controller: str = "ptc"
    discretization: str = "exact"
    plant: str = "dynamic"
    saturation: str = "hard"
    reference: str = "circle"
    uncertainty: str = "paper"
    coupling: bool = False
    filter: bool = True
    noise: bool = False
    substeps: int = 1
    function: str = "paper"  # the predefined-time g of both laws: 'paper' (h) | 'arctan'
    rho2: np.ndarray | None = None  # (4,) over x, y, theta, w: the arctangent family's exponent


def constants(params, settings) -> LoopConstants:
    """Read an unbatched ``fmomr_jax.Params`` and ``Settings`` into plain NumPy.

    Raises ValueError naming the first setting this loop does not implement (a callable
    reference or uncertainty, float32, a user's component).
    """
    paper = {"outer": ("PaperOuter", "ProportionalOuter"), "inner": ("PaperInner", "SlidingModeInner"),
             "compensator": ("T1FNN",), "estimator": ("KalmanFilter",), "sensor": ("GaussianNoise",),
             "disturbance": (), "actuator": ()}
    for kind, allowed in paper.items():
        part = getattr(params, kind, None)
        if part is not None and type(part).__name__ not in allowed:
            raise ValueError(f"components.{kind} = {type(part).__name__} is not implemented by the "
                             f"NumPy loop: allowed the controller's own")
    # The controller whose laws the params hold (the JAX loop's BUNDLES, by class name).
    held = tuple(type(getattr(params, kind)).__name__ if getattr(params, kind, None) is not None else None
                 for kind in ("outer", "inner", "compensator"))
    bundles: dict[tuple, str] = {("PaperOuter", "PaperInner", "T1FNN"): "ptc", ("PaperOuter", "PaperInner", None): "ptc_no_fnn",
                  ("ProportionalOuter", "SlidingModeInner", None): "smc",
                  ("ProportionalOuter", "SlidingModeInner", "T1FNN"): "fpfnnsmc"}
    controller = bundles.get(held)
    if controller is None:
        raise ValueError(f"the components {held} are not one of the paper's controllers: the NumPy loop "
                         f"implements those four only")
    function: Any = getattr(params, "predefined_time", None)
    paper_h = type(function).__name__ == "PaperPredefinedTime"
    if not paper_h and type(function).__name__ != "ArctanFunction":
        raise ValueError(f"components.predefined_time = {type(function).__name__} is not implemented by the NumPy "
                         f"loop: allowed 'paper' or 'arctan'")
    if settings.reference is not None:
        raise ValueError(f"settings.reference = {settings.reference!r} is not implemented by the NumPy loop: "
                         f"allowed none (the params' reference)")
    # The JAX loop's reference and plant components, by class name, as this loop's choices.
    by_class = {"reference": {"Circle": "circle", "Line": "line", "Figure8": "figure8"},
                "plant": {"DynamicPlant": "dynamic", "KinematicPlant": "kinematic"}}
    chosen = {}
    for kind, names in by_class.items():
        name = type(getattr(params, kind)).__name__
        if name not in names:
            raise ValueError(f"components.{kind} = {name} is not implemented by the NumPy loop: allowed "
                             f"{', '.join(map(repr, names.values()))}")
        chosen[kind] = names[name]
    # The kinematic plant has no forces: its uncertainty reading is never read below.
    chosen["uncertainty"] = getattr(params.plant, "uncertainty", "none")
    for name, allowed in CHOICES.items():
        value = chosen[name] if name in chosen else getattr(settings, name)
        if not isinstance(value, str) or value not in allowed:
            raise ValueError(f"settings.{name} = {value!r} is not implemented by the NumPy loop: allowed "
                             f"{', '.join(map(repr, allowed))}")
    r = params.robot
    estimator = getattr(params, "estimator", None)
    # The gains of the paper's components and h's m, sigma, by their field names; one a
    # component lacks (K_p under the predefined-time law) is NaN: the loop below never reads it.
    gains: dict = {}
    for part in (params.outer, params.inner, params.compensator, function if paper_h else None):
        if part is not None:
            gains.update({f.name: np.asarray(getattr(part, f.name)) for f in dataclasses.fields(part)})
    c = types.SimpleNamespace(**{k: gains.get(k, np.nan) for k in (
        "T_x", "T_y", "T_theta", "m_x", "m_y", "m_theta", "sigma_x", "sigma_y", "sigma_theta", "kp_x", "kp_y",
        "kp_theta", "T_w", "m_w", "sigma_w", "k_d", "gamma_r", "smc_gain", "smc_boundary")},
        fnn_centres=gains.get("fnn_centres", np.zeros((1, 4))), fnn_width=gains.get("fnn_width", np.ones((1, 4))))
    R_, lx, ly = float(r.radius), float(r.lx), float(r.ly)
    L = lx + ly
    J = np.array([[1, -1, -L], [1, 1, L], [1, -1, L], [1, 1, -L]], float) / R_
    Jf = np.array([[1, 1, 1, 1], [-1, 1, -1, 1], [-1 / L, 1 / L, 1 / L, -1 / L]], float) * (R_ / 4)
    body = np.array([float(r.mass), float(r.mass), float(r.I_z)])
    M = float(r.I_w) * np.eye(4) + Jf.T @ (body[:, None] * Jf)
    f = np.asarray

    def axes(name):
        return np.array([float(getattr(c, f"{name}_{axis}")) for axis in ("x", "y", "theta")])

    return LoopConstants(
        dt=settings.dt, n_steps=settings.n_steps, band=settings.band, t_final=settings.t_final,
        J=J, Jf=Jf, M=M, M_inv=np.linalg.inv(M), damping=f(r.damping, float),
        T=axes("T"), m=axes("m"), sigma=axes("sigma"), kp=axes("kp"),
        T_w=float(c.T_w), m_w=float(c.m_w), sigma_w=float(c.sigma_w), k_d=float(c.k_d), gamma_r=float(c.gamma_r),
        smc_gain=float(c.smc_gain), smc_boundary=float(c.smc_boundary),
        centres=np.atleast_2d(f(c.fnn_centres, float)), widths=np.atleast_2d(f(c.fnn_width, float)),
        Q=f(estimator.Q, float) if estimator is not None else np.full(3, np.nan),
        R=f(estimator.R, float) if estimator is not None else np.full(3, np.nan),
        position_std=f(params.sensor.position_std, float) * np.ones(3),
        velocity_std=f(params.sensor.velocity_std, float) * np.ones(3),
        limit_twist=f(params.limits.twist, float) * np.ones(3),
        limit_wheel_speed=f(params.limits.wheel_speed, float) * np.ones(4),
        limit_torque=f(params.limits.torque, float) * np.ones(4),
        ref_radius=float(params.reference.radius), ref_rate=float(params.reference.rate),
        divergence_position=settings.divergence_position, divergence_wheel_speed=settings.divergence_wheel_speed,
        controller=controller, discretization=settings.discretization, plant=chosen["plant"],
        saturation=settings.saturation, reference=chosen["reference"], uncertainty=chosen["uncertainty"],
        coupling=bool(settings.coupling), filter=estimator is not None, noise=bool(params.sensor.enabled),
        substeps=int(settings.substeps),
        function="paper" if paper_h else "arctan",
        rho2=None if paper_h else np.broadcast_to(np.asarray(function.rho2, dtype=np.float64), (4,)).copy(),
    )


# ---------------------------------------------------------------------------------------------
# Batched NumPy (batch on the minor axis)
# ---------------------------------------------------------------------------------------------


def exact_rate(e, T, m, sigma, dt):
    """Exact-flow rate (e - u)/Ts of docs/model.md §4, elementwise (NumPy).

    u = sign(e) h^-1(max(h(|e|) - Ts/T, 0)), with ln(1 - h + Ts/T) = logaddexp(-|e|^(2m)/(2 sigma^2), ln(Ts/T)).
    """
    a = np.abs(e)
    positive = a > 0
    a_safe = np.where(positive, a, 1.0)
    z = a_safe ** (2.0 * m) / (2.0 * sigma**2)
    y = -2.0 * sigma**2 * np.logaddexp(-z, np.log(dt / T))
    y_positive = y > 0
    u = np.where(y_positive, np.where(y_positive, y, 1.0) ** (1.0 / (2.0 * m)), 0.0)
    u = np.where(positive, np.minimum(u, a_safe), 0.0)
    return np.sign(e) * (a - u) / dt


def explicit_rate(e, T, m, sigma, dt=None):
    """The literal law's rate phi(e)/T of (6), phi(e) = sign(e) (sigma^2/m) |e|^(1-2m) exp(|e|^(2m)/(2 sigma^2))."""
    a = np.abs(e)
    positive = a > 0
    a_safe = np.where(positive, a, 1.0)
    value = (sigma**2 / m) * a_safe ** (1.0 - 2.0 * m) * np.exp(a_safe ** (2.0 * m) / (2.0 * sigma**2))
    return np.where(positive, np.sign(e) * value, 0.0) / T


RATES = {"exact": exact_rate, "explicit": explicit_rate}


def arctan_g(a, rho2):
    """g(r) = ((2/pi) arctan r)^(1 - rho2) on r = |e| >= 0 (Jimenez-Rodriguez et al. 2020)."""
    return ((2.0 / np.pi) * np.arctan(a)) ** (1.0 - rho2)


def arctan_exact_rate(e, T, rho2, dt):
    """(e - u)/Ts with u = sign(e) g^-1(max(g(|e|) - Ts/T, 0)), g^-1(y) = tan((pi/2) y^(1/(1 - rho2)))."""
    a = np.abs(e)
    remaining = arctan_g(a, rho2) - dt / T
    moving = (a > 0) & (remaining > 0)
    u = np.where(moving, np.tan(0.5 * np.pi * np.where(moving, remaining, 0.5) ** (1.0 / (1.0 - rho2))), 0.0)
    u = np.minimum(u, a)
    return np.sign(e) * (a - u) / dt


def arctan_explicit_rate(e, T, rho2, dt=None):
    """phi(e)/T, phi(e) = sign(e) / g'(|e|) = sign(e) (pi/2)(1 + r^2) ((2/pi) arctan r)^rho2 / (1 - rho2)."""
    a = np.abs(e)
    phi = 0.5 * np.pi * (1.0 + a**2) * ((2.0 / np.pi) * np.arctan(a)) ** rho2 / (1.0 - rho2)
    return np.sign(e) * phi / T


def _rate_of(k: "LoopConstants", axis):
    """The rate rate(e, T, m, sigma, dt) of the loop's predefined-time function, for the outer
    axes (``axis`` = slice(0, 3)) or the wheels (3)."""
    if k.function == "paper":
        return RATES[k.discretization]
    assert k.rho2 is not None
    rho2 = k.rho2[axis][:, None] if isinstance(axis, slice) else k.rho2[axis]
    law = arctan_exact_rate if k.discretization == "exact" else arctan_explicit_rate
    return lambda e, T, m, sigma, dt: law(e, T, rho2, dt)


def _wrap(angle):
    return np.arctan2(np.sin(angle), np.cos(angle))


def _body_error(pose, pose_d):
    """Rot(th)^T (P_d - P) and wrap(th_d - th); pose (3, B), pose_d (3,)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = pose_d[0] - pose[0], pose_d[1] - pose[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(pose_d[2] - pose[2])])


def _reference(t, k: LoopConstants):
    """(pose_d, pose_d') at time t: the circle (37), a line, or a figure eight (lemniscate of Gerono)."""
    r, w = k.ref_radius, k.ref_rate
    if k.reference == "line":
        return np.array([w * t, r, 0.0]), np.array([w, 0.0, 0.0])
    s, c = math.sin(w * t), math.cos(w * t)
    if k.reference == "figure8":
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return np.array([r * s, 0.5 * r * s2, 0.0]), np.array([r * w * c, r * w * c2, 0.0])
    return np.array([r * s, r * c, 0.0]), np.array([r * w * c, -r * w * s, 0.0])


def _uncertainty(omega, t, reading="paper"):
    """F of (38). 'paper': [15 sin w1, 20 cos w2 + 0.6 t, 3 w3, 2 w4]; 'paper_alt':
    [15 sin w1, 20 cos w2 + 0.6 t^3, w3^2, w4]; 'none': 0."""
    if reading == "none":
        return np.zeros_like(omega)
    if reading == "paper_alt":
        return np.stack([15.0 * np.sin(omega[0]), 20.0 * np.cos(omega[1]) + 0.6 * t**3, omega[2] ** 2, omega[3]])
    return np.stack([15.0 * np.sin(omega[0]), 20.0 * np.cos(omega[1]) + 0.6 * t, 3.0 * omega[2], 2.0 * omega[3]])


def _to_world(theta, v):
    """(X', Y', th') from a body twist (v_x, v_y, w_z), rows of (3, B)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _derivative(pose, omega, torque, t, k: LoopConstants, twist=None):
    """Plant: pose rate, and wheel acceleration M^-1 (tau - D omega - F) of (4) (zero for the
    kinematic plant, whose body moves with the commanded ``twist``)."""
    if k.plant == "kinematic":
        return _to_world(pose[2], twist), np.zeros_like(omega)
    drive = torque - k.damping[:, None] * omega - _uncertainty(omega, t, k.uncertainty)
    return _to_world(pose[2], k.Jf @ omega), k.M_inv @ drive


def _rk4(pose, omega, torque, t, k: LoopConstants, twist):
    """Classical RK4 over one sample in ``k.substeps`` equal substeps, torque (or twist) held."""
    h = k.dt / k.substeps
    for i in range(k.substeps):
        ti = t + i * h
        k1p, k1w = _derivative(pose, omega, torque, ti, k, twist)
        k2p, k2w = _derivative(pose + 0.5 * h * k1p, omega + 0.5 * h * k1w, torque, ti + 0.5 * h, k, twist)
        k3p, k3w = _derivative(pose + 0.5 * h * k2p, omega + 0.5 * h * k2w, torque, ti + 0.5 * h, k, twist)
        k4p, k4w = _derivative(pose + h * k3p, omega + h * k3w, torque, ti + h, k, twist)
        pose = pose + (h / 6.0) * (k1p + 2 * k2p + 2 * k3p + k4p)
        omega = omega + (h / 6.0) * (k1w + 2 * k2w + 2 * k3w + k4w)
    return pose, omega


def _limit(x, limit, mode="hard"):
    """Saturate each row of ``x`` (n, B) at +-limit (n,): a clip, or L tanh(x/L) ('smooth');
    an infinite limit is none. A reasonable NumPy user skips a clip to +-inf (the default)."""
    if not np.any(np.isfinite(limit)):
        return x
    if mode == "smooth":
        finite = np.isfinite(limit)[:, None]
        safe = np.where(finite, limit[:, None], 1.0)
        return np.where(finite, safe * np.tanh(x / safe), x)
    return np.clip(x, -limit[:, None], limit[:, None])


def simulate_batched(k: LoopConstants, poses, n_steps: int | None = None, *, wheel_speeds=None, noise=None):
    """B runs from the initial poses ``(B, 3)``, all arrays ``(.., B)``.

    Args:
      wheel_speeds: initial wheel speeds ``(B, 4)`` (default: at rest).
      noise: with ``k.noise``, the standard normal draws ``(B, n, 2, 3)``: row 0 of sample k
        scales by the position std, row 1 by the velocity std (the JAX loop draws them as
        ``jax.random.normal(fold_in(key(seed), k), (2, 3))``).

    Returns (metrics dict with per-axis arrays ``(B, 3)``, final state dict).
    """
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging run is flagged, not warned about
        return _simulate_batched(k, poses, n_steps, wheel_speeds, noise)


def _simulate_batched(k: LoopConstants, poses, n_steps, wheel_speeds, noise):
    n = k.n_steps if n_steps is None else n_steps
    dt = k.dt
    pose = np.array(poses, float).T.copy()  # (3, B)
    B = pose.shape[1]
    K = k.centres.shape[0]
    omega = np.zeros((4, B)) if wheel_speeds is None else np.array(wheel_speeds, float).T.copy()
    if k.noise:
        if noise is None:
            raise ValueError("settings.noise is on: pass the noise draws, shape (B, n, 2, 3)")
        noise = np.asarray(noise, float)
        if noise.shape != (B, n, 2, 3):
            raise ValueError(f"noise has shape {noise.shape}: expected {(B, n, 2, 3)}")
    weights = np.zeros((K, 4, B))
    estimate = pose.copy()
    cov = k.R[:, None].copy()  # (3, 1): the same for every run
    measured_velocity_prev = np.zeros((3, B))
    wheel_speed_d_prev = np.zeros((4, B))
    status = np.zeros(B, np.int32)
    T, m, sigma = k.T[:, None], k.m[:, None], k.sigma[:, None]
    centres, widths = k.centres[:, :, None], k.widths[:, :, None]
    adapt_gain = dt / k.gamma_r
    rate, wheel_rate = _rate_of(k, slice(0, 3)), _rate_of(k, 3)
    network = k.controller in NETWORK
    predefined_time = k.controller in PREDEFINED_TIME

    pose_d0, _ = _reference(0.0, k)
    e0 = _body_error(pose, pose_d0)
    acc = {"last_outside": np.full((3, B), -1, np.int64), "e_max": e0.copy(), "e_min": e0.copy(),
           "iae": np.zeros((3, B)), "ise": np.zeros((3, B)), "itae": np.zeros((3, B)), "floor_sq": np.zeros((3, B)),
           "floor_peak": np.zeros((3, B)), "floor_count": np.zeros(B), "peak_torque": np.zeros(B),
           "peak_wheel_speed": np.zeros(B), "soft_outside": np.zeros((3, B)), "torque_abs_sum": np.zeros(B),
           "torque_variation_sum": np.zeros(B), "torque_prev": np.zeros((4, B)), "torque_count": np.zeros(B)}
    floor_start = max(k.t_final - 1.0, 0.0)
    kappa = 0.1 * k.band

    for step in range(n):
        t = step * dt
        pose_d, pose_d_dot = _reference(t, k)
        # 1. Measurement; the measured world velocity uses the estimated heading.
        measured_velocity = _to_world(estimate[2], k.Jf @ omega)
        if k.noise:
            measured = pose + k.position_std[:, None] * noise[:, step, 0].T
            measured_velocity = measured_velocity + k.velocity_std[:, None] * noise[:, step, 1].T
        else:
            measured = pose
        if k.filter:
            # Filter (21)-(25): the prediction uses the mean of the velocities at both ends of
            # the sample (the kinematic plant's held twist: the velocity at the end).
            if step == 0:
                velocity, prior_cov = np.zeros_like(measured_velocity), cov
            else:
                velocity = measured_velocity if k.plant == "kinematic" else 0.5 * (
                    measured_velocity_prev + measured_velocity)
                prior_cov = cov + dt**2 * k.Q[:, None]
            prior = estimate + dt * velocity
            gain = prior_cov / (prior_cov + k.R[:, None])
            new_estimate = prior + gain * (measured - prior)
            new_cov = (1.0 - gain) * prior_cov
        else:
            new_estimate, new_cov = measured, cov
        # 2. Outer law (11) on the fed-back pose: exact-flow or literal rates, or FP (kp e).
        error_fb = _body_error(new_estimate, pose_d)
        c, s = np.cos(new_estimate[2]), np.sin(new_estimate[2])
        feedforward = np.stack([c * pose_d_dot[0] + s * pose_d_dot[1], -s * pose_d_dot[0] + c * pose_d_dot[1],
                                np.full(B, pose_d_dot[2])])
        feedback = rate(error_fb, T, m, sigma, dt) if predefined_time else k.kp[:, None] * error_fb
        twist = feedback + feedforward
        if k.coupling:  # (8): v_x + w_z e_y, v_y - w_z e_x, from d/dt Rot(th)^T = w_z [[-s, c], [-c, -s]]
            twist = twist + np.stack([twist[2] * error_fb[1], -twist[2] * error_fb[0], np.zeros(B)])
        twist = _limit(twist, k.limit_twist, k.saturation)
        wheel_speed_d = _limit(k.J @ twist, k.limit_wheel_speed, k.saturation)
        # 3. Inner law (20) with the T1FNN term (16)-(18), or the SMC baseline.
        wheel_speed_d_dot = np.zeros_like(wheel_speed_d) if step == 0 else (wheel_speed_d - wheel_speed_d_prev) / dt
        wheel_error = wheel_speed_d - omega
        log_firing = -np.sum(((omega[None] - centres) / widths) ** 2, axis=1)  # (K, B)
        firing = np.exp(log_firing - log_firing.max(axis=0))
        zeta = firing / firing.sum(axis=0)
        network_term = np.einsum("kb,kjb->jb", zeta, weights)
        if predefined_time:
            G = wheel_rate(wheel_error, k.T_w, k.m_w, k.sigma_w, dt)
        else:
            G = k.smc_gain * np.clip(wheel_error / k.smc_boundary, -1.0, 1.0)
        torque = k.M @ (wheel_speed_d_dot + G) + k.damping[:, None] * omega + k.k_d * wheel_error
        if network:
            torque = torque + network_term
        torque = _limit(torque, k.limit_torque, k.saturation)
        # 4. Adaptation (19).
        new_weights = weights + adapt_gain * zeta[:, None, :] * wheel_error[None, :, :] if network else weights
        # 5. RK4 over the sample, torque held (kinematic: the twist held; the wheels follow omega_d).
        new_pose, new_omega = _rk4(pose, omega, torque, t, k, twist)
        if k.plant == "kinematic":
            new_omega = wheel_speed_d
        # 6. Divergence: flag and freeze.
        candidate = [new_pose, new_omega, new_weights, new_estimate, measured_velocity, wheel_speed_d]
        # The filter's covariance is part of the state only with a filter (as in the JAX loop).
        finite = np.all(np.isfinite(new_cov), axis=0) if k.filter else np.ones(B, bool)
        for x in candidate:
            finite = finite & np.all(np.isfinite(x.reshape(-1, B)), axis=0)
        pose_d_next, _ = _reference(t + dt, k)
        beyond = (np.max(np.abs(new_pose[:2] - pose_d_next[:2, None]), axis=0) > k.divergence_position) | (
            np.max(np.abs(new_omega), axis=0) > k.divergence_wheel_speed)
        alive = status == STATUS_OK
        new_status = np.where(~alive, status, np.where(~finite, STATUS_NONFINITE,
                                                       np.where(beyond, STATUS_DIVERGED, STATUS_OK)))
        healthy = new_status == STATUS_OK

        # Metrics (docs/model.md §11) from the true error at t_k.
        error = _body_error(pose, pose_d)
        a = np.abs(error)
        in_floor = float(t >= floor_start - 0.5 * dt)
        gate, gate_peak = alive, alive & healthy
        acc["last_outside"] = np.where(gate & (a > k.band), step, acc["last_outside"])
        acc["e_max"] = np.where(gate, np.maximum(acc["e_max"], error), acc["e_max"])
        acc["e_min"] = np.where(gate, np.minimum(acc["e_min"], error), acc["e_min"])
        acc["iae"] = np.where(gate, acc["iae"] + a * dt, acc["iae"])
        acc["ise"] = np.where(gate, acc["ise"] + a**2 * dt, acc["ise"])
        acc["itae"] = np.where(gate, acc["itae"] + t * a * dt, acc["itae"])
        acc["floor_sq"] = np.where(gate, acc["floor_sq"] + in_floor * a**2, acc["floor_sq"])
        acc["floor_peak"] = np.where(gate, np.maximum(acc["floor_peak"], in_floor * a), acc["floor_peak"])
        acc["floor_count"] = np.where(gate, acc["floor_count"] + in_floor, acc["floor_count"])
        acc["peak_torque"] = np.where(gate_peak, np.maximum(acc["peak_torque"], np.max(np.abs(torque), axis=0)),
                                      acc["peak_torque"])
        acc["peak_wheel_speed"] = np.where(gate_peak, np.maximum(acc["peak_wheel_speed"],
                                                                 np.max(np.abs(omega), axis=0)), acc["peak_wheel_speed"])
        acc["soft_outside"] = np.where(gate, acc["soft_outside"] + dt / (1.0 + np.exp(-(a - k.band) / kappa)),
                                       acc["soft_outside"])
        variation = np.mean(np.abs(torque - acc["torque_prev"]), axis=0) if step > 0 else np.zeros(B)
        acc["torque_abs_sum"] = np.where(gate_peak, acc["torque_abs_sum"] + np.mean(np.abs(torque), axis=0),
                                         acc["torque_abs_sum"])
        acc["torque_variation_sum"] = np.where(gate_peak, acc["torque_variation_sum"] + variation,
                                               acc["torque_variation_sum"])
        acc["torque_prev"] = np.where(gate_peak, torque, acc["torque_prev"])
        acc["torque_count"] = np.where(gate_peak, acc["torque_count"] + 1.0, acc["torque_count"])

        pose = np.where(healthy, new_pose, pose)
        omega = np.where(healthy, new_omega, omega)
        weights = np.where(healthy, new_weights, weights)
        estimate = np.where(healthy, new_estimate, estimate)
        cov = np.where(healthy, new_cov, cov)
        measured_velocity_prev = np.where(healthy, measured_velocity, measured_velocity_prev)
        wheel_speed_d_prev = np.where(healthy, wheel_speed_d, wheel_speed_d_prev)
        status = new_status

    # The compensator's state: the network's weights, none without a network (as the JAX loop).
    state = {"pose": pose.T, "wheel_speed": omega.T, "compensator": np.moveaxis(weights, -1, 0) if network else None,
             "estimate": estimate.T,
             "estimator": np.broadcast_to(cov, (3, B)).T if k.filter else None,
             "measured_velocity": measured_velocity_prev.T,
             "wheel_speed_d_prev": wheel_speed_d_prev.T, "status": status}
    return _finalize({key: np.asarray(v).T for key, v in acc.items()}, e0.T, status, k, n), state


def _finalize(acc, e0, status, k: LoopConstants, n):
    """fmomr_jax.engine.metrics.finalize in NumPy; per-axis arrays ``(B, 3)``."""
    never = (acc["last_outside"] >= n - 1) | (status[:, None] != STATUS_OK)
    settling = np.where(never, np.nan, (acc["last_outside"] + 1) * k.dt)
    e_max, e_min = acc["e_max"], acc["e_min"]
    extreme = np.where(np.abs(e_max) >= np.abs(e_min), e_max, e_min)
    overshoot = np.where(e0 > 0, np.minimum(e_min, 0.0), np.where(e0 < 0, np.maximum(e_max, 0.0), extreme))

    def h(a, m, sigma):
        a_safe = np.where(a > 0, a, 1.0)
        return np.where(a > 0, -np.expm1(-(a_safe ** (2 * m)) / (2 * sigma**2)), 0.0)

    if k.function == "paper":
        predicted = k.T * np.maximum(h(np.abs(e0), k.m, k.sigma) - h(np.full(3, k.band), k.m, k.sigma), 0.0)
    else:
        rho2 = np.asarray(k.rho2)[:3]
        predicted = k.T * np.maximum(arctan_g(np.abs(e0), rho2) - arctan_g(k.band, rho2), 0.0)
    with np.errstate(invalid="ignore"):
        within = settling <= k.T
    count = np.maximum(acc["floor_count"], 1.0)[:, None]
    return {"e0": e0, "settling_time": settling, "bound": np.broadcast_to(k.T, e0.shape), "predicted": predicted,
                "within_bound": within, "overshoot": overshoot, "iae": acc["iae"], "ise": acc["ise"], "itae": acc["itae"],
                "floor_rms": np.sqrt(acc["floor_sq"] / count), "floor_peak": acc["floor_peak"],
                "soft_outside": acc["soft_outside"], "peak_torque": acc["peak_torque"],
                "peak_wheel_speed": acc["peak_wheel_speed"],
                "mean_torque": acc["torque_abs_sum"] / np.maximum(acc["torque_count"], 1.0),
                "torque_variation": acc["torque_variation_sum"] / (np.maximum(acc["torque_count"] - 1.0, 1.0) * k.dt),
                "status": status}


# ---------------------------------------------------------------------------------------------
# Scalar per-run loop (Python floats and math): what a first implementation looks like
# ---------------------------------------------------------------------------------------------


def _exact_rate_scalar(e, T, m, sigma, dt):
    a = abs(e)
    if a == 0.0:
        return 0.0
    z = a ** (2.0 * m) / (2.0 * sigma**2)
    lt = math.log(dt / T)
    hi, lo = max(-z, lt), min(-z, lt)
    y = -2.0 * sigma**2 * (hi + math.log1p(math.exp(lo - hi)))  # logaddexp
    u = min(y ** (1.0 / (2.0 * m)), a) if y > 0 else 0.0
    return math.copysign(a - u, e) / dt


def _matvec(A, x):
    return [sum(A[i][j] * x[j] for j in range(len(x))) for i in range(len(A))]


def _run_scalar(k: LoopConstants, pose0, n):
    dt = k.dt
    J, Jf, M, M_inv = k.J.tolist(), k.Jf.tolist(), k.M.tolist(), k.M_inv.tolist()
    D, Q, R = k.damping.tolist(), k.Q.tolist(), k.R.tolist()
    centres, widths = k.centres.tolist(), k.widths.tolist()
    K = len(centres)
    T, m, sigma = k.T.tolist(), k.m.tolist(), k.sigma.tolist()
    lim_v, lim_w, lim_tau = k.limit_twist.tolist(), k.limit_wheel_speed.tolist(), k.limit_torque.tolist()
    clip = lambda x, lim: [min(max(v, -l), l) for v, l in zip(x, lim)]

    pose = [float(v) for v in pose0]
    omega = [0.0] * 4
    weights = [[0.0] * 4 for _ in range(K)]
    estimate, cov = list(pose), list(R)
    mv_prev, wd_prev = [0.0] * 3, [0.0] * 4
    status = STATUS_OK

    def body_error(p, pd):
        c, s = math.cos(p[2]), math.sin(p[2])
        dx, dy = pd[0] - p[0], pd[1] - p[1]
        d = pd[2] - p[2]
        return [c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(d), math.cos(d))]

    def reference(t):
        r, w = k.ref_radius, k.ref_rate
        s, c = math.sin(w * t), math.cos(w * t)
        return [r * s, r * c, 0.0], [r * w * c, -r * w * s, 0.0]

    def deriv(p, om, tau, t):
        v = _matvec(Jf, om)
        c, s = math.cos(p[2]), math.sin(p[2])
        F = [15.0 * math.sin(om[0]), 20.0 * math.cos(om[1]) + 0.6 * t, 3.0 * om[2], 2.0 * om[3]]
        return [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]], _matvec(M_inv, [tau[i] - D[i] * om[i] - F[i]
                                                                                  for i in range(4)])

    e0 = body_error(pose, reference(0.0)[0])
    last_outside, e_max, e_min = [-1] * 3, list(e0), list(e0)
    iae, ise, itae, floor_sq, floor_peak, soft = ([0.0] * 3 for _ in range(6))
    floor_count = peak_torque = peak_w = 0.0
    torque_abs_sum = torque_variation_sum = torque_count = 0.0
    tau_prev = [0.0] * 4
    floor_start, kappa = max(k.t_final - 1.0, 0.0), 0.1 * k.band

    for step in range(n):
        t = step * dt
        pd, pdd = reference(t)
        v = _matvec(Jf, omega)
        c, s = math.cos(estimate[2]), math.sin(estimate[2])
        mv = [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
        if step == 0:
            vel, pcov = [0.0] * 3, list(cov)
        else:
            vel, pcov = [0.5 * (a + b) for a, b in zip(mv_prev, mv)], [h + dt**2 * q for h, q in zip(cov, Q)]
        prior = [p + dt * u for p, u in zip(estimate, vel)]
        gain = [h / (h + r) for h, r in zip(pcov, R)]
        est = [p + g * (x - p) for p, g, x in zip(prior, gain, pose)]
        ncov = [(1.0 - g) * h for g, h in zip(gain, pcov)]
        efb = body_error(est, pd)
        c, s = math.cos(est[2]), math.sin(est[2])
        ff = [c * pdd[0] + s * pdd[1], -s * pdd[0] + c * pdd[1], pdd[2]]
        twist = clip([_exact_rate_scalar(efb[i], T[i], m[i], sigma[i], dt) + ff[i] for i in range(3)], lim_v)
        wd = clip(_matvec(J, twist), lim_w)
        wdd = [0.0] * 4 if step == 0 else [(a - b) / dt for a, b in zip(wd, wd_prev)]
        we = [a - b for a, b in zip(wd, omega)]
        logf = [-sum(((omega[j] - centres[r][j]) / widths[r][j]) ** 2 for j in range(4)) for r in range(K)]
        top = max(logf)
        f = [math.exp(x - top) for x in logf]
        total = sum(f)
        zeta = [x / total for x in f]
        net = [sum(zeta[r] * weights[r][j] for r in range(K)) for j in range(4)]
        G = [_exact_rate_scalar(x, k.T_w, k.m_w, k.sigma_w, dt) for x in we]
        Mx = _matvec(M, [a + b for a, b in zip(wdd, G)])
        tau = clip([Mx[i] + D[i] * omega[i] + k.k_d * we[i] + net[i] for i in range(4)], lim_tau)
        nweights = [[weights[r][j] + (dt / k.gamma_r) * zeta[r] * we[j] for j in range(4)] for r in range(K)]
        h = dt
        k1 = deriv(pose, omega, tau, t)
        y2 = ([p + 0.5 * h * d for p, d in zip(pose, k1[0])], [w + 0.5 * h * d for w, d in zip(omega, k1[1])])
        k2 = deriv(*y2, tau, t + 0.5 * h)
        y3 = ([p + 0.5 * h * d for p, d in zip(pose, k2[0])], [w + 0.5 * h * d for w, d in zip(omega, k2[1])])
        k3 = deriv(*y3, tau, t + 0.5 * h)
        y4 = ([p + h * d for p, d in zip(pose, k3[0])], [w + h * d for w, d in zip(omega, k3[1])])
        k4 = deriv(*y4, tau, t + h)
        npose = [pose[i] + (h / 6.0) * (k1[0][i] + 2 * k2[0][i] + 2 * k3[0][i] + k4[0][i]) for i in range(3)]
        nomega = [omega[i] + (h / 6.0) * (k1[1][i] + 2 * k2[1][i] + 2 * k3[1][i] + k4[1][i]) for i in range(4)]
        flat = npose + nomega + [x for row in nweights for x in row] + est + ncov + mv + wd
        finite = all(math.isfinite(x) for x in flat)
        pdn = reference(t + dt)[0]
        beyond = (max(abs(npose[0] - pdn[0]), abs(npose[1] - pdn[1])) > k.divergence_position) or (
            max(abs(x) for x in nomega) > k.divergence_wheel_speed)
        alive = status == STATUS_OK
        new_status = status if not alive else (STATUS_NONFINITE if not finite else
                                               (STATUS_DIVERGED if beyond else STATUS_OK))
        healthy = new_status == STATUS_OK
        if alive:
            err = body_error(pose, pd)
            in_floor = float(t >= floor_start - 0.5 * dt)
            for i in range(3):
                a = abs(err[i])
                if a > k.band:
                    last_outside[i] = step
                e_max[i], e_min[i] = max(e_max[i], err[i]), min(e_min[i], err[i])
                iae[i] += a * dt
                ise[i] += a * a * dt
                itae[i] += t * a * dt
                floor_sq[i] += in_floor * a * a
                floor_peak[i] = max(floor_peak[i], in_floor * a)
                soft[i] += dt / (1.0 + math.exp(-(a - k.band) / kappa))
            floor_count += in_floor
            if healthy:
                peak_torque = max(peak_torque, max(abs(x) for x in tau))
                peak_w = max(peak_w, max(abs(x) for x in omega))
                torque_abs_sum += sum(abs(x) for x in tau) / 4.0
                if step > 0:
                    torque_variation_sum += sum(abs(x - y) for x, y in zip(tau, tau_prev)) / 4.0
                tau_prev = tau
                torque_count += 1.0
        if healthy:
            pose, omega, weights, estimate, cov, mv_prev, wd_prev = npose, nomega, nweights, est, ncov, mv, wd
        status = new_status
    acc = {"last_outside": last_outside, "e_max": e_max, "e_min": e_min, "iae": iae, "ise": ise, "itae": itae,
               "floor_sq": floor_sq, "floor_peak": floor_peak, "floor_count": floor_count, "peak_torque": peak_torque,
               "peak_wheel_speed": peak_w, "soft_outside": soft, "torque_abs_sum": torque_abs_sum,
               "torque_variation_sum": torque_variation_sum, "torque_prev": tau_prev, "torque_count": torque_count}
    state = {"pose": pose, "wheel_speed": omega, "compensator": weights if k.controller in NETWORK else None,
             "estimate": estimate, "estimator": cov if k.filter else None, "status": status}
    return e0, acc, state


def scalar_unsupported(k: LoopConstants) -> str | None:
    """Why :func:`simulate_scalar` cannot run ``k`` (the first setting outside
    :data:`SCALAR_SUPPORTED`, as one line), or None."""
    paths = {"noise": "noise.enabled", "function": "components.predefined_time"}  # the config's names
    for name, value in SCALAR_SUPPORTED.items():
        if getattr(k, name) != value:
            return (f"{paths.get(name, 'settings.' + name)} = {getattr(k, name)!r} is not implemented by the scalar "
                    f"NumPy loop: allowed {value!r}")
    return None


def simulate_scalar(k: LoopConstants, poses, n_steps: int | None = None):
    """The same B runs one after another with Python floats; same outputs as :func:`simulate_batched`.

    Implements the benchmark's configuration only: raises ValueError naming the first setting
    outside :data:`SCALAR_SUPPORTED`.
    """
    reason = scalar_unsupported(k)
    if reason:
        raise ValueError(reason)
    n = k.n_steps if n_steps is None else n_steps
    runs = [_run_scalar(k, p, n) for p in np.asarray(poses, float)]
    e0 = np.array([r[0] for r in runs])
    acc = {key: np.array([r[1][key] for r in runs]) for key in runs[0][1]}
    state = {key: np.array([r[2][key] for r in runs]) for key in runs[0][2]}
    return _finalize(acc, e0, state["status"], k, n), state
