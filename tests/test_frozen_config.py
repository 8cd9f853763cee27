"""A Config is frozen: its params and settings are built once, on first use, and its data
refuses changes that would not reach them (fmomr_jax/config.py)."""

import copy
import pickle
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm


def test_params_and_settings_are_built_once():
    cfg = fm.load_config("nominal")
    assert cfg.params is cfg.params and cfg.settings is cfg.settings


@pytest.mark.parametrize("change", [
    lambda d: d.__setitem__("robot", {}),
    lambda d: d["outer"].__setitem__("T_y", 0.3),
    lambda d: d["outer"].update(T_y=0.3),
    lambda d: d["limits"]["torque"].__setitem__(0, 1.0),
    lambda d: d["limits"]["torque"].append(1.0),
    lambda d: d.pop("noise"),
])
def test_the_data_refuses_a_change_that_would_not_reach_the_params(change):
    cfg = fm.load_config("nominal")
    with pytest.raises(TypeError, match="a Config is frozen"):
        change(cfg.data)
    with pytest.raises(AttributeError, match="a Config is frozen"):
        cfg.data = {}  # type: ignore[misc]


def test_a_deep_copy_is_plain_and_makes_another_config():
    cfg = fm.load_config("nominal")
    data = copy.deepcopy(cfg.data)
    assert type(data) is dict and type(data["outer"]) is dict and type(data["limits"]["torque"]) is list
    data["outer"]["T_y"] = 0.3
    other = fm.Config(fm.config.validate(data))
    assert float(other.params.outer.T_y) == 0.3 and float(cfg.params.outer.T_y) == 0.5
    assert other != cfg and fm.Config(copy.deepcopy(cfg.data)) == cfg
    again = pickle.loads(pickle.dumps(cfg))  # Dask ships configs to its workers
    assert again == cfg and float(again.params.outer.T_y) == 0.5
    assert tomllib.loads(cfg.to_toml()) == cfg.data  # a frozen table writes as a plain one


def test_params_first_read_inside_a_trace_are_concrete():
    cfg = fm.load_config("nominal")

    @jax.jit
    def f(x):
        return x + cfg.params.outer.T_y

    assert float(f(jnp.asarray(1.0))) == 1.5
    assert not isinstance(cfg.params.outer.T_y, jax.core.Tracer)
    np.testing.assert_array_equal(np.asarray(cfg.params.outer.T_y), 0.5)
