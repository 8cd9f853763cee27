"""One name per parameter: each belongs to the component that uses it (``outer.T_y``,
``predefined_time.m_y``), and ``[controller]`` / ``controller.KEY`` is an input alias that maps
to exactly one field and never appears in an output. No compilation here: configs, paths and
tables only."""

from pathlib import Path

import jax
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.config import canonical_path, load_config, schema_for
from fmomr_jax.experiments import distributions as D
from fmomr_jax.experiments import tune_outputs, tune_spec, tuning
from fmomr_jax.model.controllers import CONTROLLER_KEYS, PAPER_CLASSES

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "predefined_time"
USER_G = {"components": {"predefined_time": "sanchez_torres:SanchezTorres"}, "predefined_time": {"p": 0.4}}


def _same(a, b):
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_every_controller_key_is_the_field_of_exactly_one_kind():
    for key, kind in CONTROLLER_KEYS.items():
        owners = {k for k, classes in PAPER_CLASSES.items() for cls in classes if key in cls.schema()}
        assert owners == {kind}, key
        assert canonical_path(f"controller.{key}") == f"{kind}.{key}"
    # m and sigma are the predefined-time function's, the times the laws'.
    assert CONTROLLER_KEYS["m_y"] == CONTROLLER_KEYS["sigma_w"] == "predefined_time"
    assert CONTROLLER_KEYS["T_y"] == "outer" and CONTROLLER_KEYS["T_w"] == "inner"
    assert not {"m_x", "sigma_x"} & set(fm.PaperOuter.schema()) and "m_w" not in fm.PaperInner.schema()
    assert canonical_path("outer.T_y") == "outer.T_y" and canonical_path("settings.dt") == "settings.dt"


def test_the_controller_table_and_controller_paths_are_the_same_fields_as_their_sections():
    alias = load_config("nominal", {"controller": {"T_y": 0.4, "m_y": 0.3, "gamma_r": 0.02}},
                        sets=["controller.sigma_w=0.5", "controller.k_d=3"])
    canonical = load_config("nominal", {"outer": {"T_y": 0.4}, "predefined_time": {"m_y": 0.3},
                                        "compensator": {"gamma_r": 0.02}},
                            sets=["predefined_time.sigma_w=0.5", "inner.k_d=3"])
    assert alias.data == canonical.data and "controller" not in alias.data
    _same(alias.params, canonical.params)
    assert float(alias.params.predefined_time.m_y) == 0.3 and float(alias.params.inner.k_d) == 3.0


def test_a_field_given_under_both_names_or_an_unknown_alias_key_is_one_line():
    with pytest.raises(fm.ConfigError, match=r"^controller.T_y and outer.T_y are both given: allowed one of them"):
        load_config("nominal", {"controller": {"T_y": 0.4}, "outer": {"T_y": 0.3}})
    with pytest.raises(fm.ConfigError, match=r"^--set controller.T_q is not a known key: allowed controller.KEY for "
                                             r"KEY in .*did you mean 'T_y'"):
        load_config("nominal", sets=["controller.T_q=0.4"])
    with pytest.raises(fm.ConfigError, match=r"^sweep.vary.outer.T_y is given twice \(as controller.T_y and outer.T_y\)"):
        D.parse_vary({"controller.T_y": {"uniform": [0.3, 0.4]}, "outer.T_y": {"uniform": [0.3, 0.4]}},
                     load_config("nominal").data)


def test_replacing_g_removes_m_and_sigma_from_the_schema_and_says_so_in_one_line():
    data = {**USER_G}
    schema = schema_for(load_config("nominal", data, base_dir=EXAMPLE).data)
    assert set(schema["predefined_time"]) == {"p"}
    paper = schema_for(load_config("nominal").data)["predefined_time"]
    assert set(paper) == {f"{g}_{a}" for g in ("m", "sigma") for a in ("x", "y", "theta", "w")}
    message = (r"^--set controller.m_y is predefined_time.m_y: the predefined_time component is "
               r"sanchez_torres:SanchezTorres, which has no m_y; its fields are p$")
    with pytest.raises(fm.ConfigError, match=message):
        load_config("nominal", data, sets=["controller.m_y=0.3"], base_dir=EXAMPLE)
    with pytest.raises(fm.ConfigError, match=r"^--set predefined_time.m_y is not a known key: allowed \['p'\]"):
        load_config("nominal", data, sets=["predefined_time.m_y=0.3"], base_dir=EXAMPLE)
    with pytest.raises(fm.ConfigError, match=r"^controller.sigma_x is predefined_time.sigma_x: the predefined_time "
                                             r"component is sanchez_torres:SanchezTorres"):
        load_config("nominal", {**data, "controller": {"sigma_x": 0.3}}, base_dir=EXAMPLE)


def test_outputs_use_the_one_name_whatever_name_the_input_used():
    cfg = load_config("nominal")
    (d,) = D.parse_vary({"controller": {"T_y": {"uniform": [0.3, 0.5]}}}, cfg.data)
    assert d.path == "outer.T_y"  # the sweep's column, its stream and its summary's key
    assert set(D.columns(D.sample([d], 4, seed=0))) == {"outer.T_y"}
    spec = tune_spec.parse_spec({"fields": ["controller.T_y", "controller.m_y"],
                              "bounds": {"controller.T_y": [0.1, 0.5]},
                              "vary": {"controller.k_d": {"uniform": [1.0, 2.0]}}})
    assert spec.fields == ("outer.T_y", "predefined_time.m_y") and set(spec.bounds) == {"outer.T_y"}
    assert set(spec.vary) == {"inner.k_d"}
    # tuned.toml: the file's [controller] folded into the sections, the tuned values beside them.
    _, _, overrides = tune_spec.load_tuning_file({"preset": "nominal", "controller": {"T_x": 0.9},
                                               "tune": {"fields": ["controller.T_y"]}})
    tuned = tune_outputs.tuned_overrides(overrides, {"outer.T_y": 0.45})
    assert tuned == {"preset": "nominal", "outer": {"T_x": 0.9, "T_y": 0.45}}
    reread = load_config(None, tuned)
    assert (reread.data["outer"]["T_x"], reread.data["outer"]["T_y"]) == (0.9, 0.45)


def test_a_restarts_perturbation_follows_the_fields_not_the_order_or_names_of_the_keys():
    spec = tune_spec.parse_spec({"fields": ["outer.T_y", "predefined_time.m_y", "compensator.gamma_r"],
                              "restarts": 2, "seed": 3})
    u = {"outer.T_y": np.float64(0.1), "predefined_time.m_y": np.float64(-0.4), "compensator.gamma_r": np.float64(-4.6)}
    sorted_u = dict(sorted(u.items()))  # the order an optax update gives back
    a, b = tuning.perturbed_start(u, spec, 2, 1), tuning.perturbed_start(sorted_u, spec, 2, 1)
    assert list(a) == list(b) == list(spec.fields)
    assert all(float(a[p]) == float(b[p]) for p in spec.fields)
    draws = np.random.default_rng([3, 2, 1]).standard_normal(3) * spec.restart_spread
    np.testing.assert_allclose([float(a[p]) - float(u[p]) for p in spec.fields], draws, rtol=1e-12)


# --- [settings] is Settings; the component choices are in [components] ----------------------

OLD_AND_NEW = [  # an old settings key, its value, and what it is now
    ("settings.controller=smc", ("components", "controller", "smc")),
    ("settings.filter=false", ("components", "estimator", "none")),
    ("settings.filter=true", ("components", "estimator", "kalman")),
    ("settings.reference=figure8", ("components", "reference", "figure8")),
    ("settings.plant=kinematic", ("components", "plant", "kinematic")),
    ("settings.uncertainty=paper_alt", ("plant", "uncertainty", "paper_alt")),
]


def test_settings_is_settings_and_the_component_choices_are_components():
    import dataclasses

    from fmomr_jax.config import SCHEMA, SETTINGS_ALIASES

    fields = {f.name for f in dataclasses.fields(fm.Settings)} - {"reference"}  # reference: a Python function
    assert set(SCHEMA["settings"]) == fields
    data = load_config("nominal").data
    assert set(data["settings"]) == fields and not SETTINGS_ALIASES.keys() & data["settings"].keys()
    assert {k: data["components"][k] for k in ("controller", "estimator", "sensor", "reference", "plant")} == {
        "controller": "ptc", "estimator": "kalman", "sensor": "gaussian", "reference": "circle", "plant": "dynamic"}
    assert data["plant"] == {"uncertainty": "paper"}


@pytest.mark.parametrize("old, new", OLD_AND_NEW, ids=[o for o, _ in OLD_AND_NEW])
def test_an_old_settings_key_is_its_one_name_in_a_set_a_file_and_a_sweep(old, new):
    section, key, value = new
    by_new = load_config("nominal", sets=[f"{section}.{key}={value}"])
    by_set = load_config("nominal", sets=[old])
    path, raw = old.split("=")
    by_file = load_config("nominal", {"settings": {path.split(".")[1]: {"true": True, "false": False}.get(raw, raw)}})
    assert by_set.data == by_new.data == by_file.data and by_new.data[section][key] == value
    assert type(by_set.params.plant) is type(by_new.params.plant)
    assert type(by_set.params.estimator) is type(by_new.params.estimator)
    assert type(by_set.params.outer) is type(by_new.params.outer)
    # In [sweep.vary] too: the column is the one name, the draws the old key's stream.
    spec = {"choice": [{"true": True, "false": False}.get(raw, raw)]}
    (d,) = D.parse_vary({path: spec}, load_config("nominal").data)
    assert (d.path, d.values, d.static) == (f"{section}.{key}", (value,), True)


def test_an_old_settings_key_and_its_one_name_both_given_is_one_line():
    with pytest.raises(fm.ConfigError, match=r"^settings.controller and components.controller are both given"):
        load_config("nominal", {"settings": {"controller": "smc"}, "components": {"controller": "ptc"}})
    with pytest.raises(fm.ConfigError, match=r"^settings.uncertainty and plant.uncertainty are both given"):
        load_config("nominal", {"settings": {"uncertainty": "none"}, "plant": {"uncertainty": "paper"}})
    with pytest.raises(fm.ConfigError, match=r"^settings.filter = 'yes' has the wrong type: allowed true or false"):
        load_config("nominal", {"settings": {"filter": "yes"}})


def test_a_varied_component_choice_is_among_the_papers_and_others_are_one_sweep_each():
    data = load_config("nominal").data
    with pytest.raises(fm.ConfigError, match=r"'mylab:Mine' is not one of the paper's estimator components"):
        D.parse_vary({"components.estimator": {"grid": ["kalman", "mylab:Mine"]}}, data)
    with pytest.raises(fm.ConfigError, match=r"components.outer cannot vary"):
        D.parse_vary({"components.outer": {"grid": ["paper", "proportional"]}}, data)
    (d,) = D.parse_vary({"components.controller": {"grid": ["ptc", "smc"]}}, data)
    assert d.static and d.values == ("ptc", "smc")
    # The stream of a moved key is the old key's: a sweep draws what it drew under the old name.
    (old,) = D.parse_vary({"settings.controller": {"choice": ["ptc", "smc"]}}, data)
    (new,) = D.parse_vary({"components.controller": {"choice": ["ptc", "smc"]}}, data)
    assert old == new and new.stream == D.Distribution("settings.controller", "choice").stream
