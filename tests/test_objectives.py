"""Objectives (issue 4): values against a numpy recomputation from the recorded series,
reverse-mode gradients against central finite differences (float64), checkpointed against
plain gradients, finite float32 gradients, and the batch aggregates."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.experiments import objectives as ob

PATHS = ("outer.T_y", "predefined_time.m_y", "predefined_time.sigma_y", "inner.k_d")
# A short horizon with every term active: errors on all axes, moving wheels, a smooth torque limit
# that the transient reaches, and a late target (0.1 T) inside the horizon.
SETS = ["settings.t_final=0.1", "limits.torque=3e3", "settings.saturation=smooth",
        "initial.pose=[0.05, 0.9, 0.05]", "initial.wheel_speed=[5, -5, 10, 0]"]
OBJECTIVE = ob.Objective(iae=1.0, ise=1.0, itae=1.0, outside=1.0, late=1.0, effort=1e-8, twist_effort=1e-4, saturation=1.0,
                         late_fraction=0.1, late_width=0.01, saturation_ratio=0.5, saturation_width=0.1)


@pytest.fixture(scope="module")
def case():
    return fm.load_config("nominal", sets=SETS)


def _terms_vector(case, settings, objective=OBJECTIVE):
    def f(x):
        p = fm.replace(case.params, **{path: x[i] for i, path in enumerate(PATHS)})
        _, terms = ob.rollout(p, settings, objective)
        return jnp.concatenate([jnp.ravel(terms[name]) for name in ob.TERMS])

    return f


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


@pytest.mark.extended
def test_terms_equal_a_numpy_recomputation_from_the_recorded_series(case):
    s = case.settings
    series = fm.simulate(case.params, s.replace(record=True)).series
    e, t = np.asarray(series["error"]), np.asarray(series["t"])
    torque, twist = np.asarray(series["torque"]), np.asarray(series["twist"])
    a, dt, band, T = np.abs(e), s.dt, s.band, np.array([1.0, 0.5, 1.0])
    outside = _sigmoid((a - band) / (0.1 * band))
    expected = {
        "iae": a.sum(0) * dt,
        "ise": (a**2).sum(0) * dt,
        "itae": (t[:, None] * a).sum(0) * dt,
        "outside": outside.sum(0) * dt,
        "late": (_sigmoid((t[:, None] - 0.1 * T) / 0.01) * outside).sum(0) * dt,
        "effort": (torque**2).mean(1).sum() * dt / s.t_final,
        "twist_effort": (twist**2).sum(1).sum() * dt / s.t_final,
        # only the torque is limited (3e3 N m): 4 of the 11 limited channels
        "saturation": (_sigmoid((np.abs(torque) / 3e3 - 0.5) / 0.1).sum(1) / 11).sum() * dt / s.t_final,
    }
    assert np.isfinite(twist).all()
    _, terms = ob.rollout(case.params, s, OBJECTIVE)
    for name in ob.TERMS:
        np.testing.assert_allclose(np.asarray(terms[name]), expected[name], rtol=1e-11, err_msg=name)
    assert float(terms["saturation"]) > 0.01 and np.all(np.asarray(terms["late"])[:2] > 0)


@pytest.mark.extended
def test_gradients_match_central_differences(case):
    """d(term)/d(T_y, m_y, sigma_y, k_d) by reverse mode against central differences, float64."""
    f = _terms_vector(case, case.settings)
    x0 = jnp.array([0.5, 0.2, 0.2, 2.0])
    jac = np.asarray(jax.jacrev(f)(x0))
    f_jit = jax.jit(f)
    fd = np.empty_like(jac)
    # Relative steps: small where the terms curve fast (the band and saturation sigmoids), larger
    # for k_d, whose effect is small enough that a tiny step drowns in round-off.
    for i, rel in enumerate([1e-6, 1e-6, 1e-6, 1e-4]):
        h = rel * float(x0[i])
        step = jnp.zeros(4).at[i].set(h)
        fd[:, i] = (np.asarray(f_jit(x0 + step)) - np.asarray(f_jit(x0 - step))) / (2 * h)
    # Each term depends on every parameter (no column is all zeros), including k_d.
    assert np.all(np.abs(jac).max(axis=0) > 0)
    names = [name for name in ob.TERMS for _ in range(3 if name in ob.AXIS_TERMS else 1)]
    for row, name in enumerate(names):
        scale = np.abs(fd[row]).max()  # per term (they differ by orders of magnitude)
        np.testing.assert_allclose(jac[row], fd[row], rtol=1e-4, atol=1e-6 * scale, err_msg=name)


@pytest.mark.extended
def test_checkpointed_and_plain_gradients_agree(case):
    def grad(segments):
        settings = case.settings.replace(checkpoint_segments=segments)

        def loss(x):
            p = fm.replace(case.params, **{path: x[i] for i, path in enumerate(PATHS)})
            return ob.run_loss(ob.rollout(p, settings, OBJECTIVE)[1], OBJECTIVE)

        return np.asarray(jax.grad(loss)(jnp.array([0.5, 0.2, 0.2, 2.0])))

    plain, checkpointed = grad(0), grad(10)
    assert np.all(plain != 0)
    np.testing.assert_allclose(checkpointed, plain, rtol=1e-10)


@pytest.mark.extended
def test_float32_gradients_are_finite(case):
    settings = case.settings.replace(dtype="float32")

    def loss(x):
        p = fm.replace(case.params, **{path: x[i] for i, path in enumerate(PATHS)})
        return ob.run_loss(ob.rollout(p, settings, OBJECTIVE)[1], OBJECTIVE)

    value, g = jax.value_and_grad(loss)(jnp.array([0.5, 0.2, 0.2, 2.0]))
    assert value.dtype == jnp.float32
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)


def test_aggregates_against_numpy():
    losses = jnp.array([1.0, 4.0, 2.0, 8.0, 3.0, 5.0, 7.0, 6.0])
    mean = float(ob.aggregate(losses, ob.Objective(aggregate="mean")))
    assert mean == pytest.approx(4.5)
    # CVaR_0.75: mean of the worst ceil(0.25 * 8) = 2 runs
    assert float(ob.aggregate(losses, ob.Objective(aggregate="cvar", cvar_alpha=0.75))) == pytest.approx(7.5)
    soft = [float(ob.aggregate(losses, ob.Objective(aggregate="soft_max", temperature=tau))) for tau in (100.0, 1.0, 0.01)]
    assert mean < soft[0] < soft[1] < soft[2] <= 8.0
    assert soft[2] == pytest.approx(8.0 - 0.01 * np.log(8), abs=1e-6)  # tau log(mean exp) -> max - tau log n
    np.testing.assert_allclose(soft[1], np.log(np.mean(np.exp(np.asarray(losses)))), rtol=1e-12)


def test_default_segments_is_the_divisor_nearest_the_square_root():
    assert ob.default_segments(10_000) == 100
    assert ob.default_segments(2_000) == 40
    assert ob.default_segments(7) in (1, 7)


def test_the_late_margin_penalises_a_run_that_settles_at_095_T_only_below_a_margin_of_1():
    """An error outside the band until 0.95 T and inside after: with late_fraction (the margin)
    0.9 the late term is 0.05 T of soft time outside; with 1.0 only the sigmoid's tail is left."""
    cfg = fm.load_config("nominal", sets=["settings.t_final=2.0"])
    settings, T = cfg.settings, jnp.array([1.0, 0.5, 1.0])

    def late(fraction):
        objective = ob.Objective(late_fraction=fraction)
        zeros = {"healthy": jnp.asarray(True), "torque": jnp.zeros(4), "twist": jnp.zeros(3),
                 "wheel_speed_d": jnp.zeros(4)}

        def body(acc, k):
            t = k * settings.dt
            error = jnp.where(t < 0.95 * T, 0.5, 0.0)  # settles at 0.95 T on every axis
            return ob.accumulate_terms(acc, t=t, error=error, sample=zeros, params=cfg.params, bound=T,
                                       settings=settings, objective=objective), None

        acc, _ = jax.lax.scan(body, ob.init_terms(jnp.float64), jnp.arange(settings.n_steps, dtype=jnp.float64))
        return np.asarray(acc["late"])

    np.testing.assert_allclose(late(0.9), 0.05 * np.asarray(T), rtol=0.05)
    # Margin 1: only the sigmoids' tails are left. The time sigmoid's before T integrates to
    # w ln(1 + exp(-0.05 T / w)), w = late_width; the band sigmoid's once inside is at most
    # s(-1 / band_softness) per second; plus one sample of the sum's rounding up.
    o = ob.Objective()
    tail = (o.late_width * np.log1p(np.exp(-0.05 * np.asarray(T) / o.late_width))
            + jax.nn.sigmoid(-1.0 / o.band_softness) * settings.t_final + settings.dt * 0.01)
    assert np.all(late(1.0) <= tail), (late(1.0), tail)
    assert np.all(late(1.0) < 0.04 * late(0.9))
