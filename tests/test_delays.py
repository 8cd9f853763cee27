"""A computation delay and a sensor latency (docs/model.md §9.1): the actuator kind with its
one-sample delay, and the sensor's state with the delayed Gaussian noise.

Each check is against the loop's own recorded series, by hand: the command computed at t_k is
what acts at t_{k+1}; the measurement at t_k is the truth of t_{k-L}. The latency runs use the
proportional outer law on the kinematic plant: the predefined-time laws sampled exactly act
deadbeat near the origin (the rate reaches |e|/Ts) and a latency of two samples or more
destabilises them within tens of samples, a property of the loop, not of the sensor.
"""

import dataclasses
import re
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.model.sensor import DelayedGaussianNoise, GaussianNoise

SHORT = ["settings.t_final=0.15", "settings.record=true"]
KINEMATIC = [*SHORT, "components.plant=kinematic"]
# Stays healthy with a latency of several samples (the module's docstring).
LAGGED = [*KINEMATIC, "components.controller=smc"]


def _delayed(latency, *sets, preset="nominal"):
    return fm.load_config(preset, sets=[*LAGGED, "components.sensor=delayed_gaussian", f"noise.latency={latency}",
                                        *sets])


def test_the_delay_applies_each_command_one_sample_later_and_nothing_before():
    cfg = fm.load_config("nominal", sets=[*KINEMATIC, "components.actuator=one_sample_delay"])
    assert type(cfg.params.actuator) is fm.OneSampleDelay
    result = fm.simulate(cfg.params, cfg.settings)
    s = {k: np.asarray(v) for k, v in result.series.items()}
    assert s["healthy"].all() and int(result.metrics["status"]) == fm.Status.OK
    for applied, command in (("torque", "command_torque"), ("twist", "command_twist"),
                             ("wheel_speed_d", "command_wheel_speed_d")):
        np.testing.assert_array_equal(s[applied][1:], s[command][:-1], err_msg=applied)
        np.testing.assert_array_equal(s[applied][0], 0.0, err_msg=applied)
        assert np.abs(s[command]).max() > 0, command  # the test sees a command, not zeros everywhere
    # The inner law's error is against the computed omega_d, not the applied one.
    np.testing.assert_array_equal(s["wheel_error"], s["command_wheel_speed_d"] - s["wheel_speed"])
    # peak_torque is over what acts on the wheels.
    assert float(result.metrics["peak_torque"]) == np.abs(s["torque"]).max()


def test_the_delayed_kinematic_plant_follows_the_last_samples_command_by_hand():
    """The kinematic plant moves with the applied twist: over [t_0, t_1) nothing (the pose stays,
    the wheels are at the applied omega_d = 0), then theta_{k+2} = theta_{k+1} + Ts w_k with w_k
    the yaw rate computed at t_k, and omega(t_{k+2}) = omega_d computed at t_k."""
    cfg = fm.load_config("nominal", sets=[*KINEMATIC, "components.actuator=one_sample_delay"])
    s = {k: np.asarray(v) for k, v in fm.simulate(cfg.params, cfg.settings).series.items()}
    dt = cfg.settings.dt
    np.testing.assert_array_equal(s["pose"][1], s["pose"][0])
    np.testing.assert_array_equal(s["wheel_speed"][1], 0.0)
    np.testing.assert_allclose(s["pose"][2:, 2], s["pose"][1:-1, 2] + dt * s["command_twist"][:-2, 2],
                               rtol=0, atol=1e-14)
    np.testing.assert_array_equal(s["wheel_speed"][2:], s["command_wheel_speed_d"][:-2])
    assert np.abs(np.diff(s["pose"][:, 2])).max() > 0  # the heading does move


def test_latency_reports_the_truth_of_l_samples_ago_and_the_start_before():
    latency = 5
    cfg = _delayed(latency)
    result = fm.simulate(cfg.params, cfg.settings)
    s = {k: np.asarray(v) for k, v in result.series.items()}
    assert s["healthy"].all()
    np.testing.assert_array_equal(s["measured"][latency:], s["pose"][:-latency])
    np.testing.assert_array_equal(s["measured"][:latency], np.broadcast_to(s["pose"][0], (latency, 3)))
    assert np.abs(s["pose"][latency] - s["pose"][0]).max() > 0  # the robot has moved: the check has teeth
    assert result.final_state.sensor.shape == (DelayedGaussianNoise.max_latency + 1, 6)


# paper behind the extended marker (9 s on 2 cores); nominal in the default suite.
@pytest.mark.parametrize("preset", [pytest.param("paper", marks=pytest.mark.extended), "nominal"])
def test_latency_zero_is_the_gaussian_sensor_bit_for_bit_and_the_paper_loop_carries_nothing_more(preset):
    """The paper preset (noise, Kalman filter, dynamic plant) and the noise-free nominal one."""
    gaussian = fm.load_config(preset, sets=SHORT)
    delayed = fm.load_config(preset, sets=[*SHORT, "components.sensor=delayed_gaussian", "noise.latency=0"])
    assert type(delayed.params.sensor) is DelayedGaussianNoise and type(gaussian.params.sensor) is GaussianNoise
    a, b = fm.simulate(gaussian.params, gaussian.settings), fm.simulate(delayed.params, delayed.settings)
    # The paper's loop: no actuator and a stateless sensor carry nothing more, record no command.
    assert gaussian.params.actuator is None and a.final_state.actuator is None and a.final_state.sensor is None
    assert not {"command_torque", "command_twist", "command_wheel_speed_d"} & set(a.series)
    for part in ("metrics", "series"):
        x, y = getattr(a, part), getattr(b, part)
        assert x.keys() == y.keys()
        for name in x:
            np.testing.assert_array_equal(np.asarray(x[name]), np.asarray(y[name]), err_msg=f"{part}.{name}")


def test_the_latency_noise_is_the_gaussian_stream_at_the_same_sample():
    """Same seed, same draw at k: the delayed sensor's error against the truth it reports equals
    the Gaussian sensor's error against the truth of its own run."""
    latency = 3
    noisy = ["noise.enabled=true", "noise.seed=11"]
    delayed = fm.simulate(*_parts(_delayed(latency, *noisy)))
    plain = fm.simulate(*_parts(fm.load_config("nominal", sets=[*LAGGED, *noisy])))
    d, g = ({k: np.asarray(v) for k, v in r.series.items()} for r in (delayed, plain))
    assert d["healthy"].all() and g["healthy"].all()
    truth = np.concatenate([np.broadcast_to(d["pose"][0], (latency, 3)), d["pose"][:-latency]])
    np.testing.assert_allclose(d["measured"] - truth, g["measured"] - g["pose"], rtol=0, atol=1e-12)
    assert np.abs(g["measured"] - g["pose"]).min() > 0  # the noise is on


def _parts(cfg):
    return cfg.params, cfg.settings


def test_a_new_latency_is_a_value_and_never_recompiles():
    cfg = _delayed(2)
    first = fm.simulate(cfg.params, cfg.settings)
    before = fm.simulate._cache_size()
    other = fm.simulate(fm.replace(cfg.params, **{"noise.latency": 4}), cfg.settings)
    assert fm.simulate._cache_size() == before
    m2, m4 = (np.asarray(r.series["measured"]) for r in (first, other))
    np.testing.assert_array_equal(m4[4:], np.asarray(other.series["pose"])[:-4])
    assert not np.array_equal(m2, m4)
    assert other.final_state.sensor.dtype == jnp.float64 and cfg.params.sensor.latency.dtype == jnp.int32


def test_a_toml_config_names_the_delay_and_the_latency(tmp_path):
    path = tmp_path / "delays.toml"
    path.write_text('preset = "nominal"\n\n[components]\nactuator = "one_sample_delay"\nsensor = "delayed_gaussian"\n\n'
                    '[noise]\nlatency = 5\n')
    cfg = fm.load_config(path)
    assert type(cfg.params.actuator) is fm.OneSampleDelay and type(cfg.params.sensor) is DelayedGaussianNoise
    assert int(cfg.params.sensor.latency) == 5 and cfg.data["noise"]["latency"] == 5
    assert fm.params.config_path(cfg.params, "sensor.latency") == "noise.latency"
    again = fm.load_config(tomllib.loads(cfg.to_toml()))  # written back, read again
    assert int(again.params.sensor.latency) == 5 and type(again.params.actuator) is fm.OneSampleDelay
    # Without a latency in [noise], the delayed sensor's default: none.
    assert int(fm.load_config("nominal", sets=["components.sensor=delayed_gaussian"]).params.sensor.latency) == 0


@pytest.mark.parametrize("value", [-1, 33])
def test_a_latency_out_of_range_is_one_line_before_anything_compiles(value, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(f'preset = "nominal"\n[components]\nsensor = "delayed_gaussian"\n[noise]\nlatency = {value}\n')
    with pytest.raises(fm.ConfigError) as err:
        fm.load_config(path)
    assert str(err.value) == f"noise.latency = {value} is out of range: allowed an integer, 0 <= latency <= 32"
    with pytest.raises(fm.ConfigError) as replaced:  # the Python API: the same line
        fm.replace(fm.load_config("nominal", sets=["components.sensor=delayed_gaussian"]).params,
                   **{"noise.latency": value})
    assert str(replaced.value) == str(err.value)


def test_a_longer_buffer_takes_a_longer_latency_and_no_more():
    sensor = fm.load_config("nominal", sets=["components.sensor=delayed_gaussian"]).params.sensor
    longer = sensor.replace(max_latency=64, latency=40)
    assert int(longer.latency) == 40
    with pytest.raises(fm.ConfigError, match=r"^noise\.latency = 65 is out of range: allowed an integer, "
                                             r"0 <= latency <= 64$"):
        longer.replace(latency=65)


def test_the_gaussian_sensor_has_no_latency_to_set():
    with pytest.raises(fm.ConfigError, match=r"^--set noise.latency: the sensor component is "
                                             r"fmomr_jax.model.sensor:GaussianNoise; allowed"):
        fm.load_config("nominal", sets=["noise.latency=3"])


@pytest.mark.extended
def test_a_sweep_varies_the_latency_per_run():
    data = {"preset": "nominal",
            "components": {"sensor": "delayed_gaussian", "plant": "kinematic", "controller": "smc"},
            "settings": {"t_final": 0.1},
            "sweep": {"runs": 4, "seed": 1, "chunk": 4, "block": 4, "vary": {"noise.latency": {"grid": [0, 1, 3, 6]}}}}
    table = fm.sweep(data, progress=False).table
    latency = table.column("noise.latency").to_numpy()
    np.testing.assert_array_equal(np.sort(latency), [0, 1, 3, 6])
    iae = np.stack(table.column("iae.x").to_numpy())
    # Each run is the single run of its latency.
    for run, value in enumerate(latency):
        cfg = fm.load_config("nominal", {k: v for k, v in data.items() if k != "sweep"},
                             sets=[f"noise.latency={int(value)}"])
        np.testing.assert_allclose(iae[run], float(fm.simulate(cfg.params, cfg.settings).metrics["iae"][0]),
                                   rtol=1e-12)
    assert len(set(iae.tolist())) == 4  # the latency changes the run


@fm.component
class _WrongShape(fm.Actuator):
    def apply(self, state, command, context):
        return command.torque, state


@fm.component
class _GrowingState(fm.Actuator):
    def init(self, dtype):
        return jnp.zeros(1, dtype)

    def apply(self, state, command, context):
        return command, jnp.concatenate([state, state])


@fm.component
class _ForgetfulSensor(fm.Sensor):
    def init(self, pose, dtype):
        return jnp.zeros(3, dtype)

    def observe(self, state, pose, velocity, k, context):
        return pose, velocity


@pytest.mark.parametrize("kind, part, message", [
    ("actuator", _WrongShape(), r"^components.actuator = .*_WrongShape: apply\(state, command, context\) failed: "
                                r"ValueError: the applied actuation is \(float64\[4\]\): expected Actuation"),
    ("actuator", _GrowingState(), r"^components.actuator = .*_GrowingState: apply\(state, command, context\) failed: "
                                  r"ValueError: the next state has shapes"),
    ("sensor", _ForgetfulSensor(), r"^components.sensor = .*_ForgetfulSensor: observe\(state, pose, velocity, k, "
                                   r"context\) failed: ValueError: it returned .*: expected \(measured pose, measured "
                                   r"velocity, next state\)$"),
])
def test_a_wrong_actuator_or_sensor_state_is_one_line_naming_it(kind, part, message):
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.01"])
    with pytest.raises(TypeError) as err:
        fm.simulate(dataclasses.replace(cfg.params, **{kind: part}), cfg.settings)
    # One line of ours (JAX appends a note on its filtered traceback below it).
    assert re.match(message, str(err.value).splitlines()[0]), str(err.value)


def test_the_delay_and_the_latency_in_float32_stay_finite():
    cfg = fm.load_config("nominal", sets=[*KINEMATIC, "settings.dtype=float32", "components.actuator=one_sample_delay",
                                          "components.sensor=delayed_gaussian", "noise.latency=1"])
    result = fm.simulate(cfg.params, cfg.settings)
    assert result.final_state.sensor.dtype == jnp.float32
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(result.series))
    assert isinstance(result.final_state.actuator, fm.Actuation)


@pytest.mark.extended  # 8 s on 2 cores
def test_the_predefined_time_laws_sampled_exactly_do_not_tolerate_two_samples_of_latency():
    """docs/model.md §9.1's table, over the first 0.15 s: on the kinematic plant a latency of one
    sample holds, two diverge at sample 36; on the dynamic plant the computation delay diverges
    at sample 11."""
    cfg = fm.load_config("nominal", sets=[*KINEMATIC, "components.sensor=delayed_gaussian", "noise.latency=1"])
    healthy = {}
    for latency in (1, 2):
        series = fm.simulate(fm.replace(cfg.params, **{"noise.latency": latency}), cfg.settings).series
        healthy[latency] = int(np.asarray(series["healthy"]).sum())
    delayed = fm.load_config("nominal", sets=[*SHORT, "components.actuator=one_sample_delay"])
    result = fm.simulate(delayed.params, delayed.settings)
    assert healthy == {1: cfg.settings.n_steps, 2: 36}
    assert int(np.asarray(result.series["healthy"]).sum()) == 11 and int(result.metrics["status"]) == fm.Status.DIVERGED
