"""Components a user brings (fmomr_jax.model.components, fmomr_jax.registry): the paper's loop
assembled from them gives the same numbers, a user's law is validated, batched and swept by
its own field names, nothing recompiles on a value change, and a component that returns the
wrong shape fails with one line at trace time."""

import dataclasses
import re
import textwrap
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.config import load_config

SHORT = ["settings.t_final=0.3"]


@fm.component
class Proportional(fm.OuterLaw):
    """A user law in a test: v = k e + feedforward, with the bound given by its fields."""

    k: Any = fm.param(4.0, low=0.0, unit="1/s")
    T_x: Any = fm.param(1.0, low=0.0)
    T_y: Any = fm.param(0.5, low=0.0)
    T_theta: Any = fm.param(1.0, low=0.0)

    def twist(self, error, feedforward, context):
        return self.k * error + feedforward


@fm.component
class Push(fm.Disturbance):
    level: Any = fm.param((0.0, 0.0, 0.0, 0.0), size=4)

    def torque(self, wheel_speed, t):
        return self.level + 0.0 * wheel_speed


def paper_gains(p):
    """The paper's laws and h made by hand from the gains the config gave (read by their
    [controller] names, the alias of each field)."""
    def c(key):
        return fm.get_field(p, f"controller.{key}")

    outer = fm.PaperOuter(c("T_x"), c("T_y"), c("T_theta"))
    h = fm.PaperPredefinedTime(*[c(f"{g}_{a}") for g in ("m", "sigma") for a in ("x", "y", "theta", "w")])
    return outer, fm.PaperInner(c("T_w"), c("k_d")), h


@pytest.mark.parametrize("sets", [[], ["settings.discretization=explicit", "settings.t_final=0.05"],
                                  pytest.param(["settings.controller=ptc_no_fnn", "settings.coupling=true"],
                                               marks=pytest.mark.extended)])
def test_the_paper_loop_from_components_gives_the_same_numbers_bitwise(sets):
    cfg = load_config("nominal", sets=[*SHORT, *sets])
    p = fm.replace(cfg.params, **{"initial.pose": jnp.array([[0.0, 0.0, 0.0], [0.4, 0.5, 1.0]])})
    outer, inner, h = paper_gains(p)
    ours = fm.simulate_batch(dataclasses.replace(p, outer=outer, inner=inner, predefined_time=h), cfg.settings)
    theirs = fm.simulate_batch(p, cfg.settings)
    for key, value in theirs.metrics.items():
        np.testing.assert_array_equal(np.asarray(ours.metrics[key]), np.asarray(value), err_msg=key)
    np.testing.assert_array_equal(np.asarray(ours.final_state.pose), np.asarray(theirs.final_state.pose))


def test_a_config_names_the_paper_components_and_their_fields():
    data = {"components": {"outer": "paper", "inner": "paper", "predefined_time": "paper"},
            "outer": {"T_x": 1.0, "T_y": 0.5, "T_theta": 1.0}, "inner": {"T_w": 0.2, "k_d": 2.0},
            "predefined_time": {f"{g}_{a}": 0.2 for g in ("m", "sigma") for a in ("x", "y", "theta", "w")}}
    cfg = load_config("nominal", data, sets=SHORT)
    assert isinstance(cfg.params.outer, fm.PaperOuter) and isinstance(cfg.params.inner, fm.PaperInner)
    assert isinstance(cfg.params.predefined_time, fm.PaperPredefinedTime)
    plain = load_config("nominal", sets=SHORT)
    a, b = fm.simulate(cfg.params, cfg.settings).metrics, fm.simulate(plain.params, plain.settings).metrics
    for key in a:
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)
    with pytest.raises(fm.ConfigError, match=r"^predefined_time.m_y = 0.7 is out of range: allowed 0.0 < m_y < 0.5$"):
        load_config("nominal", data, sets=["predefined_time.m_y=0.7"])
    # The law owns T, the function owns m and sigma: no m on the paper's outer law.
    with pytest.raises(fm.ConfigError, match=r"^--set outer.m_y is not a known key: allowed \['T_theta', 'T_x', 'T_y'\]"):
        load_config("nominal", data, sets=["outer.m_y=0.2"])


def write_law(tmp_path, body="return self.k * error + feedforward", name="mylab_law"):
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(f'''
        from typing import Any
        import fmomr_jax as fm

        @fm.component
        class Law(fm.OuterLaw):
            k: Any = fm.param(4.0, low=0.0)
            T_x: Any = fm.param(1.0, low=0.0)
            T_y: Any = fm.param(0.5, low=0.0)
            T_theta: Any = fm.param(1.0, low=0.0)

            def twist(self, error, feedforward, context):
                {body}
    '''))
    config = tmp_path / "cfg.toml"
    config.write_text(f'preset = "nominal"\n[components]\nouter = "{name}:Law"\n[outer]\nk = 3.0\n'
                      f'[settings]\nt_final = 0.3\n')
    return config


def test_a_law_next_to_the_config_file_is_found_validated_and_simulated(tmp_path):
    config = write_law(tmp_path)
    cfg = load_config(config=config)
    assert cfg.data["components"]["search_path"] == [str(tmp_path.resolve())]
    assert cfg.data["outer"] == {"k": 3.0, "T_x": 1.0, "T_y": 0.5, "T_theta": 1.0}  # defaults filled in
    assert type(cfg.params.outer).__name__ == "Law"
    m = fm.simulate(cfg.params, cfg.settings).metrics
    assert int(m["status"]) == 0 and np.isfinite(float(m["iae"][0]))
    np.testing.assert_array_equal(np.asarray(m["bound"]), [1.0, 0.5, 1.0])  # the law's own bound
    assert np.all(np.isnan(np.asarray(m["predicted"])))  # it makes no prediction
    for sets, message in [
        (["outer.k=-1"], r"^outer.k = -1 is out of range: allowed 0.0 < k$"),
        (["outer.kk=1"], r"^--set outer.kk is not a known key: allowed \['T_theta', 'T_x', 'T_y', 'k'\] \(did you mean 'k'\?\)$"),
        (["components.outer=mylab_law:Nope"], r"^components.outer = 'mylab_law:Nope': module 'mylab_law' has no 'Nope'$"),
        (["components.outer=no_such_mod:Law"], r"^components.outer = 'no_such_mod:Law': no module named 'no_such_mod'"),
        (["components.outer=nope"], r"^components.outer = 'nope' is unknown: allowed one of \['paper', 'proportional'\] or an import"),
        (["components.inner=mylab_law:Law"], r"is not a component of this kind: allowed a subclass of fmomr_jax.InnerLaw$"),
    ]:
        with pytest.raises(fm.ConfigError, match=message):
            load_config(config=config, sets=sets)
    with pytest.raises(fm.ConfigError, match=r"^\[disturbance\] is not a known section: .*name its component first"):
        load_config("nominal", {"disturbance": {"level": 1.0}})


def test_a_parameter_without_a_default_must_be_given(tmp_path):
    (tmp_path / "needs.py").write_text(textwrap.dedent('''
        from typing import Any
        import fmomr_jax as fm

        @fm.component
        class Needs(fm.Disturbance):
            gain: Any = fm.param(low=0.0)

            def torque(self, wheel_speed, t):
                return self.gain * wheel_speed
    '''))
    data = {"components": {"disturbance": "needs:Needs", "search_path": [str(tmp_path)]}}
    with pytest.raises(fm.ConfigError, match=r"^disturbance.gain is missing: needs:Needs has no default for it"):
        load_config("nominal", data)
    cfg = load_config("nominal", {**data, "disturbance": {"gain": 0.5}})
    assert float(cfg.params.disturbance.gain) == 0.5


@pytest.mark.extended
def test_a_user_law_is_vmapped_over_its_own_gains_and_never_recompiles():
    cfg = load_config("nominal", sets=SHORT)
    law = Proportional(*(jnp.asarray(v) for v in (4.0, 1.0, 0.5, 1.0)))
    p = dataclasses.replace(cfg.params, outer=law)
    fm.simulate(p, cfg.settings)
    before = fm.simulate._cache_size()
    for k in (2.0, 6.0):
        fm.simulate(dataclasses.replace(p, outer=dataclasses.replace(law, k=jnp.asarray(k))), cfg.settings)
    assert fm.simulate._cache_size() == before  # values only: no new compilation
    batched = fm.replace(p, **{"outer.k": jnp.array([2.0, 4.0, 6.0])})
    assert fm.batch_axes(batched).outer.k == 0 and fm.batch_axes(batched).outer.T_x is None
    iae = np.asarray(fm.simulate_batch(batched, cfg.settings).metrics["iae"])
    one = np.asarray(fm.simulate(dataclasses.replace(p, outer=dataclasses.replace(law, k=jnp.asarray(6.0))),
                                 cfg.settings).metrics["iae"])
    np.testing.assert_allclose(iae[2], one, rtol=1e-12)
    assert iae[0, 0] > iae[2, 0]  # a larger gain closes the error faster
    # The gradient of the loop with respect to the user's gain, against central differences.
    def loss(k):
        return fm.simulate(dataclasses.replace(p, outer=dataclasses.replace(law, k=k)), cfg.settings).metrics["iae"][0]
    grad = float(jax.grad(loss)(jnp.asarray(4.0)))
    fd = (float(loss(jnp.asarray(4.0 + 1e-5))) - float(loss(jnp.asarray(4.0 - 1e-5)))) / 2e-5
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


@pytest.mark.extended
def test_a_disturbance_adds_to_the_plant_and_zero_changes_nothing():
    cfg = load_config("nominal", sets=SHORT)
    plain = fm.simulate(cfg.params, cfg.settings).metrics
    zero = fm.simulate(dataclasses.replace(cfg.params, disturbance=Push(jnp.zeros(4))), cfg.settings).metrics
    for key in plain:
        np.testing.assert_array_equal(np.asarray(zero[key]), np.asarray(plain[key]), err_msg=key)
    pushed = fm.simulate(dataclasses.replace(cfg.params, disturbance=Push(jnp.full(4, 200.0))), cfg.settings)
    assert float(pushed.metrics["iae"][0]) != float(plain["iae"][0])
    # With settings.record the recorded uncertainty is F(omega, t) of (38) + d, at the recorded omega.
    from fmomr_jax.model.dynamics import uncertainty_paper

    rec = cfg.settings.replace(record=True, t_final=0.01)
    series = fm.simulate(dataclasses.replace(cfg.params, disturbance=Push(jnp.full(4, 200.0))), rec).series
    F = jax.vmap(uncertainty_paper)(series["wheel_speed"], series["t"])
    np.testing.assert_allclose(np.asarray(series["uncertainty"] - F), 200.0, rtol=1e-12)


@fm.component
class TwoOut(fm.OuterLaw):
    T_x: Any = fm.param(1.0)
    T_y: Any = fm.param(1.0)
    T_theta: Any = fm.param(1.0)

    def twist(self, error, feedforward, context):
        return error[:2]


@fm.component
class Unbounded(fm.OuterLaw):
    def twist(self, error, feedforward, context):
        return error


@fm.component
class IntTorque(fm.InnerLaw):
    def torque(self, inputs, context):
        return jnp.zeros(4, jnp.int32)


@fm.component
class Fails(fm.Disturbance):
    def torque(self, wheel_speed, t):
        return wheel_speed @ jnp.ones(3)


@pytest.mark.parametrize("part, message", [
    (("outer", TwoOut(1.0, 1.0, 1.0)),
     r"^components.outer = .*TwoOut: twist\(error, feedforward, context\) returned float64\[2\]: expected float64\[3\]$"),
    (("outer", Unbounded()), r"^components.outer = .*Unbounded: settling_bound\(\) failed: TypeError: .* has no fields "
                             r"T_x, T_y, T_theta: define settling_bound"),
    (("inner", IntTorque()), r"^components.inner = .*IntTorque: torque\(inputs, context\) returned int32\[4\]: "
                             r"expected float64\[4\]$"),
    (("disturbance", Fails()), r"^components.disturbance = .*Fails: torque\(wheel_speed, t\) failed: TypeError: "),
])
def test_a_component_with_the_wrong_output_fails_at_trace_time_with_one_line(part, message):
    cfg = load_config("nominal", sets=SHORT)
    kind, value = part
    with pytest.raises(TypeError) as err:
        fm.simulate(dataclasses.replace(cfg.params, **{kind: value}), cfg.settings)
    # One line of ours (JAX appends a note on its filtered traceback below it), no XLA error.
    assert re.match(message, str(err.value).splitlines()[0]), str(err.value)


def test_register_names_a_component_for_configs():
    fm.register("disturbance", "push", Push)
    try:
        cfg = load_config("nominal", {"components": {"disturbance": "push"}}, sets=["disturbance.level=[1, 2, 3, 4]"])
        np.testing.assert_array_equal(np.asarray(cfg.params.disturbance.level), [1, 2, 3, 4])
    finally:
        from fmomr_jax.registry import registered

        registered("disturbance").pop("push")
    with pytest.raises(TypeError, match="allowed a subclass of OuterLaw"):
        fm.register("outer", "bad", Push)
    with pytest.raises(fm.ConfigError, match="component kind 'motor' is unknown"):
        fm.register("motor", "x", Push)
    with pytest.raises(TypeError, match="allowed a subclass of Actuator"):
        fm.register("actuator", "x", Push)


@pytest.mark.extended
def test_sweep_and_tuning_take_a_component_field_by_its_path(tmp_path):
    from fmomr_jax.config import schema_for
    from fmomr_jax.experiments.reparam import constraint_for
    from fmomr_jax.experiments.sweep import load_sweep, sweep

    config = write_law(tmp_path)
    data = {**__import__("tomllib").loads(config.read_text()),
            "sweep": {"runs": 6, "seed": 1, "chunk": 6, "block": 3,
                      "vary": {"outer": {"k": {"uniform": [1.0, 8.0]}}}}}
    (tmp_path / "sweep.toml").write_text(__import__("tomli_w").dumps(data))
    result = sweep(tmp_path / "sweep.toml", progress=False, plots=False, log=lambda line: None)
    k = result.table.column("outer.k").to_numpy()
    assert k.shape == (6,) and np.all((k >= 1.0) & (k <= 8.0)) and len(set(k)) == 6
    data["sweep"]["vary"] = {"outer": {"k": {"uniform": [-1.0, 8.0]}}}
    (tmp_path / "bad.toml").write_text(__import__("tomli_w").dumps(data))
    with pytest.raises(fm.ConfigError, match=r"^sweep.vary.outer.k: uniform bound outer.k = -1.0 is out of range"):
        load_sweep(tmp_path / "bad.toml")
    data["sweep"]["vary"] = {"components": {"outer": {"choice": ["paper"]}}}
    (tmp_path / "bad.toml").write_text(__import__("tomli_w").dumps(data))
    with pytest.raises(fm.ConfigError, match="cannot vary: a component changes the loop's structure"):
        load_sweep(tmp_path / "bad.toml")
    cfg = load_config(config=config)
    c = constraint_for("outer.k", cfg.settings, (0.5, 9.0), schema_for(cfg.data))
    assert (c.low, c.high) == (0.5, 9.0)
    with pytest.raises(fm.ConfigError, match=r"^tune.fields: outer.k is not a known key: allowed \['T_theta'"):
        constraint_for("outer.k", cfg.settings)  # without the config's schema [outer] is the paper's laws'
    with pytest.raises(fm.ConfigError, match="not a traced field"):
        constraint_for("settings.dt", cfg.settings)


@pytest.mark.extended
def test_public_step_scanned_by_hand_is_simulate():
    """fm.step(system, state, k), jitted and called sample by sample, ends where fm.simulate ends."""
    cfg = load_config("nominal", sets=["settings.t_final=0.02", "settings.record=true"])
    system = fm.make_system(cfg.params, cfg.settings)
    state = system.initial_state()
    step = jax.jit(fm.step)
    errors = []
    for k in range(cfg.settings.n_steps):
        state, sample = step(system, state, k)
        errors.append(np.asarray(sample["error"]))
    result = fm.simulate(cfg.params, cfg.settings)
    for name in ("pose", "wheel_speed", "compensator", "estimate"):
        np.testing.assert_array_equal(np.asarray(getattr(state, name)), np.asarray(getattr(result.final_state, name)))
    np.testing.assert_array_equal(np.stack(errors), np.asarray(result.series["error"]))
    assert step._cache_size() == 1  # one compilation for every k


def test_a_user_laws_predefined_time_is_kept_above_the_sample_time(tmp_path):
    """A field declared above_dt (the paper's T_x ... T_w, and the example law's own T) must
    exceed settings.dt: the config refuses it with one line, the tuner keeps it above dt."""
    from fmomr_jax.experiments.reparam import constraint_for

    law = Path(__file__).resolve().parents[1] / "examples/user_outer_law/sweep.toml"
    cfg = load_config(config=law, extra_sections=("sweep",))
    assert cfg.data["components"]["outer"].endswith(":BoundedArctanLaw")
    with pytest.raises(fm.ConfigError, match=r"^settings.dt = 0.001 is out of range: allowed 0 < dt < "
                                             r"outer.T_y = 0.0005$"):
        load_config(config=law, sets=["outer.T_y=0.0005"], extra_sections=("sweep",))
    with pytest.raises(fm.ConfigError, match=r"allowed 0 < dt < inner.T_w = 0.0005$"):
        load_config("nominal", sets=["inner.T_w=0.0005"])
    schema = fm.config.schema_for(cfg.data)
    assert constraint_for("outer.T_y", cfg.settings, schema=schema).low == cfg.settings.dt
    assert constraint_for("outer.alpha_y", cfg.settings, schema=schema).low == 0.0  # not a time
