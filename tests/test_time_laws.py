"""The two laws that are not predefined-time functions (fmomr_jax.model.laws), against math written
here by hand on the scalar system x' = u:

- the finite-time baseline u = -k sig^alpha(x): T(x0) = |x0|^(1-alpha) / (k (1-alpha)) against an
  ODE solver, the exact discretization's first zero at ceil(T(x0)/h), no bound (T(x0) > T far
  out), and explicit Euler's period-2 orbit of amplitude (k h / 2)^(1/(1-alpha));
- the prescribed-time law u = -(k/(T - t)) x with its capped gain: the exact samples are
  x0 ((T - t_k)/T)^k, the capped law against an ODE solver, its band-entry time in both of its
  phases, and that it reads the loop's time t, in the loop as well as alone.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import fmomr_jax as fm
from fmomr_jax.model import laws
from fmomr_jax.model.predefined_time import PREDEFINED_TIME_FUNCTIONS

T = 0.5


def context(t, dt=1e-3, discretization="exact"):
    return fm.LoopContext(dt, discretization, None, 1, None, t)


# --------------------------------------------------------------------------- finite time

ALPHA, A = 0.4, 0.8
K_HAND = A ** (1 - ALPHA) / ((1 - ALPHA) * T)  # the gain at T: settles from |x0| = a at T


def finite(alpha=ALPHA, a=A):
    return laws.FiniteTimeFunction(jnp.asarray(alpha), jnp.asarray(a))


def test_the_finite_time_law_is_registered_and_promises_no_bound():
    cls = PREDEFINED_TIME_FUNCTIONS["finite_time"]
    assert cls is laws.FiniteTimeFunction is fm.FiniteTimeFunction
    assert cls.bounded is False and cls.strongly_predefined is False and not cls.time_varying
    fn = finite()
    np.testing.assert_allclose(float(fn.gain(T)), K_HAND, rtol=1e-15)
    # T is the time from |x0| = a; from 10 a it is 10^(1 - alpha) T: beyond any bound T
    np.testing.assert_allclose(float(fn.settling_time(jnp.asarray(A), T)), T, rtol=1e-14)
    assert float(fn.settling_time(jnp.asarray(10 * A), T)) > 3.9 * T


@pytest.mark.parametrize("x0", [0.3, -2.5])
def test_the_finite_time_settling_time_is_what_an_ode_solver_integrates(x0):
    """x' = -k |x|^alpha sign x by scipy down to |x| = 1e-9, plus the rest by hand."""
    eps = 1e-9
    hit = lambda t, x: abs(x[0]) - eps  # noqa: E731
    hit.terminal = True
    sol = solve_ivp(lambda t, x: [-K_HAND * abs(x[0]) ** ALPHA * math.copysign(1.0, x[0])], (0, 10 * T), [x0],
                    events=hit, rtol=1e-12, atol=1e-15)
    rest = eps ** (1 - ALPHA) / (K_HAND * (1 - ALPHA))
    by_hand = abs(x0) ** (1 - ALPHA) / (K_HAND * (1 - ALPHA))
    closed = float(finite().settling_time(jnp.asarray(x0), T))
    np.testing.assert_allclose(sol.t_events[0][0] + rest, by_hand, rtol=1e-7)
    np.testing.assert_allclose(closed, by_hand, rtol=1e-13)


def test_the_finite_time_law_sampled_exactly_is_first_zero_at_ceil_t_of_x0_over_h():
    h, fn = 1e-2, finite()
    for x0 in (0.7, -2.0):
        settle = abs(x0) ** (1 - ALPHA) / (K_HAND * (1 - ALPHA))
        n_zero = math.ceil(settle / h)
        assert abs(settle / h - round(settle / h)) > 1e-6

        def step(e, _):
            nxt = fn.exact_step(e, T, h)
            return nxt, nxt

        _, path = jax.lax.scan(step, jnp.asarray(x0), None, length=n_zero + 3)
        path = np.concatenate([[x0], np.asarray(path)])
        zero = np.flatnonzero(path == 0.0)
        assert zero[0] == n_zero and np.all(path[n_zero:] == 0.0), (zero, n_zero)
        # on the way, |e_k|^(1 - alpha) falls by k (1 - alpha) h per sample (by hand)
        np.testing.assert_allclose(np.abs(path[:n_zero]) ** (1 - ALPHA),
                                   abs(x0) ** (1 - ALPHA) - K_HAND * (1 - ALPHA) * h * np.arange(n_zero), atol=1e-12)


@pytest.mark.parametrize("alpha", [0.25, 0.5, 0.8])
def test_explicit_euler_on_the_finite_time_law_ends_in_the_period_two_orbit(alpha):
    """e_{n+1} = e_n - h k sig^alpha(e_n) settles into +-(k h / 2)^(1/(1-alpha)), alternating."""
    h, fn = 1e-2, finite(alpha)
    k = float(fn.gain(T))
    np.testing.assert_allclose(float(fn.explicit_rate(jnp.asarray(0.3), T)), k * 0.3**alpha, rtol=1e-14)

    def step(e, _):
        nxt = e - h * fn.explicit_rate(e, T)
        return nxt, nxt

    _, path = jax.lax.scan(step, jnp.asarray(1.3), None, length=4000)
    tail = np.asarray(path[-6:])
    amplitude = (k * h / 2) ** (1 / (1 - alpha))
    np.testing.assert_allclose(np.abs(tail), amplitude, rtol=1e-9)
    assert np.all(np.sign(tail[1:]) == -np.sign(tail[:-1]))  # it flips every sample
    assert np.all(tail != 0)  # a chattering floor, never a settling


# --------------------------------------------------------------------------- prescribed time

def prescribed(k=2.0, mu_max=100.0):
    return laws.PrescribedTimeFunction(jnp.asarray(k), jnp.asarray(mu_max))


def test_the_prescribed_time_law_is_registered_and_a_law_of_time():
    cls = PREDEFINED_TIME_FUNCTIONS["prescribed_time"]
    assert cls is laws.PrescribedTimeFunction is fm.PrescribedTimeFunction
    assert cls.time_varying and cls.bounded is False
    with pytest.raises(TypeError, match="law of time"):
        prescribed().g(jnp.asarray(0.5))
    with pytest.raises(ValueError, match="context.t is None"):
        prescribed().rate(jnp.asarray(0.5), T, context(None))


def test_the_prescribed_time_law_reads_t():
    """Explicit: the rate is (k/(T - t)) e, capped at k mu_max / T, by hand at three times."""
    fn, e = prescribed(k=2.0, mu_max=10.0), jnp.asarray(0.3)
    for t, gain in ((0.0, 2.0 / T), (0.2, 2.0 / (T - 0.2)), (0.49, 2.0 * 10.0 / T), (0.7, 2.0 * 10.0 / T)):
        rate = float(fn.rate(e, T, context(jnp.asarray(t), discretization="explicit")))
        np.testing.assert_allclose(rate, gain * 0.3, rtol=1e-14, err_msg=f"t = {t}")
    exact = [float(fn.rate(e, T, context(jnp.asarray(t)))) for t in (0.0, 0.2)]
    assert exact[1] > exact[0] > 0  # the gain grows with t under the exact sampling too


def test_sampled_exactly_the_uncapped_law_follows_x0_times_the_remaining_time_to_the_k():
    """x_k = x0 ((T - t_k)/T)^k at every sample, whatever h (the exact flow), to 1e-12."""
    h, k, x0 = 1e-2, 1.5, -0.8
    fn = prescribed(k=k, mu_max=1e9)
    n = round(T / h) - 1

    def step(x, i):
        t = i.astype(x.dtype) * h
        nxt = x - h * fn.rate(x, T, context(t, dt=h))
        return nxt, nxt

    _, path = jax.lax.scan(step, jnp.asarray(x0), jnp.arange(n))
    t = h * np.arange(1, n + 1)
    np.testing.assert_allclose(np.asarray(path), x0 * ((T - t) / T) ** k, rtol=1e-12)


def test_the_capped_law_sampled_exactly_is_the_ode_solution_and_enters_the_band_when_predicted():
    """x' = -gain(t) x by scipy (the cap switches on at t_c = T (1 - 1/mu_max)) against the exact
    samples; the band-entry time in each phase against the solver's event."""
    k, mu_max, h, x0 = 2.0, 20.0, 1e-3, 1.0
    fn = prescribed(k=k, mu_max=mu_max)
    t_c = T * (1 - 1 / mu_max)
    gain = lambda t: k / (T - t) if t < t_c else k * mu_max / T  # noqa: E731
    n = round(1.5 * T / h)
    sol = solve_ivp(lambda t, x: [-gain(t) * x[0]], (0, n * h), [x0], t_eval=h * np.arange(1, n + 1),
                    rtol=1e-12, atol=1e-300, max_step=1e-4)

    def step(x, i):
        nxt = x - h * fn.rate(x, T, context(i.astype(x.dtype) * h, dt=h))
        return nxt, nxt

    _, path = jax.lax.scan(step, jnp.asarray(x0), jnp.arange(n))
    np.testing.assert_allclose(np.asarray(path), sol.y[0], rtol=1e-7)
    for band in (0.05, x0 * mu_max**-k / 30):  # entered before t_c, and after it (exponential phase)
        hit = lambda t, x, b=band: x[0] - b  # noqa: E731
        event = solve_ivp(lambda t, x: [-gain(t) * x[0]], (0, 2 * T), [x0], events=hit, rtol=1e-12, atol=1e-300,
                          max_step=1e-4).t_events[0][0]
        predicted = float(fn.band_entry_time(jnp.asarray(x0), band, T))
        np.testing.assert_allclose(predicted, event, rtol=1e-7)
        assert (predicted < t_c) == (band == 0.05)
    # uncapped, every start settles at T: T (1 - (b/|x0|)^(1/k)) < T
    np.testing.assert_allclose(float(fn.band_entry_time(jnp.asarray(x0), 0.05, T)), T * (1 - 0.05**0.5), rtol=1e-13)
    assert float(fn.settling_time(jnp.asarray(x0), T)) == T and float(fn.settling_time(jnp.asarray(0.0), T)) == 0


def robot_run(name, params, t_final, record=False):
    sets = ["settings.plant=kinematic", "settings.filter=false", f"settings.t_final={t_final}", "noise.enabled=false",
            *(f"predefined_time.{k}={v}" for k, v in params.items())]
    if record:
        sets.append("settings.record=true")
    cfg = fm.load_config("nominal", {"components": {"predefined_time": name}}, sets=sets)
    assert type(cfg.params.predefined_time) is PREDEFINED_TIME_FUNCTIONS[name]
    return cfg, fm.simulate(cfg.params, cfg.settings)


def test_in_the_robot_loop_the_prescribed_time_law_sees_t_and_the_error_follows_it():
    """Kinematic plant, no filter, no noise: the y error from 1 m follows e0 ((T_y - t)/T_y)^k at
    the samples (the law reads the loop's t) and enters the band when predicted."""
    cfg, result = robot_run("prescribed_time", {"k": 2.0, "mu_max": 100.0}, 1.2, record=True)
    T_y, dt, band = float(cfg.params.outer.T_y), cfg.settings.dt, cfg.settings.band
    e_y, t = np.asarray(result.series["error"][:, 1]), np.asarray(result.series["t"])
    early = t < 0.8 * T_y
    assert abs(e_y[0]) > 0.5
    # to the loop's own coupling of the axes on the circle (0.1 %); a law blind to t would give
    # e0 exp(-2 t / T_y), 25 % away at t = 0.4 s
    np.testing.assert_allclose(e_y[early], e_y[0] * ((T_y - t[early]) / T_y) ** 2, rtol=2e-3)
    m = result.metrics
    predicted = T_y * (1 - (band / abs(e_y[0])) ** 0.5)
    np.testing.assert_allclose(float(m["predicted"][1]), predicted, rtol=1e-12)
    assert -1e-9 <= float(m["settling_time"][1]) - predicted <= 2 * dt


def test_in_the_robot_loop_the_finite_time_law_settles_at_its_closed_form_time():
    cfg, result = robot_run("finite_time", {"alpha": ALPHA, "a": A}, 1.2)
    m = result.metrics
    e0, T_y, band, dt = abs(float(m["e0"][1])), float(cfg.params.outer.T_y), cfg.settings.band, cfg.settings.dt
    predicted = T_y * ((e0 / A) ** (1 - ALPHA) - (band / A) ** (1 - ALPHA))
    assert e0 > 0.5 and predicted < 1.2
    np.testing.assert_allclose(float(m["predicted"][1]), predicted, rtol=1e-12)
    assert -1e-9 <= float(m["settling_time"][1]) - predicted <= 2 * dt


def test_both_laws_stay_finite_in_float32():
    e = jnp.array([-1e30, -50.0, -1.0, 0.0, 1e-30, 1e-3, 3.0, 1e4, 3e38], jnp.float32)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    finite = laws.FiniteTimeFunction(f32(ALPHA), f32(A))
    step = finite.exact_step(e, f32(T), f32(1e-3))
    assert step.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(step))) and bool(jnp.all(jnp.abs(step) <= jnp.abs(e)))
    pt = laws.PrescribedTimeFunction(f32(2.0), f32(100.0))
    e = e[jnp.abs(e) <= 1e30]  # a rate is at most |e| / Ts: finite below the largest float times Ts
    for t in (0.0, 0.3, T * (1 - 1 / 100), 0.7, 50.0):
        for discretization in ("exact", "explicit"):
            rate = pt.rate(e, f32(T), context(f32(t), discretization=discretization))
            assert rate.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(rate))), (t, rate)
        moved = e - f32(1e-3) * pt.rate(e, f32(T), context(f32(t)))
        assert bool(jnp.all(jnp.abs(moved) <= jnp.abs(e) * (1 + 1e-6)))  # the exact sample never overshoots
