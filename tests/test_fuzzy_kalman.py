import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import fmomr_jax as fm
from fmomr_jax.model import fuzzy, kalman


def paper_rules():
    c = jnp.repeat(jnp.array([-100.0, -50.0, 0.0, 50.0, 100.0])[:, None], 4, axis=1)
    return c, jnp.full_like(c, 5.0)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_normalised_firing_finite_and_sums_to_one_far_out(dtype):
    c, s = paper_rules()
    for speed in (1e4, -1e4, 0.0, 173.0):
        x = jnp.array([speed, -speed, speed, 0.5 * speed], dtype)
        zeta = fuzzy.normalised_firing(x, c.astype(dtype), s.astype(dtype))
        assert np.all(np.isfinite(np.asarray(zeta)))
        np.testing.assert_allclose(float(jnp.sum(zeta)), 1.0, rtol=1e-6)
    # the plain product really does underflow there (why we use the log domain)
    f = jnp.prod(jnp.exp(-(((jnp.full(4, 1e4) - c) / s) ** 2)), axis=1)
    assert float(jnp.sum(f)) == 0.0


@pytest.mark.extended
def test_written_out_softmax_equals_jax_nn_softmax_values_and_gradient():
    """normalised_firing writes the max and sum out for a few rules (performance)."""
    import jax

    c, s = paper_rules()
    rng = np.random.default_rng(4)
    for x in [*rng.uniform(-150, 150, (20, 4)), np.array([1e4, -1e4, 1e4, 5e3])]:
        x = jnp.asarray(x)
        ours = fuzzy.normalised_firing(x, c, s)
        reference = jax.nn.softmax(fuzzy.log_firing(x, c, s))
        np.testing.assert_allclose(ours, reference, rtol=1e-14, atol=1e-300)
        jac = jax.jacrev(fuzzy.normalised_firing)(x, c, s)
        jac_ref = jax.jacrev(lambda v: jax.nn.softmax(fuzzy.log_firing(v, c, s)))(x)
        np.testing.assert_allclose(jac, jac_ref, rtol=1e-12, atol=1e-300)
    log_f = fuzzy.log_firing(jnp.array([3.0, -7.0, 11.0, 0.5]), c, s)
    np.testing.assert_allclose(log_f, -jnp.sum(((jnp.array([3.0, -7.0, 11.0, 0.5]) - c) / s) ** 2, axis=1),
                               rtol=1e-15)


def test_grid_rule_base_has_625_rules():
    c = fuzzy.grid_centres([-100.0, -50.0, 0.0, 50.0, 100.0])
    assert c.shape == (625, 4)
    zeta = fuzzy.normalised_firing(jnp.array([10.0, -60.0, 99.0, 0.0]), c, jnp.full_like(c, 5.0))
    np.testing.assert_allclose(float(jnp.sum(zeta)), 1.0)


@pytest.mark.extended
def test_adaptation_drives_estimate_to_a_constant_disturbance():
    """Law (19) on the wheel-error dynamics it was derived for (Lyapunov function (32)):
    M e_w' = -k_d e_w - (F - F_hat), F constant; F_hat = theta^T zeta must converge to F."""
    from fmomr_jax.model.dynamics import inertia_matrix

    M = inertia_matrix(0.05, 0.16, 0.12, 5.5, 6.921, 6.921)
    Minv = jnp.linalg.inv(M)
    load = jnp.array([8.0, -5.0, 3.0, 6.0])
    c, s = paper_rules()
    speed = jnp.array([20.0, -20.0, 20.0, -20.0])  # a constant operating point
    zeta = fuzzy.normalised_firing(speed, c, s)
    weights, e, dt = jnp.zeros((5, 4)), jnp.zeros(4), 1e-3
    for _ in range(40_000):
        f_hat = fuzzy.network_output(weights, zeta)
        e = e + dt * (Minv @ (-2.0 * e - (load - f_hat)))
        weights = fuzzy.adapt(weights, zeta, -e, 0.01, dt)  # e_w = omega_d - omega: here -e
    np.testing.assert_allclose(np.asarray(fuzzy.network_output(weights, zeta)), np.asarray(load), rtol=0.02, atol=0.05)


def test_gain_converges_to_the_riccati_solution():
    Q, R, dt = np.array([20.0, 5.0, 1.0]), np.array([0.01, 0.02, 0.005]), 1e-3
    # P- from the DARE with A = C = I, process noise Ts^2 Q, measurement noise R
    prior = scipy.linalg.solve_discrete_are(np.eye(3), np.eye(3), np.diag(dt**2 * Q), np.diag(R))
    K_dare = np.diag(prior @ np.linalg.inv(prior + np.diag(R)))
    est, cov = jnp.zeros(3), jnp.asarray(R)
    for _ in range(3000):
        p_est, p_cov = kalman.predict(est, cov, jnp.zeros(3), jnp.asarray(Q), dt)
        est, cov, gain = kalman.update(p_est, p_cov, jnp.zeros(3), jnp.asarray(R))
    np.testing.assert_allclose(np.asarray(gain), K_dare, rtol=1e-8)
    np.testing.assert_allclose(kalman.steady_state_gain(Q, R, dt), K_dare, rtol=1e-8)
    # the paper's Table 3 values give the steady gain of docs/model.md §8 (0.0437 per axis)
    np.testing.assert_allclose(kalman.steady_state_gain([20.0] * 3, [0.01] * 3, 1e-3), 0.0437, atol=1e-4)


def test_filter_beats_the_raw_measurement_with_noise():
    cfg = fm.load_config("paper", sets=["settings.t_final=2", "settings.record=true"])
    s = fm.simulate(cfg.params, cfg.settings).series
    pose, meas, est = (np.asarray(s[k])[200:, :2] for k in ("pose", "measured", "estimate"))
    rmse_meas = np.sqrt(np.mean((meas - pose) ** 2))
    rmse_est = np.sqrt(np.mean((est - pose) ** 2))
    assert rmse_est < 0.5 * rmse_meas, (rmse_est, rmse_meas)
    np.testing.assert_allclose(rmse_meas, 0.1, rtol=0.1)  # the injected std
