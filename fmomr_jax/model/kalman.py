"""Kalman filter on the position feedback, equations (21)-(25).

State P = [X, Y, theta] (world frame), A = I, C = I, input the measured world-frame velocity:

    predict  P- = P + Ts V;        H- = H + Ts^2 Q                  (21), (22)
    gain     K  = H- (H- + R)^-1                                     (23)
    update   P  = P- + K (P_meas - P-);   H = (I - K) H-             (24), (25)

**Choice** (docs/model.md): B = Ts I with Q the velocity-noise covariance. Read literally
(B = I, Q unscaled), Q = diag(20) against R = diag(0.01) gives K close to 1 and the filter
passes the noise through, contradicting the paper's Figs. 13-15. The paper swaps the names:
R is the position-measurement noise. With diagonal Q, R and a diagonal start, H stays
diagonal, so each axis is a scalar filter and the state holds the diagonal of H.
The steady-state gain equals the one from the discrete algebraic Riccati equation (tested).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ..registry import register
from .components import Estimator, component, param


def predict(estimate, covariance, velocity, Q, dt):
    """(21)-(22): P- = P + Ts V, H- = H + Ts^2 Q (diagonal covariance)."""
    return estimate + dt * velocity, covariance + dt**2 * Q


def update(prior_estimate, prior_covariance, measurement, R):
    """(23)-(25): gain, corrected estimate and covariance. Returns (estimate, covariance, gain)."""
    gain = prior_covariance / (prior_covariance + R)
    estimate = prior_estimate + gain * (measurement - prior_estimate)
    covariance = (1.0 - gain) * prior_covariance
    return estimate, covariance, gain


def steady_state_gain(Q, R, dt, iterations: int = 200_000):
    """Fixed point of the gain recursion (plain Python/NumPy; for docs and checks)."""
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
    """The paper's filter (21)-(25), one scalar filter per axis; its state is the diagonal of H,
    R at t = 0. At k = 0 there is no interval to predict over: the update alone runs."""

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
