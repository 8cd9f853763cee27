"""Wheel dynamics: inertia (3), plant (4) and the uncertainty term F of (38).

    M omega' + D omega + F(omega, t) = tau                                  (4)
    M = I_w I_4 + Jf^T diag(m_r, m_r, I_z) Jf                               (3)

Building M from the forward kinematics gives exactly the paper's pattern: diagonal
Y + Xi + I_w and off-diagonals -Y, Xi - Y, Y with Y = I_z R^2 / (16 L^2), Xi = m_r R^2 / 8.
**Choice** (docs/model.md §1.2): the paper's single I_omega is split into the yaw inertia I_z
(inside Y) and the wheel inertia I_w (on the diagonal), both 6.921 kg m^2 by default.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp

from ..engine.fastmath import sincos
from .kinematics import forward_jacobian


def inertia_matrix(radius, lx, ly, mass, I_z, I_w):
    """Inertia matrix M of (3): ``M = I_w I_4 + Jf^T diag(m_r, m_r, I_z) Jf`` (docs/model.md §1.2).

    Args:
      radius: wheel radius R, m.
      lx: l_x, m (Table 1; only L = l_x + l_y enters).
      ly: l_y, m.
      mass: robot mass m_r, kg.
      I_z: yaw inertia, kg m^2 (inside Y).
      I_w: wheel inertia, kg m^2 (on the diagonal).

    Returns:
      M, ``Float[Array, "4 4"]``, kg m^2, symmetric positive definite.
    """
    Jf = forward_jacobian(radius, lx, ly)
    body_inertia = jnp.stack([mass, mass, I_z])
    return I_w * jnp.eye(4, dtype=Jf.dtype) + Jf.T @ (body_inertia[:, None] * Jf)


def inertia_pattern(radius, lx, ly, mass, I_z, I_w):
    """The paper's closed form of (3), written entry by entry (used to check :func:`inertia_matrix`):
    diagonal ``Y + Xi + I_w``, off-diagonals ``-Y``, ``Xi - Y``, ``Y`` with
    ``Y = I_z R^2 / (16 L^2)`` and ``Xi = m_r R^2 / 8``.

    Args:
      radius: wheel radius R, m.
      lx: l_x, m (Table 1; only L = l_x + l_y enters).
      ly: l_y, m.
      mass: robot mass m_r, kg.
      I_z: yaw inertia, kg m^2 (inside Y).
      I_w: wheel inertia, kg m^2 (on the diagonal).

    Returns:
      M, ``Float[Array, "4 4"]``, kg m^2.
    """
    L = lx + ly
    Y = I_z * radius**2 / (16.0 * L**2)
    Xi = mass * radius**2 / 8.0
    d = Y + Xi + I_w
    return jnp.array(
        [
            [d, -Y, Xi - Y, Y],
            [-Y, d, Y, Xi - Y],
            [Xi - Y, Y, d, -Y],
            [Y, Xi - Y, -Y, d],
        ]
    )


def uncertainty_paper(wheel_speed, t):
    """Uncertainty (38), the reading chosen by default: [15 sin w1, 20 cos w2 + 0.6 t, 3 w3, 2 w4].

    Args:
      wheel_speed: omega, ``Float[Array, "4"]``, rad/s.
      t: time, s.

    Returns:
      F, ``Float[Array, "4"]``, N m.
    """
    w = wheel_speed
    return jnp.stack([15.0 * sincos(w[0])[0], 20.0 * sincos(w[1])[1] + 0.6 * t, 3.0 * w[2], 2.0 * w[3]])


def uncertainty_paper_alt(wheel_speed, t):
    """Uncertainty (38), the alternative parse: [15 sin w1, 20 cos w2 + 0.6 t^3, w3^2, w4].

    Args:
      wheel_speed: omega, ``Float[Array, "4"]``, rad/s.
      t: time, s.

    Returns:
      F, ``Float[Array, "4"]``, N m.
    """
    w = wheel_speed
    return jnp.stack([15.0 * sincos(w[0])[0], 20.0 * sincos(w[1])[1] + 0.6 * t**3, w[2] ** 2, w[3]])


def uncertainty_none(wheel_speed, t):
    """No uncertainty: F = 0.

    Args:
      wheel_speed: omega, ``Float[Array, "4"]``, rad/s.
      t: time, s.

    Returns:
      F, ``Float[Array, "4"]``, N m.
    """
    return jnp.zeros_like(wheel_speed)


UNCERTAINTY_MODELS: dict[str, Callable] = {
    "paper": uncertainty_paper,
    "paper_alt": uncertainty_paper_alt,
    "none": uncertainty_none,
}
"""The readings of (38) by the name ``plant.uncertainty`` takes."""


def resolve_uncertainty(uncertainty) -> Callable:
    """Map ``plant.uncertainty`` (a name or any jittable ``F(omega, t)``) to a function.

    Args:
      uncertainty: a name of :data:`UNCERTAINTY_MODELS` or a callable ``F(omega, t)`` returning
        ``Float[Array, "4"]`` in N m.

    Returns:
      The function ``F(omega, t)``.

    Raises:
      ValueError: an unknown name.
    """
    if callable(uncertainty):
        return uncertainty
    if uncertainty not in UNCERTAINTY_MODELS:
        raise ValueError(f"plant.uncertainty = {uncertainty!r}: allowed one of {list(UNCERTAINTY_MODELS)}")
    return UNCERTAINTY_MODELS[uncertainty]


def wheel_acceleration(wheel_speed, torque, t, inertia_inv, damping, uncertainty_fn):
    """omega' = M^-1 (tau - D omega - F(omega, t)), from (4).

    Args:
      wheel_speed: omega, ``Float[Array, "4"]``, rad/s.
      torque: tau, ``Float[Array, "4"]``, N m.
      t: time, s.
      inertia_inv: M^-1, ``Float[Array, "4 4"]``, 1/(kg m^2).
      damping: the diagonal of D, ``Float[Array, "4"]``, N m s/rad.
      uncertainty_fn: F(omega, t), N m (:func:`resolve_uncertainty`).

    Returns:
      omega', ``Float[Array, "4"]``, rad/s^2.
    """
    return inertia_inv @ (torque - damping * wheel_speed - uncertainty_fn(wheel_speed, t))
