"""Direct checks, against numbers worked out by hand, of what the loop's smoke tests never
reached: heading errors beyond +-pi, the coupling terms of (8) at w_z != 0, settling time and
overshoot of an error that leaves the band and comes back, a Kalman update with a nonzero
innovation, and the state a failed run is frozen in."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.engine import metrics
from fmomr_jax.model import kalman
from fmomr_jax.model.controllers import LoopContext, ProportionalOuter, add_coupling

TWO_PI = 2.0 * np.pi


@pytest.mark.parametrize("heading, expected", [(4.0, TWO_PI - 4.0), (TWO_PI - 0.1, 0.1), (-3.5, 3.5 - TWO_PI)])
def test_tracking_error_wraps_the_heading_and_rotates_by_it(heading, expected):
    pose, pose_d = jnp.array([1.0, 2.0, heading]), jnp.array([0.5, 1.5, 0.0])
    e = np.asarray(fm.tracking_error(pose, pose_d))
    c, s = np.cos(heading), np.sin(heading)
    dx = dy = -0.5
    np.testing.assert_allclose(e, [c * dx + s * dy, -s * dx + c * dy, expected], rtol=1e-13, atol=1e-15)
    assert -np.pi <= e[2] <= np.pi


@pytest.mark.parametrize("heading, expected", [(4.0, TWO_PI - 4.0), (TWO_PI - 0.1, 0.1)])
def test_closed_loop_started_beyond_pi_reports_the_wrapped_error_and_turns_the_short_way(heading, expected):
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.05", "settings.record=true",
                                          f"initial.pose=[0.0, 1.0, {heading}]"])
    r = fm.simulate(cfg.params, cfg.settings)
    np.testing.assert_allclose(np.asarray(r.metrics["e0"]), [0.0, 0.0, expected], atol=1e-12)
    # The commanded yaw rate has the sign of the wrapped error: the robot turns the short way.
    assert np.sign(float(r.series["twist"][0, 2])) == np.sign(expected)


FP = ProportionalOuter(*(jnp.asarray(v) for v in (1.0, 1.0, 1.0, 7.0, 7.0, 7.0)))  # v = kp e + ff
CONTEXT = LoopContext(1e-3, "exact", fm.PaperPredefinedTime())


def fp_twist(e, ff, coupling):
    twist = FP.twist(e, ff, CONTEXT)
    return add_coupling(twist, e) if coupling else twist


def test_coupling_adds_w_z_times_the_crossed_error_by_hand():
    e, ff = jnp.array([0.1, -0.2, 0.3]), jnp.array([1.0, 0.5, 2.0])
    plain = np.asarray(fp_twist(e, ff, coupling=False))
    coupled = np.asarray(fp_twist(e, ff, coupling=True))
    np.testing.assert_allclose(plain, [1.7, -0.9, 4.1], rtol=1e-14)
    # w_z = 4.1: v_x + w_z e_y = 1.7 - 0.82, v_y - w_z e_x = -0.9 - 0.41
    np.testing.assert_allclose(coupled, [0.88, -1.31, 4.1], rtol=1e-14)


def test_coupled_law_makes_the_body_error_obey_the_nominal_dynamics():
    """d/dt of the body-frame error under the coupled twist is -kp e, whatever w_z (here 4.1 rad/s):
    a central difference of the moving error, independent of the law's algebra."""
    pose, reference, reference_rate = np.array([0.3, -0.4, 0.7]), np.array([0.5, 0.1, 0.9]), np.array([0.4, -0.3, 2.0])
    e = np.asarray(fm.tracking_error(jnp.asarray(pose), jnp.asarray(reference)))
    c, s = np.cos(pose[2]), np.sin(pose[2])
    ff = np.array([c * reference_rate[0] + s * reference_rate[1], -s * reference_rate[0] + c * reference_rate[1],
                   reference_rate[2]])
    for coupling, close in ((True, True), (False, False)):
        v = np.asarray(fp_twist(jnp.asarray(e), jnp.asarray(ff), coupling))
        assert abs(v[2]) > 3.0

        def error_at(h):
            th = pose[2] + h * v[2]  # the body moves with the held twist, rotating at w_z
            ch, sh = np.cos(pose[2] + 0.5 * h * v[2]), np.sin(pose[2] + 0.5 * h * v[2])
            p = pose + h * np.array([ch * v[0] - sh * v[1], sh * v[0] + ch * v[1], 0.0])
            p[2] = th
            return np.asarray(fm.tracking_error(jnp.asarray(p), jnp.asarray(reference + h * reference_rate)))

        h = 1e-5
        rate = (error_at(h) - error_at(-h)) / (2 * h)
        assert np.allclose(rate, -7.0 * e, rtol=1e-6, atol=1e-8) == close, (coupling, rate, -7.0 * e)


def _fold(series, band=0.05, dt=0.01):
    """Run metrics.accumulate/finalize over a synthetic error series ``(n, 3)``."""
    n = series.shape[0]
    settings = fm.Settings(dt=dt, t_final=n * dt, band=band)
    series = jnp.asarray(series)
    acc = metrics.init(series[0], jnp.float64)
    true = jnp.asarray(True)
    for k in range(n):
        acc = metrics.accumulate(acc, k=jnp.asarray(k, jnp.int32), t=jnp.asarray(k * dt), error=series[k],
                                 torque=jnp.zeros(4), wheel_speed=jnp.zeros(4), alive=true, healthy=true,
                                 settings=settings)
    predicted = fm.PaperFunction(0.2, 0.2).band_entry_time(acc["e0"], band, jnp.ones(3))
    return metrics.finalize(acc, status=jnp.asarray(0, jnp.int32), bound=jnp.ones(3), predicted=predicted,
                            settings=settings)


def test_settling_is_the_last_exit_plus_one_sample_and_overshoot_opposes_e0():
    dt = 0.01
    # x: e0 > 0, enters the band at k = 3, leaves again at k = 6-7 (below: an overshoot of -0.08), back from k = 8.
    x = [0.5, 0.2, 0.06, 0.03, 0.01, -0.02, -0.08, -0.06, -0.01, 0.0, 0.0, 0.0]
    # y: e0 < 0, overshoots to +0.07 at k = 4, inside from k = 5, pops out once at k = 9.
    y = [-0.4, -0.1, -0.02, 0.03, 0.07, 0.02, 0.0, 0.01, 0.0, 0.051, 0.0, 0.0]
    # theta: e0 = 0, leaves to -0.09 at k = 2 and +0.06 at k = 3, inside from k = 4.
    th = [0.0, 0.01, -0.09, 0.06, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    m = _fold(np.column_stack([x, y, th]), dt=dt)
    np.testing.assert_allclose(np.asarray(m["settling_time"]), [8 * dt, 10 * dt, 4 * dt], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m["overshoot"]), [-0.08, 0.07, -0.09], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m["iae"]), np.abs([x, y, th]).sum(1) * dt, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m["itae"]), (np.arange(12) * dt * np.abs([x, y, th])).sum(1) * dt,
                               rtol=1e-12)


def test_settling_is_nan_while_the_last_sample_is_outside_and_zero_if_never_outside():
    series = np.zeros((6, 3))
    series[:, 0] = [0.3, 0.1, 0.0, 0.0, 0.0, 0.07]  # outside at the last sample
    series[:, 1] = [0.04, -0.04, 0.0, 0.01, 0.0, 0.0]  # never outside the 0.05 band; overshoot -0.04
    series[:, 2] = [-0.2, 0.01, 0.0, 0.0, 0.0, 0.0]  # e0 < 0, no overshoot: 0
    m = _fold(series)
    settle = np.asarray(m["settling_time"])
    assert np.isnan(settle[0]) and settle[1] == 0.0 and settle[2] == pytest.approx(0.01)
    assert not bool(m["within_bound"][0]) and bool(m["within_bound"][1])
    np.testing.assert_allclose(np.asarray(m["overshoot"]), [0.0, -0.04, 0.01])


def test_one_kalman_step_with_a_nonzero_innovation_by_hand():
    prior, prior_cov = kalman.predict(jnp.array([1.0, -2.0, 0.5]), jnp.array([0.01, 0.01, 0.01]),
                                      jnp.array([10.0, 0.0, -5.0]), jnp.array([20.0, 20.0, 20.0]), 0.01)
    np.testing.assert_allclose(prior, [1.1, -2.0, 0.45], rtol=1e-14)
    np.testing.assert_allclose(prior_cov, [0.012, 0.012, 0.012], rtol=1e-14)
    estimate, cov, gain = kalman.update(prior, prior_cov, jnp.array([1.4, -2.3, 0.45]), jnp.array([0.004, 0.004, 0.004]))
    np.testing.assert_allclose(gain, [0.75, 0.75, 0.75], rtol=1e-14)  # 0.012 / 0.016
    # moved three quarters of the way towards the measurement: 1.1 + 0.75 * 0.3, -2.0 - 0.75 * 0.3
    np.testing.assert_allclose(estimate, [1.325, -2.225, 0.45], rtol=1e-14)
    np.testing.assert_allclose(cov, [0.003, 0.003, 0.003], rtol=1e-13)


def test_a_failed_run_is_frozen_in_its_last_healthy_state():
    """A run flagged mid-run keeps, to the bit, the state it had when its failing step began."""
    # The SMC baseline under a torque limit cannot hold the w3^2 term of the alternative reading
    # of (38) once the noise has pushed w3 up: it runs away in finite time at about 0.19 s.
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.2", "settings.record=true", "settings.controller=smc",
                                          "settings.filter=false", "noise.enabled=true", "noise.seed=10",
                                          "settings.reference=figure8", "settings.uncertainty=paper_alt",
                                          "limits.twist=2", "limits.torque=1e4"])
    poses = jnp.array([[0.1, 1.0, -3.5], [0.0, 0.0, 0.0]])
    wheels = jnp.array([[-20.0, 20.0, 20.0, -20.0], [0.0, 0.0, 0.0, 0.0]])
    r = fm.simulate_initial_conditions(cfg.params, cfg.settings, poses, wheels)
    status, healthy = np.asarray(r.metrics["status"]), np.asarray(r.series["healthy"])
    assert status[0] == metrics.STATUS_DIVERGED and status[1] == metrics.STATUS_OK
    assert fm.Status(int(status[0])) is fm.Status.DIVERGED and fm.Status.DIVERGED.label == "diverged"
    k = int(np.argmin(healthy[0]))
    assert k > 10 and not healthy[0, k:].any()  # healthy for a while, then never again
    series_pose, series_wheels = np.asarray(r.series["pose"][0]), np.asarray(r.series["wheel_speed"][0])
    final = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), r.final_state)
    assert np.array_equal(final.pose, series_pose[k]) and np.array_equal(final.wheel_speed, series_wheels[k])
    assert np.array_equal(series_pose[-1], series_pose[k])  # frozen from then on
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(final))
    assert np.isnan(np.asarray(r.metrics["settling_time"][0])).all()
    assert float(r.metrics["peak_wheel_speed"][0]) <= 1e6  # the failing step's values never counted
