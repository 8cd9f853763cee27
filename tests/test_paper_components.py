"""The paper's controllers as components that own their parameters (issue 12, step 4).

``settings.controller`` names a bundle (controllers.BUNDLES): the outer law, the inner law and
the compensator that the config makes from its ``[controller]`` section. ``controller.KEY`` is
the config's name of the owning component's field, in every place a path is taken; a loop runs
the components its params hold, so a user's compensator goes in beside the paper's laws."""

import dataclasses
import re
import textwrap
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.config import load_config
from fmomr_jax.model.controllers import BUNDLES

SHORT = ["settings.t_final=0.1"]


@fm.component
class Integral(fm.Compensator):
    """A user's compensator: F_hat integrates the wheel-speed error, F_hat' = gain e_w."""

    gain: Any = fm.param(0.0, low=0.0, low_open=False, unit="N m/rad")

    def init(self, dtype):
        return jnp.zeros(4, dtype)

    def compensate(self, state, wheel_speed, wheel_error, context):
        return state, state + context.dt * self.gain * wheel_error


@fm.component
class Leaky(fm.Compensator):
    """A compensator whose next state has the wrong shape."""

    def init(self, dtype):
        return jnp.zeros(4, dtype)

    def compensate(self, state, wheel_speed, wheel_error, context):
        return state, jnp.zeros(5, state.dtype)


@pytest.mark.parametrize("controller", list(BUNDLES))
def test_each_controller_is_its_bundle_and_its_gains_are_the_config_section(controller):
    cfg = load_config("paper", sets=[f"settings.controller={controller}"])
    p = cfg.params
    for kind, cls in {**BUNDLES[controller], "predefined_time": fm.PaperPredefinedTime}.items():
        part = getattr(p, kind)
        assert (part is None) if cls is None else type(part) is cls, kind
        if part is not None:
            for name in cls.schema():
                if name not in ("fnn_centres", "fnn_width"):  # the rule base is made (K, 4)
                    assert float(fm.get_field(p, f"{kind}.{name}")) == cfg.data[kind][name], name


def test_controller_paths_are_an_alias_of_the_owning_component_field():
    p = load_config("paper").params
    a = fm.replace(p, **{"controller.T_y": 0.7, "controller.k_d": 3.0, "controller.gamma_r": 9.0,
                         "controller.m_y": 0.3})
    b = fm.replace(p, **{"outer.T_y": 0.7, "inner.k_d": 3.0, "compensator.gamma_r": 9.0, "predefined_time.m_y": 0.3})
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(lambda x, y: bool(jnp.all(x == y)), a, b))
    assert float(a.outer.T_y) == 0.7 and float(a.inner.k_d) == 3.0 and float(a.compensator.gamma_r) == 9.0
    assert float(a.predefined_time.m_y) == 0.3
    assert fm.params.resolve_path(p, "controller.fnn_width") == "compensator.fnn_width"
    assert fm.params.resolve_path(p, "controller.sigma_w") == "predefined_time.sigma_w"
    # Outputs use the one name: the component's own path.
    assert fm.params.config_path(p, "outer.T_y") == "outer.T_y"
    assert fm.params.config_path(p, "predefined_time.m_y") == "predefined_time.m_y"
    assert fm.params.config_path(p, "initial.pose") == "initial.pose"
    # A gain that the params' components do not have is an error, not a silent no-op.
    for path in ("outer.kp_x", "controller.kp_x"):
        with pytest.raises(ValueError, match=rf"^{path}: the outer component is fmomr_jax.model.controllers:PaperOuter;"):
            fm.replace(p, **{path: 2.0})
    smc = load_config("paper", sets=["settings.controller=smc"]).params
    with pytest.raises(ValueError, match=r"^compensator.gamma_r: the compensator component is none;"):
        fm.replace(smc, **{"compensator.gamma_r": 2.0})
    assert float(fm.replace(smc, **{"outer.kp_x": 2.0}).outer.kp_x) == 2.0


@pytest.mark.extended
def test_the_controller_is_a_choice_of_components_not_a_setting_of_the_loop(tmp_path):
    # Settings have no controller: the laws are what the params hold, so no setting can disagree.
    with pytest.raises(TypeError, match="controller"):
        fm.Settings(controller="smc")
    # A sweep over settings.controller builds each group's params from its own bundle.
    from fmomr_jax.experiments.sweep import sweep

    path = tmp_path / "controllers.toml"
    path.write_text('preset = "nominal"\n[settings]\nt_final = 0.6\n[sweep]\nruns = 4\nseed = 1\n'
                    '[sweep.vary]\n"settings.controller" = { grid = ["ptc", "smc"] }\n')
    table = sweep(str(path), progress=False, plots=False, log=lambda *_: None).table.to_pandas()
    for controller in ("ptc", "smc"):
        cfg = load_config("nominal", sets=[f"settings.controller={controller}", "settings.t_final=0.6"])
        rows = table[table["components.controller"] == controller]  # the column has the one name
        assert len(rows) == 2
        one = fm.simulate(cfg.params, cfg.settings)  # every run starts from the preset's pose
        np.testing.assert_allclose(rows["iae.y"].to_numpy(), float(one.metrics["iae"][1]), rtol=1e-12)
    # A gain the group's components lack is refused before anything runs.
    bad = path.read_text() + '"outer.kp_x" = { uniform = [1.0, 2.0] }\n'
    path.write_text(bad)
    with pytest.raises(fm.ConfigError, match=r"^sweep.vary.outer.kp_x: the outer component is "
                                             r"fmomr_jax.model.controllers:PaperOuter"):
        sweep(str(path), progress=False, plots=False, log=lambda *_: None)


@pytest.mark.extended
def test_a_sweep_over_the_plant_and_its_uncertainty_runs_each_group_on_its_own_plant(tmp_path):
    # Each group's params are made of its own components: a group of the kinematic plant or of
    # another reading of F is not run on the file's plant (which would change nothing, silently).
    from fmomr_jax.experiments.sweep import sweep

    path = tmp_path / "plants.toml"
    path.write_text('preset = "nominal"\n[settings]\nt_final = 0.2\n[sweep]\nruns = 4\nseed = 1\n[sweep.vary]\n'
                    '"settings.plant" = { grid = ["dynamic", "kinematic"] }\n'
                    '"plant.uncertainty" = { grid = ["paper", "none"] }\n')
    table = sweep(str(path), progress=False, plots=False, log=lambda *_: None).table.to_pandas()
    seen = set()
    for _, row in table.iterrows():
        plant, reading = row["components.plant"], row["plant.uncertainty"]
        cfg = load_config("nominal", sets=[f"components.plant={plant}", f"plant.uncertainty={reading}",
                                           "settings.t_final=0.2"])
        one = fm.simulate(cfg.params, cfg.settings)
        np.testing.assert_allclose(row["iae.y"], float(one.metrics["iae"][1]), rtol=1e-12)
        seen.add((plant, reading, round(float(row["iae.y"]), 12)))
    assert len({(p, r) for p, r, _ in seen}) == 4
    assert len({iae for p, r, iae in seen if r == "paper"}) == 2  # the two plants differ


@pytest.mark.extended
def test_components_replace_parts_of_a_bundle_and_keep_the_rest():
    paper = load_config("paper").data
    outer = {k: paper["outer"][k] for k in fm.PaperOuter.schema()}
    inner = {k: paper["inner"][k] for k in fm.PaperInner.schema()}
    # smc's bundle with both laws replaced by the paper's, and no compensator: ptc_no_fnn, bitwise.
    data = {"components": {"outer": "paper", "inner": "paper"}, "outer": outer, "inner": inner}
    mixed = load_config("paper", data, sets=["settings.controller=smc", *SHORT])
    assert mixed.params.compensator is None
    plain = load_config("paper", sets=["settings.controller=ptc_no_fnn", *SHORT])
    a, b = fm.simulate(mixed.params, mixed.settings).metrics, fm.simulate(plain.params, plain.settings).metrics
    for key in a:
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)
    # The paper's position law over the sliding-mode wheel loop: a loop no controller names.
    half = load_config("paper", {"components": {"outer": "paper"}, "outer": outer},
                       sets=["settings.controller=smc", *SHORT])
    assert type(half.params.outer) is fm.PaperOuter and type(half.params.inner) is fm.SlidingModeInner
    smc = load_config("paper", sets=["settings.controller=smc", *SHORT])
    c, d = fm.simulate(half.params, half.settings).metrics, fm.simulate(smc.params, smc.settings).metrics
    assert int(c["status"]) == 0 and not np.array_equal(np.asarray(c["iae"]), np.asarray(d["iae"]))


@pytest.mark.extended
def test_a_user_compensator_at_zero_gain_is_no_compensator_bitwise_and_never_recompiles():
    cfg = load_config("nominal", sets=["settings.controller=ptc_no_fnn", *SHORT])
    base = fm.simulate(cfg.params, cfg.settings)
    zero = dataclasses.replace(cfg.params, compensator=Integral(jnp.asarray(0.0)))
    ours = fm.simulate(zero, cfg.settings)
    for key, value in base.metrics.items():
        np.testing.assert_array_equal(np.asarray(ours.metrics[key]), np.asarray(value), err_msg=key)
    assert base.final_state.compensator is None and ours.final_state.compensator.shape == (4,)
    # A value change reuses the compiled loop; a batch over the gain compiles once.
    before = fm.simulate._cache_size()
    moved = fm.simulate(dataclasses.replace(zero, compensator=Integral(jnp.asarray(50.0))), cfg.settings)
    assert fm.simulate._cache_size() == before
    assert float(jnp.max(jnp.abs(moved.final_state.compensator))) > 0.0
    batch = fm.simulate_batch(fm.replace(zero, **{"compensator.gain": jnp.array([0.0, 50.0])}), cfg.settings)
    np.testing.assert_array_equal(np.asarray(batch.final_state.compensator[1]), np.asarray(moved.final_state.compensator))


def test_a_compensator_named_in_a_config_file_is_validated_and_runs(tmp_path):
    (tmp_path / "mylab_comp.py").write_text(textwrap.dedent('''
        from typing import Any
        import jax.numpy as jnp
        import fmomr_jax as fm

        @fm.component
        class Integral(fm.Compensator):
            gain: Any = fm.param(0.0, low=0.0, low_open=False)

            def init(self, dtype):
                return jnp.zeros(4, dtype)

            def compensate(self, state, wheel_speed, wheel_error, context):
                return state, state + context.dt * self.gain * wheel_error
    '''))
    config = tmp_path / "loop.toml"
    config.write_text('[components]\ncompensator = "mylab_comp:Integral"\n[compensator]\ngain = 20.0\n'
                      '[settings]\nt_final = 0.1\n')
    cfg = load_config(config=config)
    assert type(cfg.params.compensator).__name__ == "Integral" and type(cfg.params.outer) is fm.PaperOuter
    assert int(fm.simulate(cfg.params, cfg.settings).metrics["status"]) == 0
    with pytest.raises(fm.ConfigError, match=r"^compensator.gain = -1 is out of range: allowed 0.0 <= gain$"):
        load_config(config=config, sets=["compensator.gain=-1"])


def test_a_compensator_whose_state_changes_shape_fails_at_trace_time():
    cfg = load_config("nominal", sets=SHORT)
    with pytest.raises(TypeError, match=r"^components.compensator = test_paper_components:Leaky: compensate\(state, "
                                        r"wheel_speed, wheel_error, context\) failed: ValueError: the next state"):
        fm.simulate(dataclasses.replace(cfg.params, compensator=Leaky()), cfg.settings)


@fm.component
class Measured(fm.Estimator):
    """A user's estimator that feeds the measured pose back as it is (no filter)."""

    def init(self, pose, dtype):
        return jnp.zeros(3, dtype)

    def estimate(self, state, last_estimate, measured, velocity, first, context):
        return measured, state, jnp.ones(3, measured.dtype)


@fm.component
class NoGain(Measured):
    def estimate(self, state, last_estimate, measured, velocity, first, context):
        return measured, state, jnp.ones(2, measured.dtype)


@pytest.mark.extended
def test_the_filter_is_an_estimator_component_named_by_the_filter_section():
    cfg = load_config("paper", sets=["noise.enabled=true", *SHORT])
    p = cfg.params
    assert type(p.estimator) is fm.KalmanFilter
    np.testing.assert_array_equal(np.asarray(fm.get_field(p, "filter.R")), cfg.data["filter"]["R"])
    assert fm.params.resolve_path(p, "filter.Q") == "estimator.Q"
    assert fm.params.config_path(p, "estimator.Q") == "filter.Q"
    with pytest.raises(TypeError, match="filter"):
        fm.Settings(filter=False)
    off = load_config("paper", sets=["noise.enabled=true", "settings.filter=false", *SHORT])
    assert off.params.estimator is None
    with pytest.raises(ValueError, match=r"^filter.Q: the estimator component is none;"):
        fm.replace(off.params, **{"filter.Q": 1.0})
    # A user's estimator that passes the measurement through is the loop without a filter, bitwise.
    ours = fm.simulate(dataclasses.replace(off.params, estimator=Measured()), off.settings)
    theirs = fm.simulate(off.params, off.settings)
    for key, value in theirs.metrics.items():
        np.testing.assert_array_equal(np.asarray(ours.metrics[key]), np.asarray(value), err_msg=key)
    assert theirs.final_state.estimator is None and ours.final_state.estimator.shape == (3,)
    with pytest.raises(TypeError, match=r"^components.estimator = test_paper_components:NoGain: estimate\(.*the gain "
                                        r"has shape \(2,\): expected \(3,\)"):
        fm.simulate(dataclasses.replace(off.params, estimator=NoGain()), off.settings)


def test_the_reference_is_a_component_a_user_brings_in_a_file(tmp_path):
    cfg = load_config("paper", sets=["settings.reference=figure8", *SHORT])
    from fmomr_jax.model.reference import Figure8

    assert type(cfg.params.reference) is Figure8 and float(cfg.params.reference.radius) == 1.0
    with pytest.raises(TypeError, match=r"^settings.reference = 'line': allowed None or a function"):
        fm.Settings(reference="line")
    (tmp_path / "mylab_ref.py").write_text(textwrap.dedent('''
        from typing import Any
        import jax.numpy as jnp
        import fmomr_jax as fm

        @fm.component
        class Hold(fm.Reference):
            """A point to hold, with a heading."""
            x: Any = fm.param(0.0, unit="m")
            y: Any = fm.param(0.0, unit="m")
            heading: Any = fm.param(0.0, unit="rad")

            def at(self, t):
                pose = jnp.stack([self.x, self.y, self.heading]) + 0.0 * t
                return pose, jnp.zeros_like(pose)

        @fm.component
        class Flat(Hold):
            def at(self, t):
                return jnp.stack([self.x, self.y, self.heading]) + 0.0 * t
    '''))
    config = tmp_path / "hold.toml"
    config.write_text('preset = "nominal"\n[components]\nreference = "mylab_ref:Hold"\n[reference]\nx = 0.3\ny = -0.2\n'
                      '[settings]\nt_final = 0.6\n')
    held = load_config(config=config)
    assert held.data["reference"] == {"x": 0.3, "y": -0.2, "heading": 0.0}  # the preset's radius and rate dropped
    result = fm.simulate(held.params, held.settings)
    np.testing.assert_allclose(np.asarray(result.final_state.pose)[:2], [0.3, -0.2], atol=0.02)
    moved = fm.simulate(fm.replace(held.params, **{"reference.x": -0.1}), held.settings)  # a traced field
    np.testing.assert_allclose(np.asarray(moved.final_state.pose)[0], -0.1, atol=0.02)
    with pytest.raises(fm.ConfigError, match=r"^--set reference.radius is not a known key"):
        load_config(config=config, sets=["reference.radius=1.0"])
    flat = load_config(config=config, sets=["components.reference=mylab_ref:Flat"])
    with pytest.raises(TypeError, match=r"^components.reference = mylab_ref:Flat: at\(t\) failed: ValueError: it "
                                        r"returned float64\[3\]: expected \(pose_d, pose_d_dot\)"):
        fm.simulate(flat.params, flat.settings)


@fm.component
class Exact(fm.Sensor):
    """A user's sensor: the true pose and velocity, as the noise-free loop measures them."""

    def measure(self, pose, velocity, k, context):
        zero = jnp.zeros(3, pose.dtype)
        return pose + zero, velocity + zero


@fm.component
class PoseOnly(Exact):
    def measure(self, pose, velocity, k, context):
        return pose


@pytest.mark.extended
def test_the_noise_is_a_sensor_component_named_by_the_noise_section():
    from fmomr_jax.model.sensor import GaussianNoise

    noisy = load_config("paper", sets=["noise.enabled=true", *SHORT])
    p = noisy.params
    assert type(p.sensor) is GaussianNoise and p.sensor.enabled and p.sensor.seed.dtype == jnp.int32
    assert fm.params.resolve_path(p, "noise.seed") == "sensor.seed"
    assert fm.params.config_path(p, "sensor.velocity_std") == "noise.velocity_std"
    with pytest.raises(TypeError, match="noise"):
        fm.Settings(noise=True)
    # Another seed is another noise stream, through the config's name of the field.
    other = fm.simulate(fm.replace(p, **{"noise.seed": 9}), noisy.settings).metrics
    assert not np.array_equal(np.asarray(other["iae"]), np.asarray(fm.simulate(p, noisy.settings).metrics["iae"]))
    # Noise off is the same component, switched off; a user's exact sensor is that loop, bitwise.
    quiet = load_config("nominal", sets=SHORT)
    assert type(quiet.params.sensor) is GaussianNoise and not quiet.params.sensor.enabled
    ours = fm.simulate(dataclasses.replace(quiet.params, sensor=Exact()), quiet.settings).metrics
    theirs = fm.simulate(quiet.params, quiet.settings).metrics
    for key, value in theirs.items():
        np.testing.assert_array_equal(np.asarray(ours[key]), np.asarray(value), err_msg=key)
    with pytest.raises(TypeError, match=r"^components.sensor = test_paper_components:PoseOnly: measure\(pose, "
                                        r"velocity, k, context\) failed: ValueError: it returned float64\[3\]"):
        fm.simulate(dataclasses.replace(quiet.params, sensor=PoseOnly()), quiet.settings)


@fm.component
class Frozen(fm.Plant):
    """A user's plant: nothing moves (a robot held on its stand)."""

    def advance(self, pose, wheel_speed, inputs, context):
        return pose + 0.0 * inputs.t, wheel_speed


@fm.component
class PoseOnlyPlant(Frozen):
    def advance(self, pose, wheel_speed, inputs, context):
        return pose, wheel_speed[:3]


def test_components_of_different_classes_are_different_tree_structures():
    # Under jax 0.10.2, register_dataclass nodes of two classes with the same fields compare
    # equal, so a jit cache hit on a hash collision ran Frozen's program for PoseOnlyPlant.
    a, b = jax.tree_util.tree_structure(Frozen()), jax.tree_util.tree_structure(PoseOnlyPlant())
    assert a != b
    assert jax.tree_util.tree_structure(Frozen()) == a  # the same class: the same structure


@pytest.mark.extended
def test_the_plant_is_a_component_chosen_by_settings_plant_with_its_uncertainty():
    from fmomr_jax.model.plant import DynamicPlant, KinematicPlant

    dynamic = load_config("nominal", sets=["settings.uncertainty=paper_alt", *SHORT])
    assert dynamic.params.plant == DynamicPlant(uncertainty="paper_alt") and not DynamicPlant.holds_twist
    kinematic = load_config("nominal", sets=["settings.plant=kinematic", *SHORT])
    assert type(kinematic.params.plant) is KinematicPlant and KinematicPlant.holds_twist
    for key in ("plant", "uncertainty"):
        with pytest.raises(TypeError, match=key):
            fm.Settings(**{key: "dynamic"})
    # The kinematic plant's wheels follow omega_d at once; the dynamic plant's lag behind it.
    run = fm.simulate(kinematic.params, kinematic.settings.replace(record=True)).series
    np.testing.assert_array_equal(np.asarray(run["wheel_speed"][1:]), np.asarray(run["wheel_speed_d"][:-1]))
    # A user's plant replaces it; a new uncertainty reading is a new static structure.
    held = fm.simulate(dataclasses.replace(dynamic.params, plant=Frozen()), dynamic.settings)
    np.testing.assert_array_equal(np.asarray(held.final_state.pose), np.asarray(dynamic.params.initial.pose))
    with pytest.raises(TypeError) as err:
        fm.simulate(dataclasses.replace(dynamic.params, plant=PoseOnlyPlant()), dynamic.settings)
    # One line of ours (JAX appends a note on its filtered traceback below it), no XLA error.
    assert re.match(r"^components.plant = test_paper_components:PoseOnlyPlant: advance\(pose, wheel_speed, inputs, "
                    r"context\) failed: ValueError: it returned float64\[3\], float64\[3\]: expected \(pose, "
                    r"wheel_speed\), float64\[3\] and float64\[4\]$", str(err.value).splitlines()[0]), str(err.value)
