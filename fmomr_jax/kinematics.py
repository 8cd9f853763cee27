"""Mecanum-wheel kinematics, equations (1) and (2) of Qin et al. (2023).

Wheel order: 1 front-left, 2 front-right, 3 rear-right, 4 rear-left. Body twist
``v = (v_x, v_y, w_z)`` in the robot frame; world pose ``(X, Y, theta)``.
"""

from __future__ import annotations

import jax.numpy as jnp


def inverse_jacobian(radius, lx, ly):
    """Inverse kinematics (1): ``omega = J v`` with

    J = (1/R) [[1, -1, -L], [1, 1, L], [1, -1, L], [1, 1, -L]],  L = l_x + l_y.

    Returns ``Float[Array, "4 3"]``.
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

    It is the exact left inverse of (1): ``Jf J = I_3``. Returns ``Float[Array, "3 4"]``.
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


def body_to_world(theta, body_twist):
    """World-frame pose rate from a body twist (Sec. 2.1):

    X' = cos(th) v_x - sin(th) v_y,  Y' = sin(th) v_x + cos(th) v_y,  th' = w_z.
    """
    c, s = jnp.cos(theta), jnp.sin(theta)
    vx, vy, wz = body_twist[..., 0], body_twist[..., 1], body_twist[..., 2]
    return jnp.stack([c * vx - s * vy, s * vx + c * vy, wz], axis=-1)


def world_to_body(theta, world_vector):
    """Rotate a world-frame planar vector ``(a_X, a_Y)`` into the body frame: Rot(th)^T a."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    ax, ay = world_vector[..., 0], world_vector[..., 1]
    return jnp.stack([c * ax + s * ay, -s * ax + c * ay], axis=-1)


def wrap_angle(angle):
    """Wrap an angle to (-pi, pi]."""
    return jnp.arctan2(jnp.sin(angle), jnp.cos(angle))
