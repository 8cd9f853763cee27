"""The Python API checks every value where it is made (issue: the API as safe as the CLI).

A property over every field of Settings and every parameter of every registered component: a
value outside its range or choices is refused at ``Settings(...)``, ``.replace``,
``fm.replace`` and ``fm.simulate`` with the line the config (and so the command line) gives for
it; the values at each allowed end are accepted; tracers pass. Then each case the issue found,
as a regression test. No loop is compiled here except where a test says so (short horizons).
"""

from __future__ import annotations

import dataclasses
import math
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.cli.main import main
from fmomr_jax.errors import ComponentError, ConfigError
from fmomr_jax.model.components import section_name
from fmomr_jax.registry import KINDS, registered

NOMINAL = fm.load_config("nominal")


def _config_error(sets) -> str:
    with pytest.raises(ConfigError) as err:
        fm.load_config("nominal", sets=sets)
    return str(err.value)


def _outside(field):
    """Values just outside the field's range, from its declaration (not from the check)."""
    out = []
    if field.low is not None:
        out.append(field.low if field.low_open else field.low - 1)
    if field.high is not None:
        out.append(field.high if field.high_open else field.high + 1)
    return out


def _ends(field):
    """Values at each allowed end: the end itself where closed, a step inside where open."""
    out = []
    for end, is_open, inward in ((field.low, field.low_open, 1), (field.high, field.high_open, -1)):
        if end is None:
            continue
        if field.kind == "int":
            out.append(int(end) + (inward if is_open else 0))
        else:
            out.append(end + inward * 1e-9 * max(1.0, abs(end)) if is_open else end)
    return out


# ---------------------------------------------------------------------------------------------
# Settings: every field
# ---------------------------------------------------------------------------------------------


def _bad_settings_values(name, field):
    if field.kind == "choice":
        return ["banana", field.choices[0].upper()]
    if field.kind == "bool":
        return [1, "yes"]
    values = [v for v in _outside(field)] + [math.nan, "0.5"]
    return values


SETTINGS_FIELDS = sorted(fm.Settings.schema())


@pytest.mark.parametrize("name", SETTINGS_FIELDS)
def test_every_setting_out_of_range_is_refused_with_the_configs_line(name):
    field = fm.Settings.schema()[name]
    for bad in _bad_settings_values(name, field):
        line = _config_error([("settings", name, bad)])
        assert line.startswith(f"settings.{name} = ") and "allowed" in line, line
        with pytest.raises(ConfigError) as made:
            fm.Settings(**{name: bad})
        with pytest.raises(ConfigError) as replaced:
            NOMINAL.settings.replace(**{name: bad})
        assert str(made.value) == str(replaced.value) == line


@pytest.mark.parametrize("name", SETTINGS_FIELDS)
def test_every_setting_at_its_allowed_ends_is_accepted(name):
    field = fm.Settings.schema()[name]
    if field.kind == "choice":
        values = list(field.choices)
    elif field.kind == "bool":
        values = [True, False]
    else:
        values = _ends(field)
    for value in values:
        extra = {}
        if name == "dt":  # a sample count the horizon allows: 10 samples
            extra = {"t_final": 10 * value}
        if name == "t_final":
            extra = {"dt": value / 10}
        if name == "checkpoint_segments" and value:
            extra = {"t_final": value * 1e-3}
        settings = fm.Settings(**{name: value, **extra})
        assert getattr(settings, name) == value


def test_settings_cross_checks_name_the_field():
    with pytest.raises(ConfigError, match=r"^settings\.t_final = 1\.0005 .*whole number of samples"):
        fm.Settings(t_final=1.0005)
    with pytest.raises(ConfigError, match=r"^settings\.t_final = 0\.0005 is out of range: allowed t_final >= settings\.dt"):
        fm.Settings(t_final=0.0005)
    with pytest.raises(ConfigError, match=r"^settings\.checkpoint_segments = 3 .*divisor of the sample count 10000"):
        NOMINAL.settings.replace(checkpoint_segments=3)
    with pytest.raises(ConfigError, match=r"settings\.satur is not a known key.*did you mean 'saturation'"):
        NOMINAL.settings.replace(satur="hard")
    # NumPy numbers are the numbers they hold: the same settings, the same hash (one program).
    assert fm.Settings(dt=np.float64(1e-3), substeps=np.int64(1)) == fm.Settings()
    assert hash(fm.Settings(t_final=10)) == hash(fm.Settings())


# ---------------------------------------------------------------------------------------------
# Every registered component's parameters
# ---------------------------------------------------------------------------------------------


def _registered():
    return [(kind, name, cls) for kind in KINDS for name, cls in sorted(registered(kind).items())]


def _sets_for(kind, name, cls):
    """The sets that make a config holding ``cls``: the paper's laws through the controller that
    bundles them (their sections are the paper's), any other by its registered name."""
    from fmomr_jax.model.controllers import BUNDLES

    for controller, bundle in BUNDLES.items():
        if bundle.get(kind) is cls:
            return [("components", "controller", controller)]
    if name == "paper":  # the paper's predefined-time function: the default
        return []
    return [("components", kind, name)]


def _unflattened_with(params, part, field_name, value):
    """``params`` with one field of ``part`` set without its __init__ (as a tree_map would)."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    target = getattr(part, field_name)
    swapped = [jnp.full(jnp.shape(leaf), value, jnp.result_type(leaf)) if leaf is target else leaf for leaf in leaves]
    assert any(a is not b for a, b in zip(swapped, leaves))
    return jax.tree_util.tree_unflatten(treedef, swapped)


@pytest.mark.parametrize("kind,name,cls", _registered(), ids=lambda x: x if isinstance(x, str) else "")
def test_every_component_parameter_out_of_range_is_refused_everywhere(kind, name, cls):
    sets = _sets_for(kind, name, cls)
    params = fm.load_config("nominal", sets=sets).params
    part = getattr(params, kind)
    assert type(part) is cls
    section = section_name(cls)
    settings = NOMINAL.settings.replace(t_final=0.01)
    checked = 0
    for key, field in part.value_schema().items():
        if field.kind not in ("float", "int", "vector"):
            continue
        for bad in _outside(field):
            path = f"{section}.{key}"
            line = _config_error([*sets, (section, key, bad)])
            assert line.startswith(f"{path} = ") and "allowed" in line, line
            with pytest.raises(ConfigError) as replaced:
                fm.replace(params, **{path: bad})
            assert str(replaced.value) == line
            with pytest.raises(ConfigError) as own:
                part.replace(**{key: bad})
            assert str(own.value) == line
            dtype = jnp.result_type(getattr(part, key))
            if jnp.issubdtype(dtype, jnp.integer) and not jnp.iinfo(dtype).min <= bad <= jnp.iinfo(dtype).max:
                continue  # a leaf of this dtype cannot hold it: refused above, before any cast
            with pytest.raises(ConfigError) as simulated:  # made without __init__: the door
                fm.simulate(_unflattened_with(params, part, key, bad), settings)
            assert str(simulated.value) == line
        checked += 1
        for good in _ends(field):
            fm.replace(params, **{f"{section}.{key}": good})
    ranged = [f for f in part.value_schema().values() if f.kind in ("float", "int", "vector")
              and (f.low is not None or f.high is not None)]
    assert checked >= len(ranged)


@pytest.mark.parametrize("section", ["robot", "limits", "initial"])
def test_the_robots_limits_and_start_check_themselves(section):
    params = NOMINAL.params
    part = getattr(params, section)
    for key, field in type(part).schema().items():
        for bad in _outside(field) + [math.nan]:
            line = _config_error([(section, key, bad)])
            with pytest.raises(ConfigError) as made:
                dataclasses.replace(part, **{key: jnp.asarray(bad)})
            assert str(made.value) == line.replace(f"{section}.{key} = {bad}", f"{section}.{key} = {float(bad)}")
            with pytest.raises(ConfigError) as replaced:
                fm.replace(params, **{f"{section}.{key}": bad})
            assert f"{section}.{key} = " in str(replaced.value)


def test_a_batch_names_the_run_that_holds_the_bad_value():
    T = jnp.array([0.4, 0.5, -0.1, 0.3])
    with pytest.raises(ConfigError, match=r"^outer\.T_y = -0\.1 is out of range \(run 2 of 4\): allowed 0\.0 < T_y$"):
        fm.replace(NOMINAL.params, **{"outer.T_y": T})


def test_a_predefined_time_at_or_below_dt_is_refused_at_simulate():
    params = fm.replace(NOMINAL.params, **{"outer.T_y": 0.05})
    line = _config_error([("outer", "T_y", 0.05), ("settings", "dt", 0.05), ("settings", "t_final", 1.0)])
    with pytest.raises(ConfigError) as err:
        fm.simulate(params, NOMINAL.settings.replace(dt=0.05, t_final=1.0))
    assert str(err.value) == line == "settings.dt = 0.05 is out of range: allowed 0 < dt < outer.T_y = 0.05"


# ---------------------------------------------------------------------------------------------
# Tracers pass: grad, jit(vmap), no recompile; the check runs once per params object
# ---------------------------------------------------------------------------------------------


def test_tracers_pass_through_grad_and_jit_vmap_without_recompiling():
    settings = NOMINAL.settings.replace(t_final=0.02)
    params = NOMINAL.params

    def iae_y(T):
        return fm.simulate(fm.replace(params, **{"outer.T_y": T}), settings).metrics["iae"][1]

    slope = jax.grad(iae_y)(0.5)
    assert np.isfinite(float(slope))
    batched = jax.jit(jax.vmap(iae_y))
    first = batched(jnp.array([0.4, 0.5]))
    size = batched._cache_size()
    second = batched(jnp.array([0.3, 0.6]))
    assert batched._cache_size() == size
    assert np.all(np.isfinite(first)) and np.all(np.isfinite(second))
    before = fm.simulate._cache_size()
    fm.simulate(fm.replace(params, **{"outer.T_y": 0.45}), settings)
    fm.simulate(fm.replace(params, **{"outer.T_y": 0.35}), settings)
    assert fm.simulate._cache_size() <= before + 1  # values are traced: one program at most


def test_the_door_checks_a_params_object_once(monkeypatch):
    from fmomr_jax import fields, validation

    calls, entries = [], []
    real, real_entries = validation._check, fields._check_entries
    monkeypatch.setattr(validation, "_check", lambda p, s: calls.append(1) or real(p, s))
    monkeypatch.setattr(fields, "_check_entries", lambda *a: entries.append(a[0]) or real_entries(*a))
    base = fm.load_config("nominal").params  # made by the constructors: every part checked
    entries.clear()
    params = fm.replace(base, **{"outer.T_x": 0.9})
    assert entries == ["outer.T_x"]  # fm.replace checked the new value, and only it
    validation.check_params(params, NOMINAL.settings)
    validation.check_params(params, NOMINAL.settings)
    assert len(calls) == 1 and entries == ["outer.T_x"]  # every part was checked where it was made
    validation.check_params(params, NOMINAL.settings.replace(dt=2e-3))  # another dt: the pair again
    assert len(calls) == 2
    # Rebuilt without the constructors (tree_map): new objects of the same arrays, each array
    # already passed against its field.
    rebuilt = jax.tree_util.tree_map(lambda x: x, params)
    validation.check_params(rebuilt, NOMINAL.settings)
    assert len(calls) == 3 and entries == ["outer.T_x"]
    # A new array in a rebuilt tree is checked, and a bad one refused.
    negated = jax.tree_util.tree_map(lambda x: -x if x is params.outer.T_y else x, params)
    with pytest.raises(ConfigError, match=r"^outer\.T_y = -0\.5 is out of range"):
        validation.check_params(negated, NOMINAL.settings)


# ---------------------------------------------------------------------------------------------
# The cases the issue found
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("changes,message", [
    ({"saturation": "clip"}, "settings.saturation = 'clip' is unknown: allowed one of ['hard', 'smooth']"),
    ({"saturation": "banana"}, "settings.saturation = 'banana' is unknown: allowed one of ['hard', 'smooth']"),
    ({"discretization": "Exact"}, "settings.discretization = 'Exact' is unknown: allowed one of ['exact', 'explicit'] "
                                  "(did you mean 'exact'?)"),
    ({"dt": -1e-3}, "settings.dt = -0.001 is out of range: allowed 0.0 < dt"),
    ({"dt": 0}, "settings.dt = 0 is out of range: allowed 0.0 < dt"),
    ({"t_final": -1}, "settings.t_final = -1 is out of range: allowed 0.0 < t_final"),
    ({"dtype": "float16"}, "settings.dtype = 'float16' is unknown: allowed one of ['float64', 'float32'] "
                           "(did you mean 'float64'?)"),
])
def test_settings_replace_refuses_what_the_cli_refuses(changes, message):
    with pytest.raises(ConfigError) as err:
        NOMINAL.settings.replace(**changes)
    assert str(err.value) == message


def test_fm_replace_refuses_m_y_and_a_negative_T():
    with pytest.raises(ConfigError, match=r"^predefined_time\.m_y = 0\.7 is out of range: allowed 0\.0 < m_y < 0\.5$"):
        fm.replace(NOMINAL.params, **{"predefined_time.m_y": 0.7})
    with pytest.raises(ConfigError, match=r"^outer\.T_y = -1\.0 is out of range: allowed 0\.0 < T_y$"):
        fm.replace(NOMINAL.params, **{"outer.T_y": -1.0})
    with pytest.raises(ConfigError, match=r"^inner\.T_w = -1\.0 is out of range"):
        fm.replace(NOMINAL.params, **{"controller.T_w": -1.0})


USER_LAWS = '''
from typing import Any

import jax.numpy as jnp

import fmomr_jax as fm


@fm.component
class Float32G(fm.PredefinedTimeFunction):
    p: Any = fm.param(0.5, low=0.0)

    def g(self, r):
        return (1.0 - jnp.exp(-jnp.abs(r) ** self.p)).astype(jnp.float32)


@fm.component
class WrongShapeG(fm.PredefinedTimeFunction):
    p: Any = fm.param(0.5, low=0.0)

    def g(self, r):
        return jnp.stack([1.0 - jnp.exp(-jnp.abs(r) ** self.p)] * 2)


@fm.component
class NoG(fm.PredefinedTimeFunction):
    p: Any = fm.param(0.5, low=0.0)
'''


@pytest.mark.parametrize("cls,expected", [
    ("Float32G", "components.predefined_time = user_g_laws:Float32G: loop(0).g(r) returned float32[]: expected "
                 "float64[]"),
    ("WrongShapeG", "components.predefined_time = user_g_laws:WrongShapeG: loop(0).g(r) returned float64[2]: "
                    "expected float64[]"),
    ("NoG", "components.predefined_time = user_g_laws:NoG: loop(0).g(r) failed: NotImplementedError: "
            "user_g_laws:NoG must define g(r)"),
])
def test_a_user_g_that_breaks_its_contract_is_one_line_naming_g(tmp_path, capsys, cls, expected):
    (tmp_path / "user_g_laws.py").write_text(textwrap.dedent(USER_LAWS))
    sets = [f"components.search_path={str(tmp_path)!r}".replace("'", '"'),
            f"components.predefined_time=user_g_laws:{cls}", "settings.t_final=0.01"]
    argv = ["simulate", *[arg for s in sets for arg in ("--set", s)]]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"fmomr simulate: error: {expected}"
    cfg = fm.load_config("nominal", sets=sets)
    with pytest.raises(ComponentError) as raised:  # a TypeError and a ConfigError, before compiling
        fm.simulate(cfg.params, cfg.settings)
    assert str(raised.value) == expected
    assert isinstance(raised.value, TypeError)
