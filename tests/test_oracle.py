"""Every branch of the JAX loop against the NumPy loop (``fmomr_jax.engine.numpy_loop``), an
independent implementation written from docs/model.md that shares no code with it.

Each case is one static configuration; together they take every value of every setting the
loop has (controller, discretization, plant, saturation, coupling, substeps, reference,
uncertainty reading, filter, injected noise). All run from the same six starts, chosen to
exercise what a well-behaved start never reaches: headings beyond +-pi, a yaw rate far from
zero, a run that leaves the band and returns, and a run that fails (each case checks that its
runs did what it is there for). Metrics and the whole final state must agree to 1e-9 of each
quantity's scale; the status codes exactly.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close_to_scale

import fmomr_jax as fm
from fmomr_jax.engine import numpy_loop as nl

TWO_PI = 2.0 * np.pi
# (X, Y, theta) and wheel speeds; the reference starts at (0, 1, 0) (circle, line, figure 8 alike
# in Y only: the line starts at (0, r), the figure eight at (0, 0)).
POSES = np.array([
    [0.0, 0.0, 0.0],  # the paper's start
    [0.3, 0.8, 4.0],  # heading beyond pi: e_theta = 2 pi - 4 = 2.28, not -4
    [-0.2, 1.1, TWO_PI - 0.1],  # heading near 2 pi: e_theta = 0.1
    [0.1, 1.0, -3.5],  # heading beyond -pi, spinning
    [0.0, 1.0, 0.0],  # on the circle, spinning fast: leaves the band and returns
    [1.2, -0.6, 2.5],  # far: the largest transient (fails where a case sets a threshold for it)
])
WHEELS = np.array([
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 0.0],
    [5.0, -5.0, 5.0, -5.0],
    [-20.0, 20.0, 20.0, -20.0],  # w_z = R/(4L) * 80 = 3.6 rad/s
    [-300.0, 300.0, 300.0, -300.0],  # w_z = 54 rad/s
    [-10.0, 30.0, -10.0, 30.0],
])
SEEDS = np.arange(len(POSES)) + 7  # each run its own noise stream
STATE = ("pose", "wheel_speed", "compensator", "estimate", "estimator", "measured_velocity",
         "wheel_speed_d_prev", "status")
# The literal law with the paper's gains (m = sigma = 0.2) has gains up to e^12.5: sampled, it
# amplifies rounding by orders of magnitude per sample, so two correct loops part after ~0.1 s.
# Milder gains (and a torque limit, else the literal wheel law overflows at once) keep the
# explicit branch healthy and comparable over the whole horizon.
MILD = ["predefined_time.m_x=0.4", "predefined_time.m_y=0.4", "predefined_time.m_theta=0.4", "predefined_time.sigma_x=0.6",
        "predefined_time.sigma_y=0.6", "predefined_time.sigma_theta=0.6", "predefined_time.m_w=0.4", "predefined_time.sigma_w=0.6"]

# name: (config --set items, what the case must show in its runs)
CASES = {
    "ptc-exact-filter-circle": (["settings.divergence_wheel_speed=2e4"], {"diverged", "left_and_returned"}),
    "ptc-explicit-coupling-substeps2-paper_alt": (
        ["settings.discretization=explicit", "settings.coupling=true", "settings.substeps=2",
         "settings.uncertainty=paper_alt", "limits.twist=2", "limits.torque=1e3", *MILD], set()),
    "ptc-explicit-unlimited-fails": (["settings.discretization=explicit", "settings.t_final=0.03"],
                                     {"non-finite", "diverged", "fails_at_start"}),
    "ptc_no_fnn-kinematic-smooth-line-noise": (
        ["settings.controller=ptc_no_fnn", "settings.plant=kinematic", "settings.saturation=smooth",
         "settings.reference=line", "noise.enabled=true", "limits.twist=3", "limits.wheel_speed=120"], set()),
    "ptc_no_fnn-kinematic-explicit-coupling-nofilter": (
        ["settings.controller=ptc_no_fnn", "settings.plant=kinematic", "settings.discretization=explicit",
         "settings.coupling=true", "settings.filter=false", *MILD], set()),
    "smc-nofilter-noise-figure8-paper_alt": (
        ["settings.controller=smc", "settings.filter=false", "noise.enabled=true", "settings.reference=figure8",
         "settings.uncertainty=paper_alt", "limits.twist=2", "limits.torque=1e4"], {"fails_mid_run"}),
    "fpfnnsmc-coupling-substeps3-noise-none": (
        ["settings.controller=fpfnnsmc", "settings.coupling=true", "settings.substeps=3", "noise.enabled=true",
         "settings.uncertainty=none", "limits.torque=3e3", "limits.wheel_speed=100"], set()),
    "ptc-smooth-noise-filter": (
        ["settings.saturation=smooth", "noise.enabled=true", "limits.twist=4", "limits.wheel_speed=150",
         "limits.torque=5e3"], set()),
    # The arctangent predefined-time function in both loops, a different rho2 on each axis. The
    # literal law chatters about e = 0 with amplitude (Ts/T)^(1/(1 - rho2)), where the sampled map
    # expands rounding: rho2 = 0.9 keeps that below 1e-25, so both loops stay comparable.
    "ptc-arctan-exact-filter": (
        ["components.predefined_time=arctan", "predefined_time.rho2=[0.3, 0.5, 0.4, 0.6]",
         "settings.divergence_wheel_speed=2e4"], set()),
    "ptc_no_fnn-arctan-explicit-kinematic-coupling": (
        ["settings.controller=ptc_no_fnn", "components.predefined_time=arctan", "predefined_time.rho2=0.9",
         "settings.discretization=explicit", "settings.plant=kinematic", "settings.coupling=true",
         "limits.twist=3"], set()),
}


def noise_draws(seeds, n):
    """The JAX loop's standard normal draws, ``(B, n, 2, 3)``: normal(fold_in(key(seed), k), (2, 3))."""
    def one(seed):
        key = jax.random.key(seed)
        return jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(key, k), (2, 3), jnp.float64))(
            jnp.arange(n, dtype=jnp.int32))
    return np.stack([np.asarray(one(int(s))) for s in seeds])


def both_loops(sets, t_final=0.2):
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={t_final}", *sets])
    params = fm.replace(cfg.params, **{"initial.pose": jnp.asarray(POSES), "initial.wheel_speed": jnp.asarray(WHEELS),
                                       "noise.seed": jnp.asarray(SEEDS)})
    ours = fm.simulate_batch(params, cfg.settings)
    noise = noise_draws(SEEDS, cfg.settings.n_steps) if cfg.params.sensor.enabled else None
    metrics, state = nl.simulate_batched(nl.constants(cfg.params, cfg.settings), POSES, wheel_speeds=WHEELS,
                                         noise=noise)
    return cfg, ours, metrics, state


# The four slowest cases (7-12 s each on 2 cores) are extended checks; the rest cover the same
# controllers, discretizations and noise in the default suite.
EXTENDED = {"ptc-smooth-noise-filter", "ptc_no_fnn-kinematic-smooth-line-noise", "fpfnnsmc-coupling-substeps3-noise-none",
            "ptc-explicit-coupling-substeps2-paper_alt"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.extended] if n in EXTENDED else []) for n in CASES])
def test_jax_loop_equals_the_numpy_loop(name):
    sets, shows = CASES[name]
    cfg, ours, metrics, state = both_loops(sets)
    assert set(metrics) == set(ours.metrics)
    np.testing.assert_array_equal(np.asarray(ours.metrics["status"]), metrics["status"])
    for key, value in ours.metrics.items():
        assert_close_to_scale(value, metrics[key], key)
    for key in STATE:
        assert_close_to_scale(getattr(ours.final_state, key), state[key], key)

    status = np.asarray(metrics["status"])
    e0, settling = np.asarray(metrics["e0"]), np.asarray(metrics["settling_time"])
    # Every case starts beyond +-pi and wraps the heading error.
    np.testing.assert_allclose(e0[1, 2], TWO_PI - 4.0, rtol=1e-12)
    np.testing.assert_allclose(e0[3, 2], 3.5 - TWO_PI, rtol=1e-12)
    # No case may be vacuous: most runs must be healthy for a while (a run's peaks count only
    # healthy steps), unless the case is there to fail at once.
    if "fails_at_start" not in shows:
        assert np.sum(np.asarray(metrics["peak_wheel_speed"]) > 0) >= 4, status
    if "fails_mid_run" in shows:  # healthy for a while (it has peaks), then flagged and frozen
        assert np.any((status != nl.STATUS_OK) & (np.asarray(metrics["peak_wheel_speed"]) > 0)), status
    for code, label in ((nl.STATUS_DIVERGED, "diverged"), (nl.STATUS_NONFINITE, "non-finite")):
        if label in shows:
            assert np.any(status == code), status
    if "left_and_returned" in shows:  # inside the band at t = 0, settled later
        inside = np.abs(e0) <= cfg.settings.band
        assert np.any(inside & (settling > 0)), settling
    assert np.all(np.isfinite(np.asarray(ours.final_state.pose)))  # frozen runs keep their last finite state


def test_cases_cover_every_setting():
    """The cases take every value of every static setting the NumPy loop implements."""
    seen = {name: set() for name in (*nl.CHOICES, "controller", "coupling", "filter", "noise", "substeps")}
    functions = set()
    for sets, _ in CASES.values():
        cfg = fm.load_config("nominal", sets=["settings.t_final=0.2", *sets])
        k = nl.constants(cfg.params, cfg.settings)  # the controller and filter: components of the params
        for name in seen:
            seen[name].add(getattr(k, name) if hasattr(k, name) else getattr(cfg.settings, name))
        functions.add((k.function, cfg.settings.discretization))
    assert functions == {(f, d) for f in ("paper", "arctan") for d in ("exact", "explicit")}
    for name, allowed in {**nl.CHOICES, "controller": nl.CONTROLLERS}.items():
        assert seen[name] == set(allowed), name
    assert seen["coupling"] == seen["filter"] == seen["noise"] == {False, True}
    assert len(seen["substeps"]) >= 2
