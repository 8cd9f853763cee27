import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import spy_for_batch, tree_allclose, unchecked_replace

import fmomr_jax as fm
from fmomr_jax.engine.metrics import STATUS_OK
from fmomr_jax.model.predefined_time import band_entry_time


def test_paper_preset_default_start_settles_y_before_T():
    cfg = fm.load_config("paper", sets=["settings.t_final=1.0"])
    m = fm.simulate(cfg.params, cfg.settings).metrics
    assert int(m["status"]) == STATUS_OK
    assert float(m["settling_time"][1]) < 0.5  # e_y in the 0.05 band before T_y
    assert bool(m["within_bound"][1])
    np.testing.assert_allclose(m["e0"], [0.0, 1.0, 0.0])


def test_nominal_matches_the_reference_loop_of_model_md(nominal):
    """docs/model.md §4: e_y enters 0.02 at about 0.04 s; limits 5 m/s, 1e4 N m: about 0.36 s."""
    m = fm.simulate(nominal.params, nominal.settings).metrics
    assert 0.03 <= float(m["settling_time"][1]) <= 0.06
    p = fm.replace(nominal.params, **{"limits.twist": jnp.full(3, 5.0), "limits.torque": jnp.full(4, 1e4)})
    m = fm.simulate(p, nominal.settings).metrics
    assert 0.3 <= float(m["settling_time"][1]) <= 0.42
    assert float(m["peak_torque"]) <= 1e4


@pytest.mark.extended
def test_explicit_law_diverges_without_spoiling_a_healthy_neighbour():
    cfg = fm.load_config("nominal", sets=["settings.discretization=explicit", "settings.t_final=0.5"])
    p = cfg.params
    limited = fm.replace(p, **{"limits.twist": jnp.full(3, 5.0), "limits.torque": jnp.full(4, 1e4)})
    alone = fm.simulate(limited, cfg.settings).metrics
    diverging = fm.simulate(p, cfg.settings).metrics  # no exception
    assert int(diverging["status"]) != STATUS_OK
    assert int(alone["status"]) == STATUS_OK
    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), p, limited)
    both = fm.simulate_batch(batch, cfg.settings).metrics
    assert int(both["status"][0]) != STATUS_OK and int(both["status"][1]) == STATUS_OK
    assert tree_allclose(jax.tree_util.tree_map(lambda x: x[1], both), alone, rtol=1e-12, atol=1e-14)


def test_a_nan_input_is_refused_at_the_door_and_frozen_and_flagged_when_traced(nominal):
    poses = jnp.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.2, 0.1, 0.0]])
    with pytest.raises(fm.ConfigError, match=r"^initial\.pose = nan is not finite \(run 1 of 3\)"):
        fm.simulate_initial_conditions(nominal.params, nominal.settings, poses)
    # Traced (inside a user's jit) the value is not checked: that run is frozen and flagged, and
    # the others are unharmed.
    run = jax.jit(lambda p: fm.simulate_initial_conditions(nominal.params, nominal.settings, p).metrics)
    m = run(poses)
    assert list(np.asarray(m["status"])) == [0, 2, 0]
    assert np.all(np.isnan(np.asarray(m["settling_time"][1])))
    assert np.all(np.isfinite(np.asarray(m["iae"])[[0, 2]]))


def test_kinematic_loop_enters_the_band_at_the_analytic_time():
    """Perfect velocity tracking: band entry equals t_b(e0) within one sample, random e0."""
    cfg = fm.load_config("nominal", sets=["settings.plant=kinematic", "settings.filter=false", "settings.t_final=1.0"])
    rng = np.random.default_rng(1)
    n = 12
    # random position offsets (heading on the reference), then random headings alone
    xy = np.column_stack([rng.uniform(-1.5, 1.5, n), 1.0 + rng.uniform(-1.5, 1.5, n), np.zeros(n)])
    th = np.column_stack([np.zeros(n), np.ones(n), rng.uniform(-1.5, 1.5, n)])
    poses = jnp.asarray(np.vstack([xy, th]))
    m = fm.simulate_initial_conditions(cfg.params, cfg.settings, poses).metrics
    dt = cfg.settings.dt
    T = np.array([1.0, 0.5, 1.0])
    predicted = np.asarray(band_entry_time(m["e0"], 0.02, jnp.asarray(T), 0.2, 0.2))
    settle = np.asarray(m["settling_time"])
    checked = np.abs(np.asarray(m["e0"])) > 0.02
    assert checked.sum() >= 2 * n
    diff = (settle - predicted)[checked]
    assert np.all(diff >= -1e-9) and np.all(diff <= dt + 1e-9), diff


@pytest.mark.extended
def test_vmap_equals_a_loop_of_single_runs():
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.05"])
    rng = np.random.default_rng(2)
    poses = jnp.asarray(np.column_stack([rng.uniform(-1, 1, 64), rng.uniform(0, 2, 64), rng.uniform(-1, 1, 64)]))
    batched = fm.simulate_initial_conditions(cfg.params, cfg.settings, poses).metrics
    for i in range(64):
        single = fm.simulate(fm.replace(cfg.params, **{"initial.pose": poses[i]}), cfg.settings).metrics
        assert tree_allclose(jax.tree_util.tree_map(lambda x: x[i], batched), single, rtol=1e-11, atol=1e-13), i


@pytest.mark.parametrize("own_seeds", [False, True])
@pytest.mark.extended
def test_a_noisy_batch_equals_its_single_runs_and_a_shared_seed_is_drawn_once(own_seeds, monkeypatch):
    told = spy_for_batch(monkeypatch)
    cfg = fm.load_config("paper", sets=["settings.t_final=0.3"])
    rng = np.random.default_rng(3)
    changes = {"initial.pose": jnp.asarray(rng.uniform(-0.5, 0.5, (8, 3)))}
    if own_seeds:
        changes["sensor.seed"] = jnp.arange(8, dtype=jnp.int32)
    params = fm.replace(cfg.params, **changes)
    batched = fm.simulate_batch(params, cfg.settings).metrics
    # The sensor is told what varies: with a shared seed it draws once (shared_draw), else per run.
    assert told and all(("seed" in varying) == own_seeds and "position_std" not in varying for varying in told)
    for i in range(8):
        single = fm.simulate(fm.replace(cfg.params, **{path: value[i] for path, value in changes.items()}),
                             cfg.settings).metrics
        assert np.all(np.asarray(single["floor_rms"]) > 1e-3)  # the noise is there
        assert tree_allclose(jax.tree_util.tree_map(lambda x: x[i], batched), single, rtol=1e-11, atol=1e-13), i


@pytest.mark.extended
def test_vmap_over_parameters_and_initial_conditions_together():
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.05"])
    T_y = jnp.array([0.3, 0.5, 0.8])
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.0], [0.0, 0.5, 0.3]])
    p = fm.replace(cfg.params, **{"outer.T_y": T_y, "initial.pose": poses})
    axes = fm.batch_axes(p)
    assert axes.outer.T_y == 0 and axes.initial.pose == 0 and axes.outer.T_x is None
    batched = fm.simulate_batch(p, cfg.settings).metrics
    for i in range(3):
        single = fm.simulate(fm.replace(cfg.params, **{"outer.T_y": T_y[i], "initial.pose": poses[i]}),
                             cfg.settings).metrics
        assert tree_allclose(jax.tree_util.tree_map(lambda x: x[i], batched), single, rtol=1e-11)


@pytest.mark.extended
def test_jit_equals_no_jit():
    cfg = fm.load_config("paper", sets=["settings.t_final=0.004", "settings.record=true"])
    jitted = fm.simulate(cfg.params, cfg.settings)
    with jax.disable_jit():
        plain = fm.simulate(cfg.params, cfg.settings)
    assert tree_allclose(jitted.metrics, plain.metrics, rtol=1e-10, atol=1e-12)
    assert tree_allclose(jitted.series, plain.series, rtol=1e-10, atol=1e-12)


@pytest.mark.extended
def test_no_recompilation_when_only_values_change():
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.01"])
    fm.simulate(cfg.params, cfg.settings)
    before = fm.simulate._cache_size()
    for T_y, pose in [(0.4, [0.1, 0.0, 0.0]), (0.9, [0.0, 0.3, 0.2])]:
        p = fm.replace(cfg.params, **{"outer.T_y": T_y, "initial.pose": jnp.asarray(pose)})
        fm.simulate(p, cfg.settings)
    other = fm.load_config("nominal", sets=["settings.t_final=0.01", "predefined_time.m_x=0.3", "limits.torque=500"])
    fm.simulate(other.params, other.settings)
    assert fm.simulate._cache_size() == before
    fm.simulate(cfg.params, cfg.settings.replace(band=0.03))  # a static change does compile
    assert fm.simulate._cache_size() == before + 1


@pytest.mark.parametrize("preset", ["paper", "nominal"])
def test_float32_is_finite(preset):
    cfg = fm.load_config(preset, sets=["settings.t_final=0.6", "settings.dtype=float32"])
    m = fm.simulate(cfg.params, cfg.settings).metrics
    assert m["iae"].dtype == jnp.float32
    assert int(m["status"]) == STATUS_OK
    assert np.all(np.isfinite(np.asarray(m["iae"])))
    assert float(m["settling_time"][1]) < 0.5


@pytest.mark.extended
def test_checkpointed_scan_equals_plain_scan():
    cfg = fm.load_config("paper", sets=["settings.t_final=0.1"])
    plain = fm.simulate(cfg.params, cfg.settings).metrics
    ckpt = fm.simulate(cfg.params, cfg.settings.replace(checkpoint_segments=10)).metrics
    assert tree_allclose(plain, ckpt, rtol=0, atol=0)


def test_metrics_from_the_series():
    """Metrics folded in the carry equal the same quantities computed from the time series."""
    cfg = fm.load_config("paper", sets=["settings.t_final=1.5", "settings.record=true"])
    r = fm.simulate(cfg.params, cfg.settings)
    e, t, dt = np.asarray(r.series["error"]), np.asarray(r.series["t"]), cfg.settings.dt
    m = {k: np.asarray(v) for k, v in r.metrics.items()}
    np.testing.assert_allclose(m["iae"], np.abs(e).sum(0) * dt, rtol=1e-10)
    np.testing.assert_allclose(m["ise"], (e**2).sum(0) * dt, rtol=1e-10)
    np.testing.assert_allclose(m["itae"], (t[:, None] * np.abs(e)).sum(0) * dt, rtol=1e-10)
    tau = np.asarray(r.series["torque"])
    np.testing.assert_allclose(m["peak_torque"], np.abs(tau).max())
    np.testing.assert_allclose(m["mean_torque"], np.abs(tau).mean(), rtol=1e-10)
    total_variation = np.abs(np.diff(tau, axis=0)).sum(0).mean()  # per wheel, averaged over the wheels
    np.testing.assert_allclose(m["torque_variation"], total_variation / ((len(t) - 1) * dt), rtol=1e-10)
    for i in range(3):
        outside = np.nonzero(np.abs(e[:, i]) > cfg.settings.band)[0]
        expected = 0.0 if outside.size == 0 else (outside[-1] + 1) * dt
        np.testing.assert_allclose(m["settling_time"][i], expected)
    np.testing.assert_allclose(m["overshoot"][1], min(e[:, 1].min(), 0.0))  # e0_y = 1 > 0
    late = t >= 0.5 - 0.5 * dt
    np.testing.assert_allclose(m["floor_rms"], np.sqrt((e[late] ** 2).mean(0)), rtol=1e-10)


@pytest.mark.parametrize("reference", ["line", "figure8"])
def test_other_references_track(reference):
    cfg = fm.load_config("nominal", sets=[f"settings.reference={reference}", "settings.t_final=2"])
    m = fm.simulate(cfg.params, cfg.settings).metrics
    assert int(m["status"]) == STATUS_OK
    assert np.all(np.isfinite(np.asarray(m["settling_time"])))


@pytest.mark.parametrize("uncertainty, limits", [("none", []), ("paper_alt", ["limits.twist=2"])])
def test_uncertainty_readings_run(uncertainty, limits):
    # The alternative reading's w3^2 term outgrows any torque from the unlimited exact-flow
    # transient (|omega| ~ 1e4 rad/s), so it is run under a twist limit.
    cfg = fm.load_config("nominal", sets=[f"settings.uncertainty={uncertainty}", "settings.t_final=1",
                                          "settings.coupling=true", *limits])
    m = fm.simulate(cfg.params, cfg.settings).metrics
    assert int(m["status"]) == STATUS_OK and float(m["settling_time"][1]) < 0.5


def test_reference_derivatives_match_finite_differences():
    from fmomr_jax.model.reference import REFERENCES

    for name, ref in REFERENCES.items():
        t = jnp.asarray(0.7)
        d = jax.jacfwd(lambda s: ref(s, jnp.asarray(1.3), jnp.asarray(0.8))[0])(t)
        np.testing.assert_allclose(d, ref(t, jnp.asarray(1.3), jnp.asarray(0.8))[1], rtol=1e-12, atol=1e-14, err_msg=name)


@pytest.mark.extended
def test_batch_results_convert_to_a_dataframe_and_plot_themselves():
    import matplotlib

    matplotlib.use("Agg")
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1"])
    T_y = jnp.array([0.3, 0.5, 0.8])
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.0], [np.nan, 0.5, 0.3]])
    # The NaN start set past the checks and run traced (a concrete NaN is refused at the door).
    p = unchecked_replace(fm.replace(cfg.params, **{"outer.T_y": T_y}), **{"initial.pose": poses})
    result = jax.jit(fm.simulate_batch, static_argnums=1)(p, cfg.settings)
    df = result.to_dataframe(p)
    assert len(df) == 3 and list(df["run"]) == [0, 1, 2]
    np.testing.assert_array_equal(df["outer.T_y"], np.asarray(T_y))
    np.testing.assert_array_equal(df["initial.pose.y"], np.asarray(poses[:, 1]))
    np.testing.assert_array_equal(df["settling_time.y"], np.asarray(result.metrics["settling_time"])[:, 1])
    assert list(df["status_name"]) == ["ok", "ok", "non-finite"]
    assert [fm.Status(s) for s in df["status"]] == [fm.Status.OK, fm.Status.OK, fm.Status.NONFINITE]
    assert list(df["within_bound.all"]) == list(np.asarray(result.metrics["within_bound"]).all(axis=1))
    ax = result.plot()
    assert len(ax.lines) == 6  # three axes' points and their bounds
    assert len(ax.lines[0].get_xdata()) == 2  # the failed run is left out

    one = fm.simulate(cfg.params, cfg.settings.replace(record=True))
    assert len(one.to_dataframe()) == 1
    assert len(one.plot().lines) == 3
    with pytest.raises(ValueError, match="settings.record = True"):
        fm.simulate(cfg.params, cfg.settings).plot()


def test_a_user_model_of_the_wrong_shape_or_dtype_is_one_clear_error_at_trace_time():
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.01"])

    def three_forces(omega, t):  # F must have one entry per wheel
        return omega[:3]

    def float32_forces(omega, t):
        return jnp.zeros(4, jnp.float32)

    def reference_without_rate(t, radius, rate):
        return jnp.stack([radius * jnp.sin(rate * t), radius * jnp.cos(rate * t), 0.0 * t])

    def good_forces(omega, t):
        return 0.5 * omega

    # The uncertainty F(omega, t) is the dynamic plant's (settings.uncertainty in a config).
    def plant(forces):
        return fm.replace(cfg.params, plant=fm.DynamicPlant(uncertainty=forces))

    cases = [
        ({"params": plant(three_forces)}, r"plant.uncertainty = .*three_forces returned \(float64\[3\]\): "
                                          r"expected \(float64\[4\]\)"),
        ({"params": plant(float32_forces)}, r"returned \(float32\[4\]\): expected \(float64\[4\]\)"),
        ({"reference": reference_without_rate}, r"settings.reference = .*reference_without_rate returned one array "
                                                r"float64\[3\]: expected \(pose_d, pose_d_dot\), two arrays "
                                                r"float64\[3\]"),
        ({"params": plant(lambda omega, t: omega @ jnp.ones(3))}, r"plant.uncertainty = .*<lambda> failed on "
                                                                  r"\(omega, t\): TypeError: dot_general"),
    ]
    for change, message in cases:
        params = change.pop("params", cfg.params)
        with pytest.raises(TypeError, match=message):
            fm.simulate(params, cfg.settings.replace(**change))
    m = fm.simulate(plant(good_forces), cfg.settings).metrics  # a right one runs
    assert int(m["status"]) == STATUS_OK


def test_a_loop_structure_is_checked_once_whatever_its_values_and_horizon(monkeypatch):
    """check_user_models sees shapes only, so a structure that passed is not checked again (the
    read check, the compiled block and its gradient trace one loop three times): other values
    or another horizon reuse the check; another sample time or dtype is another check."""
    from fmomr_jax.engine import closed_loop

    calls = []
    real = closed_loop._check_user_models
    monkeypatch.setattr(closed_loop, "_CHECKED", type(closed_loop._CHECKED)())
    monkeypatch.setattr(closed_loop, "_check_user_models", lambda p, s, d: calls.append((s.dt, str(d))) or real(p, s, d))
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.003"])
    trace = lambda params, settings: jax.make_jaxpr(lambda p: closed_loop.simulate_unjitted(p, settings))(params)  # noqa: E731
    trace(cfg.params, cfg.settings)
    trace(fm.replace(cfg.params, **{"outer.T_x": 0.7}), cfg.settings.replace(t_final=0.005))
    assert calls == [(1e-3, "float64")]
    trace(cfg.params, cfg.settings.replace(dt=2e-3, t_final=0.006))
    trace(cfg.params, cfg.settings.replace(dtype="float32"))
    assert calls == [(1e-3, "float64"), (2e-3, "float64"), (1e-3, "float32")]
