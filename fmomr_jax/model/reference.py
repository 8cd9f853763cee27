"""Reference trajectories with their derivatives; the paper's circle is (37).

Each returns ``(pose_d, pose_d_dot)``, both ``Float[Array, "3"]`` = (X_d, Y_d, theta_d) and
its time derivative, given time t and the reference parameters (radius r, rate w).

- ``circle`` (37): X_d = r sin(w t), Y_d = r cos(w t), theta_d = 0 (paper: r = w = 1).
- ``line``: X_d = w t, Y_d = r, theta_d = 0 (a straight line at speed w, offset r).
- ``figure8``: X_d = r sin(w t), Y_d = (r/2) sin(2 w t), theta_d = 0 (lemniscate of Gerono).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ..registry import register
from .components import Reference, component, param


def circle(t, radius, rate):
    """The paper's circle (37): X_d = r sin(w t), Y_d = r cos(w t), theta_d = 0.

    Args:
      t: time, s.
      radius: r, m.
      rate: w, rad/s.

    Returns:
      (pose_d, pose_d_dot): (X_d, Y_d, theta_d) in m, m, rad and its time derivative, each
      ``Float[Array, "3"]``.
    """
    s, c = jnp.sin(rate * t), jnp.cos(rate * t)
    zero = jnp.zeros_like(s)
    pose = jnp.stack([radius * s, radius * c, zero])
    rate_ = jnp.stack([radius * rate * c, -radius * rate * s, zero])
    return pose, rate_


def line(t, radius, rate):
    """A straight line: X_d = w t, Y_d = r, theta_d = 0.

    Args:
      t: time, s.
      radius: r, m.
      rate: w, the speed along X, m/s.

    Returns:
      (pose_d, pose_d_dot): (X_d, Y_d, theta_d) in m, m, rad and its time derivative, each
      ``Float[Array, "3"]``.
    """
    t = jnp.asarray(t, dtype=jnp.result_type(radius))
    zero = jnp.zeros_like(t)
    pose = jnp.stack([rate * t, radius + zero, zero])
    rate_ = jnp.stack([rate + zero, zero, zero])
    return pose, rate_


def figure8(t, radius, rate):
    """The lemniscate of Gerono: X_d = r sin(w t), Y_d = (r/2) sin(2 w t), theta_d = 0.

    Args:
      t: time, s.
      radius: r, m.
      rate: w, rad/s.

    Returns:
      (pose_d, pose_d_dot): (X_d, Y_d, theta_d) in m, m, rad and its time derivative, each
      ``Float[Array, "3"]``.
    """
    s1, c1 = jnp.sin(rate * t), jnp.cos(rate * t)
    s2, c2 = jnp.sin(2 * rate * t), jnp.cos(2 * rate * t)
    zero = jnp.zeros_like(s1)
    pose = jnp.stack([radius * s1, 0.5 * radius * s2, zero])
    rate_ = jnp.stack([radius * rate * c1, radius * rate * c2, zero])
    return pose, rate_


REFERENCES = {"circle": circle, "line": line, "figure8": figure8}
"""The three trajectories as plain functions ``f(t, radius, rate)``."""


def _radius():
    return param(low=0.0, unit="m")


def _rate():
    return param(doc="rad/s (circle, figure8) or m/s (line)")


@register("reference", "circle")
@component
class Circle(Reference):
    """The paper's circle (37): X_d = r sin(w t), Y_d = r cos(w t), theta_d = 0
    (``components.reference = "circle"``).

    Attributes:
      radius: r, m (``reference.radius``; the paper: 1).
      rate: w, rad/s (``reference.rate``; the paper: 1).
    """

    radius: Any = _radius()
    rate: Any = _rate()

    def at(self, t):
        return circle(t, self.radius, self.rate)


@register("reference", "line")
@component
class Line(Reference):
    """A straight line at speed w, offset r: X_d = w t, Y_d = r, theta_d = 0
    (``components.reference = "line"``).

    Attributes:
      radius: r, m (``reference.radius``).
      rate: w, the speed, m/s (``reference.rate``).
    """

    radius: Any = _radius()
    rate: Any = _rate()

    def at(self, t):
        return line(t, self.radius, self.rate)


@register("reference", "figure8")
@component
class Figure8(Reference):
    """The lemniscate of Gerono: X_d = r sin(w t), Y_d = (r/2) sin(2 w t), theta_d = 0
    (``components.reference = "figure8"``).

    Attributes:
      radius: r, m (``reference.radius``).
      rate: w, rad/s (``reference.rate``).
    """

    radius: Any = _radius()
    rate: Any = _rate()

    def at(self, t):
        return figure8(t, self.radius, self.rate)


REFERENCE_CLASSES = {"circle": Circle, "line": Line, "figure8": Figure8}
"""``components.reference`` -> the component the config makes, with ``[reference]`` radius, rate."""


def reference_function(params, settings):
    """``t -> (pose_d, pose_d_dot)`` of the loop: ``params.reference`` (a component), or the
    Python API's ``settings.reference = f(t, radius, rate)`` with that component's radius and
    rate.

    Args:
      params: the loop's :class:`~fmomr_jax.Params`.
      settings: its :class:`~fmomr_jax.Settings`.

    Returns:
      A function of the time t (s) returning (pose_d, pose_d_dot), each ``Float[Array, "3"]``.
    """
    if callable(settings.reference):
        r = params.reference
        return lambda t: settings.reference(t, r.radius, r.rate)
    return params.reference.at
