"""Kalman filter on the position feedback, equations (21)-(25).

State P = [X, Y, theta] (world frame), A = I, C = I, input the measured world-frame velocity:

    predict  P- = P + Ts V;        H- = H + Ts^2 Q                  (21), (22)
    gain     K  = H- (H- + R)^-1                                     (23)
    update   P  = P- + K (P_meas - P-);   H = (I - K) H-             (24), (25)

**Choice** (docs/model.md §8): B = Ts I with Q the velocity-noise covariance. Read literally
(B = I, Q unscaled), Q = diag(20) against R = diag(0.01) gives K close to 1 and the filter
passes the noise through, contradicting the paper's Figs. 13-15. The paper swaps the names:
R is the position-measurement noise. With diagonal Q, R and a diagonal start, H stays
diagonal, so each axis is a scalar filter and the state holds the diagonal of H.
The steady-state gain equals the one from the discrete algebraic Riccati equation (tested).
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax.numpy as jnp

from ..registry import register
from .components import Estimator, component, param


def predict(estimate, covariance, velocity, Q, dt):
    """The prediction (21)-(22): P- = P + Ts V, H- = H + Ts^2 Q (diagonal covariance).

    Args:
      estimate: P, the estimated pose (X, Y, theta), ``Float[Array, "3"]``, m and rad.
      covariance: the diagonal of H, ``Float[Array, "3"]``.
      velocity: V, the measured world velocity over the interval, ``Float[Array, "3"]``, m/s
        and rad/s.
      Q: the diagonal of the velocity-noise covariance, ``Float[Array, "3"]``, (m/s)^2.
      dt: the sample time Ts, s.

    Returns:
      (P-, the diagonal of H-), each ``Float[Array, "3"]``.
    """
    return estimate + dt * velocity, covariance + dt**2 * Q


def update(prior_estimate, prior_covariance, measurement, R):
    """The update (23)-(25): gain, corrected estimate and covariance.

    Args:
      prior_estimate: P-, ``Float[Array, "3"]``, m and rad.
      prior_covariance: the diagonal of H-, ``Float[Array, "3"]``.
      measurement: the measured pose P_meas, ``Float[Array, "3"]``.
      R: the diagonal of the position-noise covariance, ``Float[Array, "3"]``, m^2.

    Returns:
      (estimate P, the diagonal of H, the gain K), each ``Float[Array, "3"]``.
    """
    gain = prior_covariance / (prior_covariance + R)
    estimate = prior_estimate + gain * (measurement - prior_estimate)
    covariance = (1.0 - gain) * prior_covariance
    return estimate, covariance, gain


def steady_state_gain(Q, R, dt, iterations: int = 200_000):
    """The fixed point of the gain recursion (plain NumPy; for docs and checks): the gain the
    filter settles to, equal to the discrete algebraic Riccati solution.

    Args:
      Q: the diagonal of the velocity-noise covariance, 3 numbers, (m/s)^2.
      R: the diagonal of the position-noise covariance, 3 numbers, m^2.
      dt: the sample time Ts, s.
      iterations: the most recursion steps (it stops once H no longer changes).

    Returns:
      The steady gain per axis, a NumPy array of 3 (0.0437 each for Table 3 at Ts = 1 ms).
    """
    import numpy as np

    Qd = np.asarray(Q, float) * dt**2
    R = np.asarray(R, float)
    H = R.copy()
    for _ in range(iterations):
        prior = H + Qd
        gain = prior / (prior + R)
        new = (1 - gain) * prior
        if np.allclose(new, H, rtol=1e-15, atol=0):
            break
        H = new
    return gain


@register("estimator", "kalman")
@component
class KalmanFilter(Estimator):
    """The paper's filter (21)-(25), one scalar filter per axis (docs/model.md §8); its state is
    the diagonal of H, ``Float[Array, "3"]``, R at t = 0. At k = 0 there is no interval to
    predict over: the update alone runs. ``components.estimator = "kalman"`` makes it from the
    config's ``[filter]`` section."""

    config_section: ClassVar[str] = "filter"  # the config's [filter]

    Q: Any = param(low=0.0, size=3, doc="diagonal, positive definite")
    R: Any = param(low=0.0, size=3, doc="diagonal, positive definite")

    def init(self, pose, dtype):
        return jnp.asarray(self.R, dtype)

    def estimate(self, state, last_estimate, measured, velocity, first, context):
        velocity = jnp.where(first, jnp.zeros_like(velocity), velocity)
        prior, prior_cov = predict(last_estimate, state, velocity, self.Q, context.dt)
        prior_cov = jnp.where(first, state, prior_cov)
        estimate, covariance, gain = update(prior, prior_cov, measured, self.R)
        return estimate, covariance, gain
