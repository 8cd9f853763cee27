"""The sampled closed loop: one jitted entry point, one ``lax.scan`` over samples.

Each sample k (t_k = k Ts), in order:
1. measure the position and velocity (the sensor: noise if enabled, a latency if it has one) and estimate the pose
   (the Kalman filter (21)-(25), or none: the measured pose is fed back);
2. outer law (11) -> commanded twist (twist limit) -> omega_d = J v (1) (wheel-speed limit);
3. inner law (20) with omega_d' the backward difference over one sample (zero at k = 0)
   (**Choice**) and the compensator's term (the T1FNN (16)-(18)) -> torque (torque limit);
   the actuator, when there is one, turns this command into what is applied (a computation
   delay: docs/model.md §9.1), held over the sample;
4. the compensator's adaptation (19), once per sample;
5. the plant over the sample, inputs held: (4) integrated by RK4 with ``settings.substeps``
   substeps (``DynamicPlant``), the kinematic plant, or a user's;
6. divergence check: a run whose new state is non-finite or beyond the thresholds keeps its
   last healthy state from then on (frozen), so it never spreads NaN through a batch.
Metrics (``metrics.py``) are folded into the carry from the true error at t_k.

The parts are the components ``params`` holds (``reference``, ``sensor``, ``estimator``,
``outer``, ``inner``, ``compensator``, ``plant``, ``disturbance``, ``actuator``): the paper's, which the config
makes from its ``[components]`` (``components.controller``, ``components.plant``, ...), or a user's.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import threading
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..errors import ComponentError
from ..model.components import Actuation, InnerInputs, PlantInputs, Sensor, describe
from ..model.controllers import LoopContext, add_coupling, saturate
from ..model.dynamics import inertia_matrix
from ..model.kinematics import forward_jacobian, inverse_jacobian, rotate_to_body, rotate_to_world, wrap_angle
from ..model.reference import reference_function
from ..params import Params, Settings, cast
from ..process import require_dtype
from ..validation import check_params
from . import metrics
from .fastmath import materialise, matvec, max_abs, sincos, sincos_at


class LoopState(NamedTuple):
    """What changes from sample to sample (parameters live in :class:`Params`); a pytree, the
    scan's carry (with a leading batch axis in a batch)."""

    pose: Any
    """The true world pose (X, Y, theta), ``Float[Array, "3"]``, m and rad."""
    wheel_speed: Any
    """The true wheel speeds omega, ``Float[Array, "4"]``, rad/s."""
    compensator: Any
    """The compensator's state (the T1FNN's weights theta of (19), ``Float[Array, "K 4"]``);
    None without one."""
    estimate: Any
    """The pose fed back, ``Float[Array, "3"]``: the estimator's estimate, else the measured pose."""
    estimator: Any
    """The estimator's state (the Kalman filter's diagonal of H, ``Float[Array, "3"]``); None
    without one."""
    measured_velocity: Any
    """The world velocity measured at the last sample (t_{k-1}), ``Float[Array, "3"]``."""
    wheel_speed_d_prev: Any
    """omega_d of the last sample, ``Float[Array, "4"]``, rad/s."""
    status: Any
    """The run's :class:`~fmomr_jax.Status` code, ``Int[Array, ""]``."""
    actuator: Any = None
    """The actuator's state (:class:`~fmomr_jax.OneSampleDelay`: the command waiting to be
    applied, an :class:`~fmomr_jax.Actuation`); None without an actuator or for a stateless one."""
    sensor: Any = None
    """The sensor's state (:class:`~fmomr_jax.model.sensor.DelayedGaussianNoise`: its ring buffer
    of past samples, ``Float[Array, "N 6"]``); None for a stateless sensor (the paper's)."""


class SimulationResult(NamedTuple):
    """What :func:`simulate` and :func:`~fmomr_jax.simulate_batch` return (a pytree).

    ``metrics`` (docs/model.md §11), per axis (x, y, theta) ``Float[Array, "3"]`` unless noted,
    each with a leading batch axis in a batch:

    - ``e0``: the initial body-frame error, m, m, rad;
    - ``settling_time``: the first sample time after which |e| stays within ``settings.band``,
      s; NaN if never (or for a failed run);
    - ``bound``: the outer law's settling bound T, s; ``predicted``: its band-entry time t_b(e0),
      s; ``within_bound``: settled by T (bool);
    - ``overshoot``: the largest excursion opposite in sign to e0;
    - ``iae``, ``ise``, ``itae``: the error integrals (rectangle rule);
    - ``floor_rms``, ``floor_peak``: rms and peak of |e| over the last second;
    - ``soft_outside``: the smooth time spent outside the band, s (the tuner's);
    - ``peak_torque`` (N m), ``peak_wheel_speed`` (rad/s): scalars over the four wheels;
    - ``mean_torque`` (N m): the mean over samples of the wheels' mean |tau|; ``torque_variation``
      (N m/s): the torque's total variation per second (its chattering), averaged over the wheels;
    - ``status``: the :class:`~fmomr_jax.Status` code, an int32 scalar.

    ``series`` (with ``settings.record``): arrays over the samples, leading axis ``steps``:
    ``t``, ``pose``, ``pose_d``, ``error``, ``error_feedback``, ``measured``, ``estimate``,
    ``kalman_gain``, ``twist``, ``wheel_speed``, ``wheel_speed_d``, ``wheel_error``, ``torque``,
    ``network_term``, ``uncertainty``, ``alive``, ``healthy``. ``torque``, ``twist`` and
    ``wheel_speed_d`` are the actuation the plant receives: the command after the limits, or
    with an actuator (``params.actuator``) what it applies, and then ``command_torque``,
    ``command_twist`` and ``command_wheel_speed_d`` are the command the controller computed
    (``wheel_error`` is always against the computed omega_d). ``peak_torque`` is over the
    applied torque, what acts on the wheels.
    """

    metrics: dict
    """Per-run metrics (above); a leading batch axis when batched."""
    series: dict | None
    """The time series over the samples when ``settings.record``, else None."""
    final_state: LoopState
    """The :class:`LoopState` after the last sample."""

    def to_dataframe(self, params=None):
        """A pandas DataFrame, one row per run: the batched inputs of ``params`` (when given),
        the metrics (``settling_time.x`` ..., as the sweep tables name them) and the status by
        name. See :func:`fmomr_jax.engine.results.to_dataframe`; needs pandas (the ``pandas``
        extra).

        Args:
          params: the batched :class:`~fmomr_jax.Params` the result came from, to add its
            batched fields as columns (``outer.T_y``, ``initial.pose.x`` ...); None: metrics only.

        Returns:
          A ``pandas.DataFrame``.
        """
        from .results import to_dataframe

        return to_dataframe(self, params)

    def plot(self, ax=None):
        """A batch: settling time against |e0| per axis, each axis's bound T marked. One run
        recorded with ``settings.record``: its errors over time.
        See :func:`fmomr_jax.engine.results.plot_result`.

        Args:
          ax: the matplotlib axes to draw on; None: a new figure.

        Returns:
          The matplotlib axes.
        """
        from .results import plot_result

        return plot_result(self, ax)


class _Derived(NamedTuple):
    """Per-run constants computed once, outside the scan."""

    J: Any
    Jf: Any
    inertia: Any
    inertia_inv: Any
    bound: Any  # Float[Array, "3"]: the outer law's settling bound T per axis


def tracking_error(pose, pose_d):
    """True body-frame error (e_x, e_y, e_th): Rot(th)^T (P_d - P), wrap(th_d - th) (docs/model.md §5).

    Args:
      pose: the world pose (X, Y, theta), ``Float[Array, "3"]``, m and rad.
      pose_d: the reference pose (X_d, Y_d, theta_d), ``Float[Array, "3"]``.

    Returns:
      (e_x, e_y, e_theta), ``Float[Array, "3"]``, m, m, rad (e_theta in (-pi, pi]).
    """
    sin, cos = sincos(pose[2])
    return _tracking_error(sin, cos, pose, pose_d)


def _tracking_error(sin, cos, pose, pose_d):
    e_xy = rotate_to_body(sin, cos, pose_d[:2] - pose[:2])
    return jnp.concatenate([e_xy, wrap_angle(pose_d[2] - pose[2])[None]])


def _derive(params: Params) -> _Derived:
    r = params.robot
    M = inertia_matrix(r.radius, r.lx, r.ly, r.mass, r.I_z, r.I_w)
    return _Derived(
        J=inverse_jacobian(r.radius, r.lx, r.ly),
        Jf=forward_jacobian(r.radius, r.lx, r.ly),
        inertia=M,
        inertia_inv=jnp.linalg.inv(M),
        bound=settling_bound(params),
    )


def settling_bound(params: Params):
    """The settling bound T per axis that the metrics verify: the outer law's, ``Float[Array, "3"]``."""
    return jnp.asarray(params.outer.settling_bound(), params.initial.pose.dtype)


def plant_load(params: Params):
    """The torque F(omega, t) on the wheels: the plant's own forces (the uncertainty of (4)),
    plus the :class:`~fmomr_jax.model.components.Disturbance` when there is one."""
    forces = params.plant.forces
    if params.disturbance is None:
        return forces
    disturbance = params.disturbance
    return lambda omega, t: forces(omega, t) + disturbance.torque(omega, t)


def initial_state(params: Params) -> LoopState:
    p0 = params.initial.pose
    w0 = params.initial.wheel_speed
    dtype = p0.dtype
    return LoopState(
        pose=p0,
        wheel_speed=w0,
        compensator=None if params.compensator is None else params.compensator.init(dtype),
        estimate=p0,
        estimator=None if params.estimator is None else params.estimator.init(p0, dtype),
        measured_velocity=jnp.zeros(3, dtype),
        wheel_speed_d_prev=jnp.zeros(4, dtype),
        status=jnp.asarray(metrics.STATUS_OK, jnp.int32),
        actuator=None if params.actuator is None else params.actuator.init(dtype),
        sensor=params.sensor.init(p0, dtype),
    )


def _step(params: Params, derived: _Derived, settings: Settings, state: LoopState, k):
    """One sample of the closed loop. Returns (new state, samples to record/fold)."""
    dt = settings.dt
    dtype = state.pose.dtype
    t = k.astype(dtype) * dt
    lim = params.limits
    reference = reference_function(params, settings)
    pose_d, pose_d_dot = reference(t)

    # 1. Measurement (the sensor: noise) and estimate (the filter).
    context = LoopContext(dt, settings.discretization, params.predefined_time, settings.substeps, k, t)
    # World velocity from the wheel speeds: twist (2) -> world frame with the estimated heading.
    sin_est, cos_est = sincos_at(state.estimate[2], k)
    velocity = rotate_to_world(sin_est, cos_est, matvec(derived.Jf, state.wheel_speed))
    measured, measured_velocity, sensor = params.sensor.observe(state.sensor, state.pose, velocity, k, context)
    if params.estimator is not None:
        # **Choice**: the prediction over [t_{k-1}, t_k] uses the mean of the velocities measured
        # at both ends (trapezoid, exact for the wheel-speed ramp under a held torque). A
        # one-sided velocity lags a sample behind the fast exact-flow transient, and the filter's
        # lag then destabilises the loop from the paper's own start.
        # The kinematic plant moves with a twist held over the sample, so there the velocity at
        # the end of the interval is exact.
        span = measured_velocity if params.plant.holds_twist else 0.5 * (state.measured_velocity + measured_velocity)
        estimate, estimator, gain = params.estimator.estimate(state.estimator, state.estimate, measured, span,
                                                              k == 0, context)
    else:
        estimate, estimator, gain = measured, None, jnp.ones(3, dtype)
    feedback = estimate

    # 2. Outer loop (11).
    sin_fb, cos_fb = sincos_at(feedback[2], k)
    error_fb = _tracking_error(sin_fb, cos_fb, feedback, pose_d)
    feedforward = jnp.concatenate([rotate_to_body(sin_fb, cos_fb, pose_d_dot[:2]), pose_d_dot[2:]])
    twist = params.outer.twist(error_fb, feedforward, context)
    twist = add_coupling(twist, error_fb) if settings.coupling else twist
    twist = saturate(twist, lim.twist, settings.saturation)
    wheel_speed_d = saturate(matvec(derived.J, twist), lim.wheel_speed, settings.saturation)
    twist, wheel_speed_d = materialise((twist, wheel_speed_d), k)

    # 3. Inner loop (20) with the network term (16)-(18).
    wheel_speed_d_dot = jnp.where(k == 0, jnp.zeros_like(wheel_speed_d),
                                  (wheel_speed_d - state.wheel_speed_d_prev) / dt)
    wheel_error = wheel_speed_d - state.wheel_speed
    # The compensator's term at t_k and its state after the sample's adaptation (19) (4. below).
    if params.compensator is None:
        network_term, compensator = jnp.zeros_like(wheel_error), None
    else:
        network_term, compensator = params.compensator.compensate(state.compensator, state.wheel_speed,
                                                                  wheel_error, context)
    torque = params.inner.torque(InnerInputs(wheel_error, state.wheel_speed, wheel_speed_d_dot, network_term,
                                             derived.inertia, params.robot.damping), context)
    torque = saturate(torque, lim.torque, settings.saturation)
    torque = materialise(torque, k)
    # The actuator: what the plant receives over the sample (a computation delay: the command
    # of the last sample). omega_d' and e_w above stay those of the computed omega_d.
    command = Actuation(torque, twist, wheel_speed_d)
    if params.actuator is None:
        applied, actuator = command, None
    else:
        applied, actuator = params.actuator.apply(state.actuator, command, context)

    # 5. Plant over the sample, inputs held (the plant component: (4) by RK4, or kinematic).
    # The heading's sine and cosine at t_k serve both the first RK4 stage and the recorded
    # error (each sincos_at is a kernel of its own).
    load = plant_load(params)
    sincos_now = sincos_at(state.pose[2], k)
    pose, wheel_speed = params.plant.advance(
        state.pose, state.wheel_speed,
        PlantInputs(applied.torque, applied.twist, applied.wheel_speed_d, t, sincos_now, params.robot, derived.Jf,
                    derived.inertia_inv, load),
        context)

    # 6. Divergence: flag and freeze.
    candidate = LoopState(pose, wheel_speed, compensator, estimate, estimator, measured_velocity,
                          wheel_speed_d, state.status, actuator=actuator, sensor=sensor)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(candidate)]))
    pose_d_next, _ = reference(t + dt)
    beyond = (max_abs(pose[:2] - pose_d_next[:2]) > settings.divergence_position) | (
        max_abs(wheel_speed) > settings.divergence_wheel_speed
    )
    alive = state.status == metrics.STATUS_OK
    new_status = jnp.where(
        ~alive, state.status,
        jnp.where(~finite, metrics.STATUS_NONFINITE, jnp.where(beyond, metrics.STATUS_DIVERGED, metrics.STATUS_OK)),
    ).astype(jnp.int32)
    healthy = new_status == metrics.STATUS_OK
    new_state = jax.tree_util.tree_map(lambda new, old: jnp.where(healthy, new, old), candidate, state)
    new_state = new_state._replace(status=new_status)

    sample = {
        "t": t,
        "pose": state.pose,
        "pose_d": pose_d,
        "error": _tracking_error(sincos_now[0], sincos_now[1], state.pose, pose_d),
        "error_feedback": error_fb,
        "measured": measured,
        "estimate": estimate,
        "kalman_gain": gain,
        "twist": applied.twist,
        "wheel_speed": state.wheel_speed,
        "wheel_speed_d": applied.wheel_speed_d,
        "wheel_error": wheel_error,
        "torque": applied.torque,
        "network_term": network_term,
        "uncertainty": load(state.wheel_speed, t),
        "alive": alive,
        "healthy": healthy,
    }
    if params.actuator is not None:
        sample.update(command_torque=torque, command_twist=twist, command_wheel_speed_d=wheel_speed_d)
    return new_state, sample


def _first_line(err: Exception) -> str:
    """The first line of an error's message (JAX's run to a paragraph): the one line a user sees."""
    lines = str(err).strip().splitlines()
    return lines[0] if lines else ""


def _name_of(fn) -> str:
    return getattr(fn, "__qualname__", None) or type(fn).__name__


def _shapes(out):
    leaves = out if isinstance(out, tuple) else (out,)
    return ", ".join(f"{o.dtype}{list(o.shape)}" if hasattr(o, "shape") else type(o).__name__ for o in leaves)


def _pair(out, dtype, names: str):
    """Two (3,) arrays stacked, for the shape check; else the error saying what came back."""
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"it returned {_shapes(out)}: expected ({names}), two arrays {jnp.dtype(dtype)}[3]")
    return jnp.stack(out)


def _same_state(state, new, init: str):
    """A component's next state has its first state's shapes and dtypes (the scan's carry)."""
    shapes = [jax.tree_util.tree_map(lambda a: (jnp.shape(a), jnp.result_type(a)), x) for x in (state, new)]
    if shapes[0] != shapes[1]:
        raise ValueError(f"the next state has shapes {shapes[1]}: expected {init}'s, {shapes[0]}")


def check_components(params: Params, settings: Settings, dtype) -> None:
    """Each user component's outputs have the shape and dtype the loop expects; if not, one
    :class:`~fmomr_jax.errors.ComponentError` (a TypeError and a ConfigError: exit status 2 from
    the command line) names the component, the method, what it returned and what was expected,
    at trace time, before anything compiles. The predefined-time function is checked first,
    then the components in the order the loop calls them."""
    context = LoopContext(settings.dt, settings.discretization, params.predefined_time, settings.substeps,
                          t=jnp.zeros((), dtype))
    v3, v4 = jax.ShapeDtypeStruct((3,), dtype), jax.ShapeDtypeStruct((4,), dtype)
    scalar = jax.ShapeDtypeStruct((), dtype)
    calls: list[tuple[str, Any, str, Callable, tuple, tuple]] = []
    for kind, what in (("outer", "an outer law"), ("inner", "an inner law"), ("plant", "a plant")):
        if getattr(params, kind) is None:
            raise ComponentError(f"params.{kind} is None: allowed {what} (build params with load_config, or "
                                 f"give a component: fmomr_jax.model.components)")
    # The predefined-time function first: the laws call it, so a g that breaks its contract is
    # named as itself, not as the law that called it (the order a user reads the loop in).
    if params.predefined_time is not None:
        checks = []
        if not getattr(params.predefined_time, "time_varying", False):  # a law of time has no g
            checks += [("loop(0).g(r)", lambda f, r: f.loop(0).g(r)),
                       ("loop(0).g_inverse(y)", lambda f, r: f.loop(0).g_inverse(r))]
        checks += [("loop(0).rate(e, T, context)", lambda f, e: f.loop(0).rate(e, jnp.ones((), dtype), context))]
        for what, fn in checks:
            calls.append(("predefined_time", params.predefined_time, what, fn, (scalar,), ()))
    k0 = jnp.zeros((), jnp.int32)
    if type(params.sensor).observe is Sensor.observe:  # a stateless sensor: its measure
        calls.append(("sensor", params.sensor, "measure(pose, velocity, k, context)",
                      lambda part, p, v: _pair(part.measure(p, v, k0, context), dtype,
                                               "measured pose, measured velocity"), (v3, v3), (2, 3)))
    else:
        def observe(part, p, v):
            state = part.init(p, dtype)
            out = part.observe(state, p, v, k0, context._replace(k=k0))
            if not (isinstance(out, tuple) and len(out) == 3):
                raise ValueError(f"it returned {_shapes(out)}: expected (measured pose, measured velocity, "
                                 f"next state)")
            _same_state(state, out[2], "init(pose, dtype)")
            return _pair(out[:2], dtype, "measured pose, measured velocity")
        calls.append(("sensor", params.sensor, "observe(state, pose, velocity, k, context)", observe, (v3, v3),
                      (2, 3)))
    if not callable(settings.reference):
        calls.append(("reference", params.reference, "at(t)",
                      lambda part, t: _pair(part.at(t), dtype, "pose_d, pose_d_dot"), (scalar,), (2, 3)))
    inputs = InnerInputs(v4, v4, v4, v4, jax.ShapeDtypeStruct((4, 4), dtype), v4)
    calls += [("outer", params.outer, "twist(error, feedforward, context)",
               lambda law, e, f: law.twist(e, f, context), (v3, v3), (3,)),
              ("outer", params.outer, "settling_bound()", lambda law: law.settling_bound(), (), (3,)),
              ("inner", params.inner, "torque(inputs, context)", lambda law, i: law.torque(i, context), (inputs,), (4,))]
    if params.compensator is not None:
        def compensate(part, w, e):
            state = part.init(dtype)
            term, new = part.compensate(state, w, e, context)
            _same_state(state, new, "init(dtype)")
            return term
        calls.append(("compensator", params.compensator, "compensate(state, wheel_speed, wheel_error, context)",
                      compensate, (v4, v4), (4,)))
    if params.estimator is not None:
        def estimate(part, p, m, v):
            state = part.init(p, dtype)
            out, new, gain = part.estimate(state, p, m, v, jnp.asarray(True), context)
            _same_state(state, new, "init(pose, dtype)")
            if jnp.shape(gain) != (3,):
                raise ValueError(f"the gain has shape {jnp.shape(gain)}: expected (3,)")
            return out
        calls.append(("estimator", params.estimator,
                      "estimate(state, last_estimate, measured, velocity, first, context)", estimate, (v3, v3, v3), (3,)))
    def advance(part, p, w, tau, v, wd, t):
        sin_cos = (jnp.zeros((), dtype), jnp.ones((), dtype))
        inputs = PlantInputs(tau, v, wd, t, sin_cos, params.robot, jnp.zeros((3, 4), dtype), jnp.eye(4, dtype=dtype),
                             part.forces)
        out = part.advance(p, w, inputs, context._replace(k=jnp.zeros((), jnp.int32)))
        if not (isinstance(out, tuple) and len(out) == 2 and jnp.shape(out[1]) == (4,)
                and jnp.result_type(out[1]) == jnp.dtype(dtype)):
            raise ValueError(f"it returned {_shapes(out)}: expected (pose, wheel_speed), {jnp.dtype(dtype)}[3] "
                             f"and {jnp.dtype(dtype)}[4]")
        return out[0]
    calls += [("plant", params.plant, "forces(wheel_speed, t)", lambda part, w, t: part.forces(w, t), (v4, scalar), (4,)),
              ("plant", params.plant, "advance(pose, wheel_speed, inputs, context)", advance,
               (v3, v4, v4, v3, v4, scalar), (3,))]
    if params.disturbance is not None:
        calls.append(("disturbance", params.disturbance, "torque(wheel_speed, t)",
                      lambda d, w, t: d.torque(w, t), (v4, scalar), (4,)))
    if params.actuator is not None:
        def apply(part, tau, v, wd):
            state = part.init(dtype)
            out = part.apply(state, Actuation(tau, v, wd), context._replace(k=k0))
            if not (isinstance(out, tuple) and len(out) == 2):
                raise ValueError(f"it returned {_shapes(out)}: expected (applied Actuation, next state)")
            applied, new = out
            _same_state(state, new, "init(dtype)")
            fields = tuple(applied) if isinstance(applied, tuple) else (applied,)
            d = jnp.dtype(dtype)
            if not (len(fields) == 3 and [jnp.shape(a) for a in fields] == [(4,), (3,), (4,)]
                    and all(jnp.result_type(a) == d for a in fields)):
                raise ValueError(f"the applied actuation is ({_shapes(fields)}): expected Actuation(torque, twist, "
                                 f"wheel_speed_d), {d}[4], {d}[3] and {d}[4]")
            return jnp.concatenate(fields)
        calls.append(("actuator", params.actuator, "apply(state, command, context)", apply, (v4, v3, v4), (11,)))
    for kind, part, what, call, args, shape in calls:
        name = f"components.{kind} = {describe(type(part))}"
        try:
            out = jax.eval_shape(call, part, *args)
        except Exception as err:  # noqa: BLE001 - the user's code: say whose it is
            raise ComponentError(f"{name}: {what} failed: {type(err).__name__}: {_first_line(err)}") from err
        if not (hasattr(out, "shape") and tuple(out.shape) == shape and out.dtype == jnp.dtype(dtype)):
            raise ComponentError(f"{name}: {what} returned {_shapes(out)}: expected {jnp.dtype(dtype)}{list(shape)}")


# The structures check_user_models passed: (the params' tree, its leaves' shapes and dtypes, the
# settings it reads, the dtype). The check sees shapes only, so a structure that passed passes
# again; a loop traced again (the read check, the compiled block, its gradient) is checked once.
_CHECKED: collections.OrderedDict = collections.OrderedDict()
_CHECKED_SIZE = 256
_CHECKED_LOCK = threading.Lock()


def _structure(params: Params, settings: Settings, dtype):
    """The key of ``params`` under ``settings`` in :data:`_CHECKED`, or None if it has no hash."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    read = (settings.dt, settings.discretization, settings.substeps, settings.reference)  # the context's
    key = (treedef, tuple((jnp.shape(x), str(jnp.result_type(x))) for x in leaves), read, str(jnp.dtype(dtype)))
    try:
        hash(key)
    except TypeError:  # a setting or a component option that cannot be hashed: check every time
        return None
    return key


def check_user_models(params: Params, settings: Settings, dtype) -> None:
    """A reference or uncertainty model the user passed as a callable (``Settings(reference=f)``,
    ``DynamicPlant(uncertainty=F)``) must return what the loop expects, and so must every
    component (:func:`check_components`); if not, one error names the setting, the function,
    what it returned and what was expected, at trace time (before XLA sees anything). Shapes
    only: nothing is computed, and a structure that passed is not checked again."""
    key = _structure(params, settings, dtype)
    if key is not None and key in _CHECKED:
        return
    _check_user_models(params, settings, dtype)
    if key is not None:
        with _CHECKED_LOCK:
            _CHECKED[key] = None
            while len(_CHECKED) > _CHECKED_SIZE:
                _CHECKED.popitem(last=False)


def _check_user_models(params: Params, settings: Settings, dtype) -> None:

    uncertainty = getattr(params.plant, "uncertainty", None)

    def show(pairs):
        return ", ".join(f"{d}{list(s)}" for s, d in pairs)

    def check(setting, fn, out, expected, where="settings"):
        got = [(tuple(o.shape), str(o.dtype)) for o in (out if isinstance(out, tuple) else (out,))]
        want = [(shape, str(jnp.dtype(dtype))) for shape in expected]
        if got != want:
            raise ComponentError(f"{where}.{setting} = {_name_of(fn)} returned ({show(got)}): expected "
                                 f"({show(want)})")

    t = jnp.zeros((), dtype)
    if callable(settings.reference):
        try:
            out = jax.eval_shape(settings.reference, t, params.reference.radius, params.reference.rate)
        except Exception as err:  # noqa: BLE001 - the user's code: say whose it is
            raise ComponentError(f"settings.reference = {_name_of(settings.reference)} failed on (t, radius, rate): "
                                 f"{type(err).__name__}: {_first_line(err)}") from err
        if not (isinstance(out, tuple) and len(out) == 2):
            what = (f"one array {out.dtype}{list(out.shape)}" if hasattr(out, "shape")
                    else type(out).__name__)
            raise ComponentError(f"settings.reference = {_name_of(settings.reference)} returned {what}: "
                                 f"expected (pose_d, pose_d_dot), two arrays {jnp.dtype(dtype)}[3]")
        check("reference", settings.reference, out, [(3,), (3,)])
    if callable(uncertainty):
        try:
            out = jax.eval_shape(uncertainty, jnp.zeros(4, dtype), t)
        except Exception as err:  # noqa: BLE001
            raise ComponentError(f"plant.uncertainty = {_name_of(uncertainty)} failed on (omega, t): "
                                 f"{type(err).__name__}: {_first_line(err)}") from err
        check("uncertainty", uncertainty, out, [(4,)], where="plant")
    check_components(params, settings, dtype)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["params", "derived"], meta_fields=["settings"])
@dataclasses.dataclass(frozen=True)
class System:
    """One closed loop, ready to step: its parameters (cast to ``settings.dtype``), its static
    settings, and the per-run constants computed once (Jacobians, inertia, the bound).

    A pytree: ``params`` and ``derived`` are its leaves, ``settings`` its static structure, so a
    ``System`` passes through ``jit``, ``vmap`` and ``grad`` as one argument. Make one with
    :func:`make_system`.
    """

    params: Params
    """The loop's :class:`~fmomr_jax.Params`, cast to ``settings.dtype``."""
    settings: Settings
    """Its :class:`~fmomr_jax.Settings` (static)."""
    derived: Any
    """Per-run constants: the Jacobians J and Jf, the inertia M and its inverse, the bound T."""

    def initial_state(self) -> LoopState:
        """The loop state at t = 0, to start :func:`step` from."""
        return initial_state(self.params)


def make_system(params: Params, settings: Settings) -> System:
    """The :class:`System` of ``params`` under ``settings``: cast, checked (user models and
    components, at trace time), and its constants derived.

    Args:
      params: :class:`~fmomr_jax.Params` (unbatched).
      settings: :class:`~fmomr_jax.Settings`.

    Returns:
      The :class:`System`, to :func:`step` from ``system.initial_state()``.

    Raises:
      TypeError: a component (or a user's reference or uncertainty function) returns the wrong
        shape or dtype; one line names it, what it returned and what was expected.
    """
    require_dtype(settings.dtype)  # float64 with x64 off: one line, not a float32 loop
    dtype = jnp.dtype(settings.dtype)
    params = cast(params, dtype)
    check_user_models(params, settings, dtype)
    return System(params, settings, _derive(params))



def step(system: System, state: LoopState, k):
    """One sample of the closed loop, t_k = k Ts -> t_{k+1}: the public form of the scan's body.

    Args:
      system: :func:`make_system`.
      state: :class:`LoopState` at t_k (``system.initial_state()`` for k = 0).
      k: the sample index, an int32 scalar (the noise stream and t_k come from it).

    Returns:
      ``(state at t_{k+1}, sample)``: ``sample`` is the dict of what the loop records at t_k
      (``settings.record``'s series: ``t``, ``pose``, ``error``, ``twist``, ``torque``, ...).
      :func:`simulate` is ``lax.scan`` of this with the metrics folded in.
    """
    return _step(system.params, system.derived, system.settings, state, jnp.asarray(k, jnp.int32))


def run_loop(params: Params, settings: Settings, *, extra=None, truncate: bool = False):
    """The closed loop's scan, shared by :func:`simulate` and the tuning objectives.

    Args:
      params: cast to ``settings.dtype`` here.
      extra: optional ``(init(dtype), fold(acc, params=..., sample=..., bound=...))``: one more
        per-run accumulator folded in the carry next to the metrics (the objectives' integrals).
      truncate: with ``settings.checkpoint_segments > 0``, cut the gradient through the loop
        state at each segment's start (truncated backpropagation; values unchanged).

    Returns:
      ``(metrics, extra accumulator or None, series or None, final state)``.
    """
    dtype = jnp.dtype(settings.dtype)
    system = make_system(params, settings)
    params, derived = system.params, system.derived
    state0 = initial_state(params)
    pose_d0, _ = reference_function(params, settings)(jnp.zeros((), dtype))
    T = derived.bound
    carry0 = (state0, metrics.init(tracking_error(state0.pose, pose_d0), dtype),
              None if extra is None else extra[0](dtype))

    def body(carry, k):
        state, acc, extra_acc = carry
        new_state, sample = step(system, state, k)
        acc = metrics.accumulate(acc, k=k, t=sample["t"], error=sample["error"], torque=sample["torque"],
                                 wheel_speed=sample["wheel_speed"], alive=sample["alive"],
                                 healthy=sample["healthy"], settings=settings)
        if extra is not None:
            extra_acc = extra[1](extra_acc, params=params, sample=sample, bound=T)
        out = sample if settings.record else None
        return (new_state, acc, extra_acc), out

    n = settings.n_steps
    steps = jnp.arange(n, dtype=jnp.int32)
    if settings.checkpoint_segments > 0:
        # Gradients with bounded memory: reverse mode keeps one carry per segment and recomputes
        # each segment's steps while differentiating it: ~(segments + n / segments) carries.
        segments = settings.checkpoint_segments
        steps = steps.reshape(segments, n // segments)

        @jax.checkpoint
        def segment(carry, ks):
            if truncate:
                # The loop state enters each segment as a constant: a gradient then sees each
                # gain's effect within one segment only. Biased, but bounded where a chaotic
                # run's full sensitivity grows exponentially with the horizon.
                state, acc, extra_acc = carry
                carry = (jax.lax.stop_gradient(state), acc, extra_acc)
            return jax.lax.scan(body, carry, ks)

        (state, acc, extra_acc), series = jax.lax.scan(segment, carry0, steps)
        if series is not None:
            series = jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), series)
    else:
        (state, acc, extra_acc), series = jax.lax.scan(body, carry0, steps)

    result = metrics.finalize(acc, status=state.status, bound=T, settings=settings,
                              predicted=predicted_band_entry(params, settings, acc["e0"]))
    return result, extra_acc, series, state


def predicted_band_entry(params: Params, settings: Settings, e0):
    """The laws' predicted band-entry time per axis from the error e0, ``Float[Array, "3"]``
    (the ``predicted`` metric): the outer law's (the paper's t_b of (29)-(31) for its own)."""
    context = LoopContext(settings.dt, settings.discretization, params.predefined_time)
    return jnp.asarray(params.outer.band_entry_time(e0, settings.band, context), e0.dtype)


@functools.partial(jax.jit, static_argnames=("settings",))
def band_entry_curve(params: Params, settings: Settings, grid):
    """:func:`predicted_band_entry` on a grid of |e0| (the same on every axis), ``Float[Array, "n 3"]``:
    the analytic curve beside a batch's settling times (sweep plots, the explorer)."""
    return jax.vmap(lambda e: predicted_band_entry(params, settings, e))(jnp.repeat(grid[:, None], 3, axis=1))


def simulate_unjitted(params: Params, settings: Settings) -> SimulationResult:
    """:func:`simulate` without its ``jax.jit``: to trace inside your own ``jit``, ``vmap`` or ``grad``."""
    result, _, series, state = run_loop(params, settings)
    return SimulationResult(metrics=result, series=series, final_state=state)


@functools.partial(jax.jit, static_argnames=("settings",))
def simulate_jitted(params: Params, settings: Settings) -> SimulationResult:
    """:func:`simulate` without its check at the door: the jitted loop itself (``.lower``,
    ``._cache_size``), for ahead-of-time use."""
    return simulate_unjitted(params, settings)


def simulate(params: Params, settings: Settings) -> SimulationResult:
    """Simulate one closed loop (jitted; ``settings`` static, ``params`` traced).

    Concrete params are checked on the host first (:func:`fmomr_jax.validation.check_params`:
    every value in its field's range, every predefined time above ``settings.dt``), once per
    params object; inside a user's ``jit``, ``grad`` or ``vmap`` they are tracers and are not.

    Args:
      params: :class:`~fmomr_jax.params.Params` (unbatched; :func:`~fmomr_jax.simulate_batch`
        maps over batched ones). Traced: a new value never recompiles.
      settings: :class:`~fmomr_jax.params.Settings`. Static: a new value compiles once more.

    Returns:
      :class:`SimulationResult` with the run's metrics, the time series (if ``settings.record``)
      and the final state.

    Raises:
      ConfigError: a value out of its range (the config's line for it), before compiling.
    """
    check_params(params, settings)
    return simulate_jitted(params, settings)


simulate.lower = simulate_jitted.lower  # type: ignore[attr-defined]
simulate._cache_size = simulate_jitted._cache_size  # type: ignore[attr-defined]
