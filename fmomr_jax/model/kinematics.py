"""Mecanum-wheel kinematics, equations (1) and (2) of Qin et al. (2023).

Wheel order: 1 front-left, 2 front-right, 3 rear-right, 4 rear-left. Body twist
``v = (v_x, v_y, w_z)`` in the robot frame; world pose ``(X, Y, theta)``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..engine.fastmath import sincos


def inverse_jacobian(radius, lx, ly):
    """Inverse kinematics (1): ``omega = J v`` with

    J = (1/R) [[1, -1, -L], [1, 1, L], [1, -1, L], [1, 1, -L]],  L = l_x + l_y.

    Args:
      radius: wheel radius R, m (``robot.radius``).
      lx: l_x, m, one of the two half-distances of the wheel layout (Table 1: 0.16 m); only
        the sum L = l_x + l_y enters.
      ly: l_y, m, the other half-distance (Table 1: 0.12 m).

    Returns:
      J, ``Float[Array, "4 3"]``: rows are wheels 1-4 (front-left, front-right, rear-right,
      rear-left), columns the body twist (v_x m/s, v_y m/s, w_z rad/s); ``J @ v`` is in rad/s.
    """
    L = lx + ly
    one = jnp.ones_like(L)
    J = jnp.stack(
        [
            jnp.stack([one, -one, -L]),
            jnp.stack([one, one, L]),
            jnp.stack([one, -one, L]),
            jnp.stack([one, one, -L]),
        ]
    )
    return J / radius


def forward_jacobian(radius, lx, ly):
    """Forward kinematics (2): ``v = Jf omega`` with

    Jf = (R/4) [[1, 1, 1, 1], [-1, 1, -1, 1], [-1/L, 1/L, 1/L, -1/L]].

    It is the exact left inverse of (1): ``Jf J = I_3``.

    Args:
      radius: wheel radius R, m.
      lx: l_x, m.
      ly: l_y, m.

    Returns:
      Jf, ``Float[Array, "3 4"]``: the body twist (v_x, v_y, w_z) in m/s, m/s, rad/s from the
      four wheel speeds in rad/s.
    """
    L = lx + ly
    one = jnp.ones_like(L)
    Jf = jnp.stack(
        [
            jnp.stack([one, one, one, one]),
            jnp.stack([-one, one, -one, one]),
            jnp.stack([-one / L, one / L, one / L, -one / L]),
        ]
    )
    return Jf * (radius / 4.0)


def rotate_to_world(sin, cos, body_twist):
    """World-frame pose rate from a body twist (Sec. 2.1), heading given by its (sin, cos):

    X' = cos(th) v_x - sin(th) v_y,  Y' = sin(th) v_x + cos(th) v_y,  th' = w_z.

    Args:
      sin: sin(theta) of the heading, a scalar or an array broadcasting with ``body_twist[0]``.
      cos: cos(theta), the same shape.
      body_twist: (v_x, v_y, w_z) along the first axis, ``Float[Array, "3 ..."]``, m/s and rad/s.

    Returns:
      (X', Y', theta'), ``Float[Array, "3 ..."]``, m/s and rad/s.
    """
    v = body_twist
    return jnp.stack([cos * v[0] - sin * v[1], sin * v[0] + cos * v[1], v[2]])


def rotate_to_body(sin, cos, world_vector):
    """A world-frame planar vector ``(a_X, a_Y)`` in the body frame: Rot(th)^T a.

    Args:
      sin: sin(theta) of the heading.
      cos: cos(theta).
      world_vector: ``(a_X, a_Y, ...)`` along the first axis (entries past the second ignored),
        in any unit.

    Returns:
      The body-frame components ``Float[Array, "2 ..."]``, in the unit of ``world_vector``.
    """
    a = world_vector
    return jnp.stack([cos * a[0] + sin * a[1], -sin * a[0] + cos * a[1]])


def body_to_world(theta, body_twist):
    """:func:`rotate_to_world` at heading ``theta``.

    Args:
      theta: heading, rad.
      body_twist: (v_x, v_y, w_z), ``Float[Array, "3 ..."]``, m/s and rad/s.

    Returns:
      (X', Y', theta'), ``Float[Array, "3 ..."]``.
    """
    return rotate_to_world(*sincos(theta), body_twist)


def world_to_body(theta, world_vector):
    """:func:`rotate_to_body` at heading ``theta``.

    Args:
      theta: heading, rad.
      world_vector: ``(a_X, a_Y, ...)`` along the first axis.

    Returns:
      The body-frame components, ``Float[Array, "2 ..."]``.
    """
    return rotate_to_body(*sincos(theta), world_vector)


# 2 pi in two parts: the product turns * 2 pi keeps ~1e-16 rad for hundreds of turns.
_TWO_PI_HI, _TWO_PI_LO = 6.28318530717958623200e00, 2.44929359829470635445e-16


def wrap_angle(angle):
    """Wrap an angle to (-pi, pi]: angle - 2 pi round(angle / 2 pi), 2 pi in two parts.

    Equal to atan2(sin, cos) to rounding (tested), without its three transcendental calls (on
    CPU each is a scalar library call in float64). An odd multiple of pi goes to +pi.

    Args:
      angle: any array of angles, rad.

    Returns:
      The angles in (-pi, pi], the shape of ``angle``.
    """
    turns = jnp.round(angle * (1.0 / (2.0 * np.pi)))
    wrapped = (angle - turns * _TWO_PI_HI) - turns * _TWO_PI_LO
    return jnp.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)
