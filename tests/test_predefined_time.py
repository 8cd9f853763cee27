import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmomr_jax.model.predefined_time import band_entry_time, exact_rate, explicit_rate, h, h_inverse, phi

M, SIGMA, T = 0.2, 0.2, 0.5


def continuous_solution(e0, t, T=T, m=M, sigma=SIGMA):
    """e(t) = sign(e0) h^-1(max(h(|e0|) - t/T, 0)), the nominal solution of e' = -phi(e)/T."""
    hv = 1.0 - math.exp(-abs(e0) ** (2 * m) / (2 * sigma**2)) - t / T
    if hv <= 0:
        return 0.0
    return math.copysign((-2 * sigma**2 * math.log(1 - hv)) ** (1 / (2 * m)), e0)


def test_h_and_inverse_roundtrip():
    a = jnp.array([1e-6, 1e-3, 0.02, 0.3, 1.0, 2.0])
    np.testing.assert_allclose(h_inverse(h(a, M, SIGMA), M, SIGMA), a, rtol=1e-9)


def test_phi_is_one_over_h_prime():
    a = jnp.array([0.01, 0.1, 0.5, 1.0])
    dh = jax.vmap(jax.grad(lambda x: h(x, M, SIGMA)))(a)
    np.testing.assert_allclose(phi(a, M, SIGMA), 1.0 / dh, rtol=1e-10)


@pytest.mark.parametrize("e0", [1.0, -0.7, 0.05, 2.5])
@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_exact_flow_follows_the_continuous_solution_and_hits_zero(e0, dt):
    e = jnp.asarray(e0)
    n_zero = math.ceil(T * (1.0 - math.exp(-abs(e0) ** (2 * M) / (2 * SIGMA**2))) / dt)
    for k in range(n_zero + 3):
        np.testing.assert_allclose(float(e), continuous_solution(e0, k * dt), rtol=1e-9, atol=1e-12)
        if k >= n_zero:
            assert float(e) == 0.0  # exactly zero from sample ceil(T h(e0)/Ts) on
        else:
            assert float(e) != 0.0
        e = e - dt * exact_rate(e, T, M, SIGMA, dt)
    assert n_zero <= math.ceil(T / dt)  # the bound holds in discrete time


def test_exact_rate_tends_to_the_literal_law():
    e = jnp.array([0.05, 0.3, -0.8])
    target = np.asarray(explicit_rate(e, T, M, SIGMA))
    errors = [np.max(np.abs(np.asarray(exact_rate(e, T, M, SIGMA, dt)) / target - 1)) for dt in (1e-6, 1e-7, 1e-8)]
    # first order in Ts once Ts is below the fastest local time scale T/phi'(e)
    assert errors[1] < errors[0] / 5 and errors[2] < errors[1] / 5 and errors[2] < 2e-3, errors


def test_exact_rate_never_overshoots():
    e = jnp.linspace(-3, 3, 601)
    dt = 1e-3
    r = exact_rate(e, T, M, SIGMA, dt)
    assert np.all(np.abs(np.asarray(r)) <= np.abs(np.asarray(e)) / dt * (1 + 1e-12))
    assert np.all(np.sign(np.asarray(r)) == np.sign(np.asarray(e)))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_finite_at_huge_errors(dtype):
    e = jnp.array([1e6, -1e6, 1e3, 0.0], dtype)
    r = exact_rate(e, jnp.asarray(T, dtype), jnp.asarray(M, dtype), jnp.asarray(SIGMA, dtype), jnp.asarray(1e-3, dtype))
    assert r.dtype == dtype
    assert np.all(np.isfinite(np.asarray(r)))
    g = jax.grad(lambda x: jnp.sum(exact_rate(x, jnp.asarray(T, dtype), jnp.asarray(M, dtype), jnp.asarray(SIGMA, dtype),
                                              jnp.asarray(1e-3, dtype))))(e)
    assert np.all(np.isfinite(np.asarray(g)))


def test_gradients_finite_at_zero_error():
    def f(p):
        e = jnp.array([0.0, 1e-9, 0.4])
        return jnp.sum(exact_rate(e, p[0], p[1], p[2], 1e-3) + h(jnp.abs(e), p[1], p[2]))

    g = jax.grad(f)(jnp.array([T, M, SIGMA]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_band_entry_time_formula():
    band = 0.02
    e0 = 1.0
    expected = T * ((1 - math.exp(-(e0 ** (2 * M)) / (2 * SIGMA**2))) - (1 - math.exp(-(band ** (2 * M)) / (2 * SIGMA**2))))
    np.testing.assert_allclose(band_entry_time(jnp.asarray(e0), band, T, M, SIGMA), expected, rtol=1e-12)
    assert float(band_entry_time(jnp.asarray(0.01), band, T, M, SIGMA)) == 0.0
