"""The model: the robot and its controller, equation by equation, as components.

- :mod:`~fmomr_jax.model.components`: the component interfaces a user implements (outer and
  inner laws, compensator, estimator, reference, sensor, plant, disturbance, actuator) and
  :func:`~fmomr_jax.model.components.component`, :func:`~fmomr_jax.model.components.param`;
- :mod:`~fmomr_jax.model.kinematics` (1)-(2) and :mod:`~fmomr_jax.model.dynamics` (3)-(4), (38);
- :mod:`~fmomr_jax.model.plant`: the plant over one sample (RK4 of (4), or kinematic);
- :mod:`~fmomr_jax.model.reference`: the trajectories (37), line, figure 8;
- :mod:`~fmomr_jax.model.predefined_time`: the predefined-time functions (the paper's h, the
  arctangent family) and their exact sampled step;
- :mod:`~fmomr_jax.model.controllers`: the laws (11), (20) and the baselines;
- :mod:`~fmomr_jax.model.fuzzy`: the T1FNN (16)-(19);
- :mod:`~fmomr_jax.model.kalman`: the Kalman filter (21)-(25);
- :mod:`~fmomr_jax.model.sensor`: the measurement noise, and the noise with a latency;
- :mod:`~fmomr_jax.model.actuator`: the one-sample computation delay.

The model imports nothing above it but :mod:`fmomr_jax.engine.fastmath` (a leaf of
vectorised kernels) and the registry it registers its components in.
"""
