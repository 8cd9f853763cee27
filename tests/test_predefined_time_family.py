"""Predefined-time functions as a family: the exact sampled step of any g, the literal gain by
autodiff, the numeric inverse, and the two registered functions, each against its own
closed-form settling time T g(|e0|) (and the arctangent's against an ODE solver)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmomr_jax.model.predefined_time import (
    PREDEFINED_TIME_FUNCTIONS,
    ArctanFunction,
    PaperFunction,
    PaperPredefinedTime,
    PredefinedTimeFunction,
    exact_rate,
    exact_rate_from,
    exact_step,
    numeric_inverse,
    phi,
    register_predefined_time_function,
)

T = 0.5
PAPER = PaperFunction(m=jnp.asarray(0.2), sigma=jnp.asarray(0.2))
ARCTAN = ArctanFunction(rho2=jnp.asarray(0.4))


def arctan_g(r, rho2=0.4):
    """By hand, in plain Python: ((2/pi) atan r)^(1 - rho2)."""
    return ((2 / math.pi) * math.atan(r)) ** (1 - rho2)


def arctan_phi(e, rho2=0.4):
    """By hand: sign(e) / g'(|e|) = sign(e) (pi/2) (1 + r^2) ((2/pi) atan r)^rho2 / (1 - rho2)."""
    r = abs(e)
    return math.copysign((math.pi / 2) * (1 + r * r) * ((2 / math.pi) * math.atan(r)) ** rho2 / (1 - rho2), e)


def test_both_are_registered():
    assert PREDEFINED_TIME_FUNCTIONS["paper"] is PaperPredefinedTime
    assert PREDEFINED_TIME_FUNCTIONS["arctan"] is ArctanFunction


def test_the_papers_h_in_the_loops_is_one_paper_function_per_loop_with_its_own_m_and_sigma():
    values = dict(m_x=0.1, m_y=0.2, m_theta=0.3, m_w=0.4, sigma_x=0.5, sigma_y=0.6, sigma_theta=0.7, sigma_w=0.8)
    loops = PaperPredefinedTime(**{k: jnp.asarray(v) for k, v in values.items()})
    for i, name in enumerate(("x", "y", "theta", "w")):
        one = loops.loop(i)
        assert isinstance(one, PaperFunction)
        assert (float(one.m), float(one.sigma)) == (values[f"m_{name}"], values[f"sigma_{name}"])
    # A vector-field function takes element i instead.
    arctan = ArctanFunction(rho2=jnp.asarray([0.1, 0.2, 0.3, 0.4]))
    assert [float(arctan.loop(i).rho2) for i in range(4)] == [0.1, 0.2, 0.3, 0.4]


@pytest.mark.parametrize("e0", [1.0, -0.7, 0.05, 3.0])
@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_arctan_sampled_exactly_reaches_zero_at_its_closed_form_time(e0, dt):
    """e_k = sign(e0) g^-1(g(|e0|) - k Ts/T) while positive: zero exactly from ceil(T g(|e0|)/Ts) on."""
    settle = T * arctan_g(abs(e0))
    n_zero = math.ceil(settle / dt)
    e = jnp.asarray(e0)
    for k in range(n_zero + 3):
        remaining = arctan_g(abs(e0)) - k * dt / T
        expected = math.copysign(math.tan((math.pi / 2) * remaining ** (1 / 0.6)), e0) if remaining > 0 else 0.0
        np.testing.assert_allclose(float(e), expected, rtol=1e-9, atol=1e-12)
        assert (float(e) == 0.0) == (k >= n_zero)
        e = ARCTAN.exact_step(e, T, dt)
    np.testing.assert_allclose(float(ARCTAN.settling_time(jnp.asarray(e0), T)), settle, rtol=1e-14)
    assert settle < T


@pytest.mark.parametrize("e0", [1.5, -0.4])
def test_arctan_continuous_law_settles_at_t_g_of_e0_by_an_ode_solver(e0):
    """The literal law e' = -phi(e)/T, phi by hand, integrated by scipy: |e| reaches 0 at T g(|e0|)."""
    settle = T * arctan_g(abs(e0))
    hit = lambda t, e: abs(e[0]) - 1e-9  # noqa: E731
    hit.terminal = True
    sol = solve_ivp(lambda t, e: [-arctan_phi(e[0]) / T], (0, T), [e0], events=hit, rtol=1e-10, atol=1e-13,
                    max_step=1e-3)
    assert sol.t_events[0].size == 1
    np.testing.assert_allclose(sol.t_events[0][0], settle, rtol=1e-5)


def test_phi_by_autodiff_equals_the_closed_forms_and_is_zero_at_zero():
    e = jnp.array([-2.0, -0.3, 1e-6, 0.5, 4.0])
    np.testing.assert_allclose(np.asarray(ARCTAN.phi(e)), [arctan_phi(float(x)) for x in e], rtol=1e-12)
    base = PredefinedTimeFunction.phi  # the autodiff path, not the paper's closed form
    # Within |e| <= 1 only: h written with expm1 has a derivative (JAX's: expm1(x) + 1) that loses
    # digits where h is near 1 (2.8e-8 relative at |e| = 4), so PaperFunction keeps the closed form.
    near = jnp.array([-1.0, -0.3, 1e-6, 0.5, 1.0])
    np.testing.assert_allclose(np.asarray(base(PAPER, near)), np.asarray(phi(near, 0.2, 0.2)), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(PAPER.phi(e)), np.asarray(phi(e, 0.2, 0.2)), rtol=0)
    assert float(ARCTAN.phi(jnp.asarray(0.0))) == 0.0 == float(base(PAPER, jnp.asarray(0.0)))
    g = jax.grad(lambda x: ARCTAN.phi(x))(jnp.asarray(0.0))  # safe at e = 0: no NaN
    assert np.isfinite(float(g))


def test_the_generic_exact_rate_equals_the_papers_fast_one():
    e = jnp.linspace(-3.0, 3.0, 121)
    fast = exact_rate(e, T, 0.2, 0.2, 1e-3)
    generic = exact_rate_from(PAPER.g, PAPER.g_inverse, e, T, 1e-3)
    np.testing.assert_allclose(np.asarray(generic), np.asarray(fast), rtol=1e-11, atol=1e-9)


@pytest.mark.parametrize("fn", [PAPER, ARCTAN], ids=["paper", "arctan"])
def test_numeric_inverse_equals_the_closed_form_inverse_in_value_and_gradient(fn):
    y = jnp.array([0.0, 1e-6, 0.01, 0.3, 0.7, 0.99, 0.999999])
    r = numeric_inverse(fn.g, y)
    # g(r) = y to rounding; r itself as well as the inverse's conditioning allows (near y = 1 the
    # closed forms amplify the rounding of 1 - y: 1e-10 relative at 0.999999)
    np.testing.assert_allclose(np.asarray(fn.g(r)), np.asarray(y), rtol=0, atol=4e-16)
    np.testing.assert_allclose(np.asarray(r), np.asarray(fn.g_inverse(y)), rtol=1e-9)
    dy = jax.vmap(jax.grad(lambda v: numeric_inverse(fn.g, v)))(y[1:])
    np.testing.assert_allclose(np.asarray(dy), np.asarray(jax.vmap(jax.grad(fn.g_inverse))(y[1:])), rtol=1e-9)


def test_a_user_function_without_inverse_is_swept_differentiated_and_registered():
    """g(r) = r / (1 + r) (increasing, < 1), given alone: its step uses the numeric inverse."""

    @register_predefined_time_function("rational")
    @jax.tree_util.register_dataclass
    @__import__("dataclasses").dataclass(frozen=True)
    class Rational(PredefinedTimeFunction):
        scale: jax.Array

        def g(self, r):
            return r / (r + self.scale)

    try:
        fn = Rational(scale=jnp.asarray(1.0))
        e = jnp.array([2.0, -0.5])
        # by hand: g^-1(y) = s y / (1 - y)
        y = e * 0 + jnp.abs(e) / (jnp.abs(e) + 1.0) - 1e-2 / T
        np.testing.assert_allclose(np.asarray(fn.exact_step(e, T, 1e-2)), np.sign(e) * y / (1 - y), rtol=1e-14)
        grad = jax.grad(lambda s: Rational(scale=s).exact_step(jnp.asarray(2.0), T, 1e-2))(1.0)
        h = 1e-6
        fd = (float(Rational(jnp.asarray(1.0 + h)).exact_step(jnp.asarray(2.0), T, 1e-2))
              - float(Rational(jnp.asarray(1.0 - h)).exact_step(jnp.asarray(2.0), T, 1e-2))) / (2 * h)
        np.testing.assert_allclose(float(grad), fd, rtol=1e-6)
        batched = jax.vmap(lambda s: Rational(scale=s).exact_step(jnp.asarray(2.0), T, 1e-2))(jnp.array([0.5, 1.0]))
        assert batched.shape == (2,)
        assert PREDEFINED_TIME_FUNCTIONS["rational"] is Rational
    finally:
        PREDEFINED_TIME_FUNCTIONS.pop("rational", None)
    with pytest.raises(TypeError, match="subclass of PredefinedTimeFunction"):
        register_predefined_time_function("bad", dict)


def test_exact_step_gradients_match_central_differences():
    """d e_{k+1} / d(T, rho2) through the closed-form step, against central differences."""

    def step(T_, rho2):
        return ArctanFunction(rho2=rho2).exact_step(jnp.asarray(0.8), T_, 1e-3)

    grads = jax.grad(step, argnums=(0, 1))(jnp.asarray(T), jnp.asarray(0.4))
    h = 1e-6
    fd_T = (float(step(T + h, 0.4)) - float(step(T - h, 0.4))) / (2 * h)
    fd_rho = (float(step(T, 0.4 + h)) - float(step(T, 0.4 - h))) / (2 * h)
    np.testing.assert_allclose([float(g) for g in grads], [fd_T, fd_rho], rtol=1e-6)


@pytest.mark.parametrize("fn", [PAPER, ARCTAN], ids=["paper", "arctan"])
def test_float32_steps_stay_finite(fn):
    fn32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), fn)
    e = jnp.array([-50.0, -1.0, 0.0, 1e-3, 3.0, 1e4], jnp.float32)
    for step in (fn32.exact_step(e, jnp.float32(T), jnp.float32(1e-3)),
                 exact_step(fn32.g, lambda y: numeric_inverse(fn32.g, y), e, jnp.float32(T), jnp.float32(1e-3))):
        assert step.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(step)))
        assert bool(jnp.all(jnp.abs(step) <= jnp.abs(e)))
