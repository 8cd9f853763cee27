"""The paper's closed loop written in plain NumPy: the baseline the JAX loop is measured against.

Two implementations of exactly the loop of ``fmomr_jax.closed_loop`` (MODEL.md sections 1-8,
metrics of section 10), for the configuration the benchmark uses (controller ``ptc``,
``exact`` discretization, Kalman filter on, uncertainty ``paper``, reference ``circle``,
dynamic plant, RK4, hard limits, no injected noise, float64):

- :func:`simulate_batched`: what a careful NumPy user writes. The batch is the minor (last)
  axis of every array (pose ``(3, B)``, wheel speeds ``(4, B)``, network weights
  ``(K, 4, B)``), each step is a handful of whole-array operations, there is no Python loop
  over runs, and the 3x4 and 4x4 products are ``@`` on ``(4, B)`` blocks.
- :func:`simulate_scalar`: the naive per-run loop, Python floats and ``math``, one run after
  another.

Both return the metrics of ``fmomr_jax.metrics.finalize`` and the final state, and equal the
JAX loop to 1e-9 relative in float64 (``tests/test_bench.py``). Sample k, in order: filter
(21)-(25) -> outer law (11) -> omega_d = J v (1) -> inner law (20) with the T1FNN (16)-(18)
-> adaptation (19) -> RK4 over the sample -> divergence check; metrics from the true error at
t_k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STATUS_OK, STATUS_DIVERGED, STATUS_NONFINITE = 0, 1, 2


@dataclass(frozen=True)
class LoopConstants:
    """Everything the loop needs, as NumPy float64 (one shared parameter set)."""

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
    T_w: float
    m_w: float
    sigma_w: float
    k_d: float
    gamma_r: float
    centres: np.ndarray  # (K, 4)
    widths: np.ndarray  # (K, 4)
    Q: np.ndarray  # (3,)
    R: np.ndarray  # (3,)
    limit_twist: np.ndarray  # (3,)
    limit_wheel_speed: np.ndarray  # (4,)
    limit_torque: np.ndarray  # (4,)
    ref_radius: float
    ref_rate: float
    divergence_position: float
    divergence_wheel_speed: float


SUPPORTED = {"controller": "ptc", "discretization": "exact", "filter": True, "noise": False, "uncertainty": "paper",
                 "reference": "circle", "plant": "dynamic", "saturation": "hard", "coupling": False, "substeps": 1,
                 "dtype": "float64", "checkpoint_segments": 0}


def constants(params, settings) -> LoopConstants:
    """Read an unbatched ``fmomr_jax.Params`` and ``Settings`` into plain NumPy.

    Raises ValueError naming the first setting this reference loop does not implement.
    """
    for name, value in SUPPORTED.items():
        if getattr(settings, name) != value:
            raise ValueError(f"settings.{name} = {getattr(settings, name)!r} is not implemented by the NumPy "
                             f"loop: allowed {value!r}")
    r, c = params.robot, params.controller
    R_, lx, ly = float(r.radius), float(r.lx), float(r.ly)
    L = lx + ly
    J = np.array([[1, -1, -L], [1, 1, L], [1, -1, L], [1, 1, -L]], float) / R_
    Jf = np.array([[1, 1, 1, 1], [-1, 1, -1, 1], [-1 / L, 1 / L, 1 / L, -1 / L]], float) * (R_ / 4)
    body = np.array([float(r.mass), float(r.mass), float(r.I_z)])
    M = float(r.I_w) * np.eye(4) + Jf.T @ (body[:, None] * Jf)
    f = np.asarray
    return LoopConstants(
        dt=settings.dt, n_steps=settings.n_steps, band=settings.band, t_final=settings.t_final,
        J=J, Jf=Jf, M=M, M_inv=np.linalg.inv(M), damping=f(r.damping, float),
        T=np.array([float(c.T_x), float(c.T_y), float(c.T_theta)]),
        m=np.array([float(c.m_x), float(c.m_y), float(c.m_theta)]),
        sigma=np.array([float(c.sigma_x), float(c.sigma_y), float(c.sigma_theta)]),
        T_w=float(c.T_w), m_w=float(c.m_w), sigma_w=float(c.sigma_w), k_d=float(c.k_d), gamma_r=float(c.gamma_r),
        centres=f(c.fnn_centres, float), widths=f(c.fnn_width, float),
        Q=f(params.filter.Q, float), R=f(params.filter.R, float),
        limit_twist=f(params.limits.twist, float), limit_wheel_speed=f(params.limits.wheel_speed, float),
        limit_torque=f(params.limits.torque, float),
        ref_radius=float(params.reference.radius), ref_rate=float(params.reference.rate),
        divergence_position=settings.divergence_position, divergence_wheel_speed=settings.divergence_wheel_speed,
    )


# ---------------------------------------------------------------------------------------------
# Batched NumPy (batch on the minor axis)
# ---------------------------------------------------------------------------------------------


def exact_rate(e, T, m, sigma, dt):
    """Exact-flow rate (e - u)/Ts of MODEL.md section 8, elementwise (NumPy).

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


def _wrap(angle):
    return np.arctan2(np.sin(angle), np.cos(angle))


def _body_error(pose, pose_d):
    """Rot(th)^T (P_d - P) and wrap(th_d - th); pose (3, B), pose_d (3,)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = pose_d[0] - pose[0], pose_d[1] - pose[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(pose_d[2] - pose[2])])


def _reference(t, k: LoopConstants):
    s, c = math.sin(k.ref_rate * t), math.cos(k.ref_rate * t)
    r, w = k.ref_radius, k.ref_rate
    return np.array([r * s, r * c, 0.0]), np.array([r * w * c, -r * w * s, 0.0])


def _uncertainty(omega, t):
    """(38), reading 'paper': [15 sin w1, 20 cos w2 + 0.6 t, 3 w3, 2 w4]."""
    return np.stack([15.0 * np.sin(omega[0]), 20.0 * np.cos(omega[1]) + 0.6 * t, 3.0 * omega[2], 2.0 * omega[3]])


def _derivative(pose, omega, torque, t, k: LoopConstants):
    twist = k.Jf @ omega
    c, s = np.cos(pose[2]), np.sin(pose[2])
    pose_dot = np.stack([c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2]])
    drive = torque - k.damping[:, None] * omega - _uncertainty(omega, t)
    return pose_dot, k.M_inv @ drive


def _clip(x, limit):
    # A reasonable NumPy user skips a clip to +-inf (the default: no limits).
    return np.clip(x, -limit[:, None], limit[:, None]) if np.any(np.isfinite(limit)) else x


def simulate_batched(k: LoopConstants, poses, n_steps: int | None = None):
    """B runs from the initial poses ``(B, 3)`` (wheels at rest), all arrays ``(.., B)``.

    Returns (metrics dict with per-axis arrays ``(B, 3)``, final state dict).
    """
    n = k.n_steps if n_steps is None else n_steps
    dt = k.dt
    pose = np.array(poses, float).T.copy()  # (3, B)
    B = pose.shape[1]
    K = k.centres.shape[0]
    omega = np.zeros((4, B))
    weights = np.zeros((K, 4, B))
    estimate = pose.copy()
    cov = k.R[:, None].copy()  # (3, 1): the same for every run
    measured_velocity_prev = np.zeros((3, B))
    wheel_speed_d_prev = np.zeros((4, B))
    status = np.zeros(B, np.int32)
    T, m, sigma = k.T[:, None], k.m[:, None], k.sigma[:, None]
    centres, widths = k.centres[:, :, None], k.widths[:, :, None]
    adapt_gain = dt / k.gamma_r

    pose_d0, _ = _reference(0.0, k)
    e0 = _body_error(pose, pose_d0)
    acc = {"last_outside": np.full((3, B), -1, np.int64), "e_max": e0.copy(), "e_min": e0.copy(),
               "iae": np.zeros((3, B)), "ise": np.zeros((3, B)), "itae": np.zeros((3, B)), "floor_sq": np.zeros((3, B)),
               "floor_peak": np.zeros((3, B)), "floor_count": np.zeros(B), "peak_torque": np.zeros(B),
               "peak_wheel_speed": np.zeros(B), "soft_outside": np.zeros((3, B))}
    floor_start = max(k.t_final - 1.0, 0.0)
    kappa = 0.1 * k.band

    for step in range(n):
        t = step * dt
        pose_d, pose_d_dot = _reference(t, k)
        # 1. Filter (21)-(25); the measured world velocity uses the estimated heading.
        measured = pose
        twist_m = k.Jf @ omega
        c, s = np.cos(estimate[2]), np.sin(estimate[2])
        measured_velocity = np.stack([c * twist_m[0] - s * twist_m[1], s * twist_m[0] + c * twist_m[1], twist_m[2]])
        if step == 0:
            velocity, prior_cov = np.zeros_like(measured_velocity), cov
        else:
            velocity, prior_cov = 0.5 * (measured_velocity_prev + measured_velocity), cov + dt**2 * k.Q[:, None]
        prior = estimate + dt * velocity
        gain = prior_cov / (prior_cov + k.R[:, None])
        new_estimate = prior + gain * (measured - prior)
        new_cov = (1.0 - gain) * prior_cov
        # 2. Outer law (11) on the filtered pose, exact-flow rates.
        error_fb = _body_error(new_estimate, pose_d)
        c, s = np.cos(new_estimate[2]), np.sin(new_estimate[2])
        feedforward = np.stack([c * pose_d_dot[0] + s * pose_d_dot[1], -s * pose_d_dot[0] + c * pose_d_dot[1],
                                np.full(B, pose_d_dot[2])])
        twist = _clip(exact_rate(error_fb, T, m, sigma, dt) + feedforward, k.limit_twist)
        wheel_speed_d = _clip(k.J @ twist, k.limit_wheel_speed)
        # 3. Inner law (20) with the T1FNN term (16)-(18).
        wheel_speed_d_dot = np.zeros_like(wheel_speed_d) if step == 0 else (wheel_speed_d - wheel_speed_d_prev) / dt
        wheel_error = wheel_speed_d - omega
        log_firing = -np.sum(((omega[None] - centres) / widths) ** 2, axis=1)  # (K, B)
        firing = np.exp(log_firing - log_firing.max(axis=0))
        zeta = firing / firing.sum(axis=0)
        network_term = np.einsum("kb,kjb->jb", zeta, weights)
        G = exact_rate(wheel_error, k.T_w, k.m_w, k.sigma_w, dt)
        torque = k.M @ (wheel_speed_d_dot + G) + k.damping[:, None] * omega + k.k_d * wheel_error + network_term
        torque = _clip(torque, k.limit_torque)
        # 4. Adaptation (19).
        new_weights = weights + adapt_gain * zeta[:, None, :] * wheel_error[None, :, :]
        # 5. RK4 over the sample, torque held.
        h = dt
        k1p, k1w = _derivative(pose, omega, torque, t, k)
        k2p, k2w = _derivative(pose + 0.5 * h * k1p, omega + 0.5 * h * k1w, torque, t + 0.5 * h, k)
        k3p, k3w = _derivative(pose + 0.5 * h * k2p, omega + 0.5 * h * k2w, torque, t + 0.5 * h, k)
        k4p, k4w = _derivative(pose + h * k3p, omega + h * k3w, torque, t + h, k)
        new_pose = pose + (h / 6.0) * (k1p + 2 * k2p + 2 * k3p + k4p)
        new_omega = omega + (h / 6.0) * (k1w + 2 * k2w + 2 * k3w + k4w)
        # 6. Divergence: flag and freeze.
        candidate = [new_pose, new_omega, new_weights, new_estimate, measured_velocity, wheel_speed_d]
        finite = np.all(np.isfinite(new_cov))
        for x in candidate:
            finite = finite & np.all(np.isfinite(x.reshape(-1, B)), axis=0)
        pose_d_next, _ = _reference(t + dt, k)
        beyond = (np.max(np.abs(new_pose[:2] - pose_d_next[:2, None]), axis=0) > k.divergence_position) | (
            np.max(np.abs(new_omega), axis=0) > k.divergence_wheel_speed)
        alive = status == STATUS_OK
        new_status = np.where(~alive, status, np.where(~finite, STATUS_NONFINITE,
                                                       np.where(beyond, STATUS_DIVERGED, STATUS_OK)))
        healthy = new_status == STATUS_OK

        # Metrics (fmomr_jax.metrics.accumulate) from the true error at t_k.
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

        pose = np.where(healthy, new_pose, pose)
        omega = np.where(healthy, new_omega, omega)
        weights = np.where(healthy, new_weights, weights)
        estimate = np.where(healthy, new_estimate, estimate)
        cov = np.where(healthy, new_cov, cov)
        measured_velocity_prev = np.where(healthy, measured_velocity, measured_velocity_prev)
        wheel_speed_d_prev = np.where(healthy, wheel_speed_d, wheel_speed_d_prev)
        status = new_status

    state = {"pose": pose.T, "wheel_speed": omega.T, "fnn_weights": np.moveaxis(weights, -1, 0), "estimate": estimate.T,
                 "estimate_cov": np.broadcast_to(cov, (3, B)).T, "status": status}
    return _finalize({key: np.asarray(v).T for key, v in acc.items()}, e0.T, status, k, n), state


def _finalize(acc, e0, status, k: LoopConstants, n):
    """fmomr_jax.metrics.finalize in NumPy; per-axis arrays ``(B, 3)``."""
    never = (acc["last_outside"] >= n - 1) | (status[:, None] != STATUS_OK)
    settling = np.where(never, np.nan, (acc["last_outside"] + 1) * k.dt)
    e_max, e_min = acc["e_max"], acc["e_min"]
    extreme = np.where(np.abs(e_max) >= np.abs(e_min), e_max, e_min)
    overshoot = np.where(e0 > 0, np.minimum(e_min, 0.0), np.where(e0 < 0, np.maximum(e_max, 0.0), extreme))

    def h(a, m, sigma):
        a_safe = np.where(a > 0, a, 1.0)
        return np.where(a > 0, -np.expm1(-(a_safe ** (2 * m)) / (2 * sigma**2)), 0.0)

    predicted = k.T * np.maximum(h(np.abs(e0), k.m, k.sigma) - h(np.full(3, k.band), k.m, k.sigma), 0.0)
    with np.errstate(invalid="ignore"):
        within = settling <= k.T
    count = np.maximum(acc["floor_count"], 1.0)[:, None]
    return {"e0": e0, "settling_time": settling, "bound": np.broadcast_to(k.T, e0.shape), "predicted": predicted,
                "within_bound": within, "overshoot": overshoot, "iae": acc["iae"], "ise": acc["ise"], "itae": acc["itae"],
                "floor_rms": np.sqrt(acc["floor_sq"] / count), "floor_peak": acc["floor_peak"],
                "soft_outside": acc["soft_outside"], "peak_torque": acc["peak_torque"],
                "peak_wheel_speed": acc["peak_wheel_speed"], "status": status}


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
        if healthy:
            pose, omega, weights, estimate, cov, mv_prev, wd_prev = npose, nomega, nweights, est, ncov, mv, wd
        status = new_status
    acc = {"last_outside": last_outside, "e_max": e_max, "e_min": e_min, "iae": iae, "ise": ise, "itae": itae,
               "floor_sq": floor_sq, "floor_peak": floor_peak, "floor_count": floor_count, "peak_torque": peak_torque,
               "peak_wheel_speed": peak_w, "soft_outside": soft}
    state = {"pose": pose, "wheel_speed": omega, "fnn_weights": weights, "estimate": estimate, "estimate_cov": cov, "status": status}
    return e0, acc, state


def simulate_scalar(k: LoopConstants, poses, n_steps: int | None = None):
    """The same B runs one after another with Python floats; same outputs as :func:`simulate_batched`."""
    n = k.n_steps if n_steps is None else n_steps
    runs = [_run_scalar(k, p, n) for p in np.asarray(poses, float)]
    e0 = np.array([r[0] for r in runs])
    acc = {key: np.array([r[1][key] for r in runs]) for key in runs[0][1]}
    state = {key: np.array([r[2][key] for r in runs]) for key in runs[0][2]}
    return _finalize(acc, e0, state["status"], k, n), state
