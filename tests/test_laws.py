"""The laws of the literature (fmomr_jax.model.laws) against math written here by hand, on the
scalar system x' = u: each law's closed-form settling time T(x0) against an ODE solver, the
exact discretization's first exact zero at ceil(T(x0)/h), the supremum of T(x0) (T for the
strongly predefined laws, gamma/B T for Polyakov's), the fixed-time bounds 6 > 4.8368, the
incomplete-beta closed form against quadrature, float32, a bad parameter from a config, and
one short run of each in the robot loop."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

import fmomr_jax as fm
from fmomr_jax.model import laws
from fmomr_jax.model.predefined_time import (
    PREDEFINED_TIME_FUNCTIONS,
    ArctanFunction,
    PaperPredefinedTime,
    numeric_inverse,
)

T = 0.5
ALPHA, BETA, P, Q = 0.5, 0.5, 0.5, 2.0
GAMMA_HAND = math.gamma(1 / 3) * math.gamma(2 / 3) / (0.5 * 1.5)  # (alpha/beta)^m_p = 1
B_HAND = 1 / (0.5 * 0.5) + 1 / (0.5 * 1.0)


def polyakov_t(r, alpha=ALPHA, beta=BETA, p=P, q=Q):
    """t(r) = integral_0^r ds / (alpha s^p + beta s^q) by quadrature (split at 1 for the tail)."""
    f = lambda s: 1.0 / (alpha * s**p + beta * s**q)  # noqa: E731
    if r <= 1:
        return quad(f, 0, r, epsabs=0, epsrel=1e-12, limit=200)[0]
    return quad(f, 0, 1, epsabs=0, epsrel=1e-12, limit=200)[0] + quad(f, 1, r, epsabs=0, epsrel=1e-12,
                                                                              limit=200)[0]


# Each law by hand: its parameters, g(r) and the law's speed |x'| = 1/(T g'(r)) as the papers
# write it (not through our g).
HAND = {
    "kappa_exp": dict(
        params=dict(a=2.0, rho2=0.4),
        g=lambda r: (1 - 2.0**-r) ** 0.6,
        speed=lambda r: (1 - 2.0**-r) ** 0.4 / (T * 0.6 * math.log(2.0) * 2.0**-r)),
    "kappa_rational": dict(
        params=dict(a=0.7, rho2=0.3),
        g=lambda r: (r / (r + 0.7)) ** 0.7,
        speed=lambda r: (r / (r + 0.7)) ** 0.3 * (r + 0.7) ** 2 / (T * 0.7 * 0.7)),
    "exponential": dict(
        params=dict(p=0.6),
        g=lambda r: 1 - math.exp(-(r**0.6)),
        speed=lambda r: math.exp(r**0.6) * r**0.4 / (0.6 * T)),
    "fixed_time": dict(
        params=dict(alpha=ALPHA, beta=BETA, p=P, q=Q),
        g=lambda r: polyakov_t(r) / B_HAND,
        speed=lambda r: (B_HAND / T) * (ALPHA * r**P + BETA * r**Q)),
    "fixed_time_sup": dict(
        params=dict(alpha=ALPHA, beta=BETA, p=P, q=Q),
        g=lambda r: polyakov_t(r) / GAMMA_HAND,
        speed=lambda r: (GAMMA_HAND / T) * (ALPHA * r**P + BETA * r**Q)),
}
NAMES = list(HAND)
STRONG = {"kappa_exp": True, "kappa_rational": True, "exponential": True, "fixed_time": False,
          "fixed_time_sup": True}


def law(name, dtype=jnp.float64):
    cls = PREDEFINED_TIME_FUNCTIONS[name]
    return cls(**{k: jnp.asarray(v, dtype) for k, v in HAND[name]["params"].items()})


def test_the_laws_are_registered_and_say_whether_they_are_strongly_predefined():
    for name in NAMES:
        cls = PREDEFINED_TIME_FUNCTIONS[name]
        assert cls is laws.LAWS[name] and cls.strongly_predefined is STRONG[name]
        assert getattr(fm, cls.__name__) is cls
    assert ArctanFunction.strongly_predefined and PaperPredefinedTime.strongly_predefined
    assert fm.PredefinedTimeFunction.strongly_predefined is False  # nothing claimed by default


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("x0", [0.3, -2.0])
def test_the_closed_form_settling_time_is_what_an_ode_solver_integrates(name, x0):
    """x' = -speed(|x|) sign x by scipy down to |x| = 1e-8, plus T g(1e-8) by hand, is T g(|x0|)."""
    hand = HAND[name]
    eps = 1e-8
    hit = lambda t, x: abs(x[0]) - eps  # noqa: E731
    hit.terminal = True
    sol = solve_ivp(lambda t, x: [-math.copysign(hand["speed"](abs(x[0])), x[0])], (0, T), [x0], events=hit,
                    rtol=1e-11, atol=1e-14)
    assert sol.t_events[0].size == 1
    closed = float(law(name).settling_time(jnp.asarray(x0), T))
    np.testing.assert_allclose(sol.t_events[0][0] + T * hand["g"](eps), closed, rtol=2e-7)
    np.testing.assert_allclose(closed, T * hand["g"](abs(x0)), rtol=1e-11)
    assert closed < T


@pytest.mark.parametrize("name", NAMES)
def test_sampled_exactly_the_error_is_first_exactly_zero_at_ceil_t_of_x0_over_h(name):
    h = 1e-2
    fn = law(name)
    for x0 in (0.8, -3.0):
        settle = T * HAND[name]["g"](abs(x0))
        n_zero = math.ceil(settle / h)
        assert abs(settle / h - round(settle / h)) > 1e-6  # not on a sample: the ceiling is sharp

        def step(e, _):
            nxt = fn.exact_step(e, T, h)
            return nxt, nxt

        _, path = jax.jit(lambda e: jax.lax.scan(step, e, None, length=n_zero + 3))(jnp.asarray(x0))
        path = np.concatenate([[x0], np.asarray(path)])
        zero = np.flatnonzero(path == 0.0)
        assert zero[0] == n_zero and np.all(path[n_zero:] == 0.0), (zero, n_zero)
        assert np.all(np.abs(np.diff(np.abs(path[:n_zero]))) > 0) and np.all(np.sign(path[:n_zero]) == np.sign(x0))
        # on the way, g(|e_k|) = g(|x0|) - k h / T (g by hand)
        for k in range(0, n_zero, max(1, n_zero // 5)):
            np.testing.assert_allclose(HAND[name]["g"](abs(float(path[k]))), settle / T - k * h / T, atol=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_the_bound_is_the_supremum_only_where_the_law_is_strongly_predefined(name):
    fn = law(name)
    far = float(fn.g(jnp.asarray(1e12)))
    sup = GAMMA_HAND / B_HAND if name == "fixed_time" else 1.0
    np.testing.assert_allclose(far, sup, rtol=0, atol=1e-6)
    assert far < 1.0 or STRONG[name]
    # strictly increasing and below 1 where float64 resolves 1 - g (a^(-r) and exp(-r^p) reach
    # the rounding of 1 by r = 50), g(0) = 0
    values = np.asarray(fn.g(jnp.logspace(-6, 1.5, 200)))
    assert np.all(np.diff(values) > 0) and np.all(values < 1.0) and float(fn.g(jnp.asarray(0.0))) == 0.0
    if not STRONG[name]:
        assert np.all(values <= sup) and 1.0 - sup > 0.19  # T is never reached: 19 % slack


def test_the_classical_fixed_time_bound_is_above_the_least_upper_bound():
    """alpha = beta = 1/2, p = 1/2, q = 2: Polyakov's 6 against Aldana-Lopez et al.'s 4.8368."""
    classical = float(laws.fixed_time_classical_bound(ALPHA, BETA, P, Q))
    least = float(laws.fixed_time_least_upper_bound(ALPHA, BETA, P, Q))
    assert classical == 6.0 == B_HAND
    np.testing.assert_allclose(least, 4.8368, rtol=0, atol=1e-4)
    np.testing.assert_allclose(least, GAMMA_HAND, rtol=1e-13)
    whole = quad(lambda s: 1 / (ALPHA * s**P + BETA * s**Q), 0, 1)[0] + quad(
        lambda s: 1 / (ALPHA * s**P + BETA * s**Q), 1, np.inf)[0]
    np.testing.assert_allclose(least, whole, rtol=1e-9)
    # other parameters (alpha != beta): the bound by quadrature to infinity
    a, b, p, q = 2.0, 0.3, 0.2, 3.5
    whole = quad(lambda s: 1 / (a * s**p + b * s**q), 0, 1)[0] + quad(lambda s: 1 / (a * s**p + b * s**q), 1,
                                                                      np.inf)[0]
    np.testing.assert_allclose(float(laws.fixed_time_least_upper_bound(a, b, p, q)), whole, rtol=1e-9)
    assert float(laws.fixed_time_classical_bound(a, b, p, q)) > whole


@pytest.mark.parametrize("params", [(ALPHA, BETA, P, Q), (2.0, 0.3, 0.2, 3.5), (1.0, 5.0, 0.9, 1.1)])
def test_the_incomplete_beta_closed_form_is_the_integral_by_quadrature(params):
    for r in (1e-9, 1e-4, 0.05, 0.7, 1.0, 2.5, 40.0, 1e4):
        closed = float(laws.fixed_time_integral(jnp.asarray(r), *params))
        np.testing.assert_allclose(closed, polyakov_t(r, *params), rtol=1e-9, err_msg=f"r = {r}")
    assert float(laws.fixed_time_integral(jnp.asarray(0.0), *params)) == 0.0


@pytest.mark.parametrize("a", [0.01, 1 / 3, 0.5, 0.99])
def test_the_incomplete_beta_series_is_scipys_betainc_to_rounding(a):
    from scipy.special import betainc

    x = np.linspace(-36.0, 36.0, 721)
    v, w = 1 / (1 + np.exp(-x)), 1 / (1 + np.exp(x))  # V and 1 - V, each to full precision
    reference = np.where(x <= 0, betainc(a, 1 - a, v), 1 - betainc(1 - a, a, w))
    complement = np.where(x >= 0, betainc(1 - a, a, w), 1 - betainc(a, 1 - a, v))
    value = jax.jit(laws._incomplete_beta_of_log_odds)(jnp.asarray(x), a, 1 - a)
    np.testing.assert_allclose(value, reference, rtol=5e-13)
    np.testing.assert_allclose(laws._incomplete_beta_of_log_odds(jnp.asarray(-x), 1 - a, a), complement, rtol=5e-13)
    # d/dx I = V^a (1 - V)^(1-a) / B(a, 1 - a), and a derivative in a (p, q) by finite differences
    slope = jax.vmap(jax.grad(laws._incomplete_beta_of_log_odds), in_axes=(0, None, None))(jnp.asarray(x), a, 1 - a)
    np.testing.assert_allclose(slope, v**a * w ** (1 - a) * math.sin(math.pi * a) / math.pi, rtol=1e-12)
    da = jax.grad(lambda c: laws._incomplete_beta_of_log_odds(0.3, c, 1 - c))(a)
    eps = 1e-6 * a
    fd = (betainc(a + eps, 1 - a - eps, 1 / (1 + math.exp(-0.3))) - betainc(a - eps, 1 - a + eps, 1 / (1 + math.exp(-0.3)))) / (2 * eps)
    np.testing.assert_allclose(float(da), fd, rtol=1e-6)


@pytest.mark.parametrize("params", [(ALPHA, BETA, P, Q), (1.0, 1.0, 0.3, 1.5), (2.0, 0.1, 0.1, 5.0),
                                    (0.5, 0.5, 0.9, 1.1), (1.0, 1.0, 0.5, 50.0), (10.0, 0.01, 0.05, 3.0)])
def test_the_fixed_time_newton_inverse_solves_g_to_rounding_and_agrees_with_bisection(params):
    # Backward error relative to the nearer end, min(y, 1 - y): what the floats allow.
    y = jnp.concatenate([jnp.logspace(-15, -0.31, 120), 1 - jnp.logspace(-10, -0.31, 120)])
    r = jax.jit(laws.fixed_time_inverse)(y, *params)  # as the loop runs it: compiled
    g = laws._fixed_time_fraction(r, *params)
    assert float(jnp.max(jnp.abs(g - y) / jnp.minimum(y, 1 - y))) < 1e-12
    bisected = numeric_inverse(lambda a: laws._fixed_time_fraction(a, *params), y)
    # Nearer 1 the float y holds few digits of 1 - y (1e-6 relative at 1 - 1e-10), and the
    # bisection's r is any point of the plateau where g rounds to y: compared where 1 - y > 1e-6.
    held = np.asarray(1 - y > 1e-6)
    np.testing.assert_allclose(np.asarray(r)[held], np.asarray(bisected)[held], rtol=1e-8)


@pytest.mark.extended  # 11 s on 2 cores
def test_the_fixed_time_inverse_has_the_implicit_gradient_and_no_nan_beyond_the_floats():
    def inverse(x, y):
        return laws.fixed_time_inverse(y, x[0], x[1], P, Q)
    x, y, eps = jnp.array([0.5, 0.7]), 0.3, 1e-6
    grad = jax.grad(inverse, argnums=(0, 1))(x, y)
    fd = [(inverse(x.at[i].add(eps), y) - inverse(x.at[i].add(-eps), y)) / (2 * eps) for i in range(2)]
    np.testing.assert_allclose(grad[0], fd, rtol=1e-7)
    np.testing.assert_allclose(grad[1], (inverse(x, y + eps) - inverse(x, y - eps)) / (2 * eps), rtol=1e-7)
    # q - p = 0.02: r for y near 0 or 1 is beyond float64 (e^(36/0.02)); clipped, gradient finite.
    far = jnp.array([1e-12, 0.5, 1 - 1e-12])
    r = laws.fixed_time_inverse(far, 0.01, 10.0, 0.99, 1.01)
    assert float(r[0]) == 0.0 and float(r[2]) == float(jnp.finfo(jnp.float64).max)
    assert bool(jnp.all(jnp.isfinite(jax.grad(lambda v: laws.fixed_time_inverse(v, 0.01, 10.0, 0.99, 1.01).sum())(far))))


# fixed_time's case (8 s on 2 cores) is an extended check; fixed_time_sup, the same g up to a
# constant factor, stays in the default suite.
@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.extended] if n == "fixed_time" else []) for n in NAMES])
def test_g_is_finite_and_differentiable_away_from_zero_and_finite_in_float32(name):
    fn = law(name)
    r = jnp.logspace(-6, 1.5, 60)
    slope = np.asarray(jax.vmap(jax.grad(fn.g))(r))
    assert np.all(np.isfinite(slope)) and np.all(slope > 0)
    np.testing.assert_allclose(1 / slope, [T * HAND[name]["speed"](float(x)) for x in r], rtol=1e-7)
    fn32 = law(name, jnp.float32)
    e = jnp.array([-1e30, -50.0, -1.0, 0.0, 1e-30, 1e-3, 3.0, 1e4, 3e38], jnp.float32)
    step = fn32.exact_step(e, jnp.float32(T), jnp.float32(1e-3))
    assert step.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(step))) and bool(jnp.all(jnp.abs(step) <= jnp.abs(e)))
    assert bool(jnp.all(jnp.isfinite(fn32.g(jnp.abs(e)))))
    assert bool(jnp.all(jnp.isfinite(jax.vmap(jax.grad(fn32.g))(jnp.abs(e[e != 0])))))


@pytest.mark.parametrize(("name", "setting", "message"), [
    ("kappa_exp", "predefined_time.a=1.0", r"^predefined_time.a = 1.0 is out of range: allowed .*1.0 < a$"),
    ("kappa_rational", "predefined_time.rho2=[0.1,1,0.1,0.1]", r"^predefined_time.rho2 = 1 is out of range: .*0.0 <= rho2 < 1.0$"),
    ("exponential", "predefined_time.p=1.5", r"^predefined_time.p = 1.5 is out of range: .*0.0 < p <= 1.0$"),
    ("fixed_time", "predefined_time.q=0.9", r"^predefined_time.q = 0.9 is out of range: .*1.0 < q$"),
    ("fixed_time_sup", "predefined_time.p=0", r"^predefined_time.p = 0 is out of range: .*0.0 < p < 1.0$"),
    ("prescribed_time", "predefined_time.mu_max=0.5", r"^predefined_time.mu_max = 0.5 is out of range: .*1.0 <= mu_max$"),
    ("prescribed_time", "predefined_time.k=0", r"^predefined_time.k = 0 is out of range: .*0.0 < k$"),
    ("finite_time", "predefined_time.alpha=1", r"^predefined_time.alpha = 1 is out of range: .*0.0 <= alpha < 1.0$"),
])
def test_a_bad_parameter_is_one_line_naming_the_field_value_and_range(name, setting, message):
    with pytest.raises(fm.ConfigError, match=message) as err:
        fm.load_config("nominal", {"components": {"predefined_time": name}}, sets=[setting])
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("name", [n for n in NAMES if n != "fixed_time"])
def test_in_the_robot_loop_the_outer_error_settles_at_the_laws_time(name):
    """Kinematic plant, no filter, no noise: e_y from 1 m enters the band at T_y (g(1) - g(b)).
    Polyakov's g is Aldana-Lopez et al.'s times a constant (the same code): one of the two runs,
    as each compiles for about 7 s (the incomplete beta series and the Newton inverse in every loop)."""
    sets = ["settings.plant=kinematic", "settings.filter=false", "settings.t_final=0.35", "noise.enabled=false",
            *(f"predefined_time.{k}={v}" for k, v in HAND[name]["params"].items())]
    cfg = fm.load_config("nominal", {"components": {"predefined_time": name}}, sets=sets)
    assert type(cfg.params.predefined_time) is PREDEFINED_TIME_FUNCTIONS[name]
    m = fm.simulate(cfg.params, cfg.settings).metrics
    e0, T_y, band, dt = abs(float(m["e0"][1])), float(cfg.params.outer.T_y), cfg.settings.band, cfg.settings.dt
    predicted = T_y * (HAND[name]["g"](e0) - HAND[name]["g"](band))
    assert e0 > 0.5 and predicted < 0.35
    assert -1e-9 <= float(m["settling_time"][1]) - predicted <= 2 * dt
