"""The job tables ([sweep], [tune], [tune.objective], [falsify]) are declared with the config's
Field objects, checked by fields.check_table, and their defaults are written once: the specs'
dataclass defaults are the tables' (fmomr_jax/fields.py)."""

import dataclasses
import math

import pytest

from fmomr_jax.errors import ConfigError
from fmomr_jax.experiments import falsification, objectives, sweep, tune_spec
from fmomr_jax.fields import NO_DEFAULT, Field, check_table, check_value, defaults

TABLES = {
    "sweep": sweep.SWEEP_TABLE,
    "tune": tune_spec.TUNE_TABLE,
    "tune.objective": objectives.OBJECTIVE_TABLE,
    "falsify": falsification.FALSIFY_TABLE,
}

# The spec each table fills, and the keys of the table that are not one of its fields.
SPECS = {
    "tune": (tune_spec.TuneSpec, set()),
    "tune.objective": (objectives.Objective, set()),
    "falsify": (falsification.FalsifySpec, {"vary", "description"}),
}


@pytest.mark.parametrize("name", sorted(TABLES))
def test_every_key_of_a_job_table_is_a_field(name):
    assert all(isinstance(f, Field) for f in TABLES[name].values())


@pytest.mark.parametrize("name", sorted(SPECS))
def test_a_specs_defaults_are_its_tables(name):
    spec, not_fields = SPECS[name]
    table = TABLES[name]
    fields = {f.name: f for f in dataclasses.fields(spec)}
    assert set(table) - not_fields <= set(fields)
    for key, field in table.items():
        if key in not_fields or field.default is NO_DEFAULT or field.kind == "table":
            continue
        default = fields[key].default
        if key == "gradient_cost":  # the table's "measure" is the spec's None
            assert (field.default, default) == ("measure", None)
        elif isinstance(default, tuple):
            assert tuple(field.default) == default, key
        else:
            assert field.default == default, key


def _edges(field):
    """(value, accepted) at each end of a numeric field's range, from the field itself."""
    out = []
    for end, is_open, step in ((field.low, field.low_open, -1), (field.high, field.high_open, 1)):
        if end is None:
            continue
        if field.kind == "int":
            inside = int(end) - step if is_open else int(end)
            out += [(inside, True), (inside + step, False)]
        else:
            out.append((float(end), not is_open))
            out.append((float(end) + step * max(abs(end), 1.0) * 1e-9, False))
    return out


CASES = [(name, key, value, ok) for name, table in sorted(TABLES.items()) for key, field in table.items()
         if field.kind in ("int", "float") for value, ok in _edges(field)]


@pytest.mark.parametrize("name, key, value, ok", CASES, ids=[f"{c[0]}.{c[1]}={c[2]}" for c in CASES])
def test_the_ends_of_every_range_are_on_the_right_side(name, key, value, ok):
    field = TABLES[name][key]
    if ok:
        assert check_value(f"{name}.{key}", value, field) == value
    else:
        with pytest.raises(ConfigError) as err:
            check_value(f"{name}.{key}", value, field)
        assert str(err.value).startswith(f"{name}.{key} = ") and "\n" not in str(err.value)
        assert "allowed" in str(err.value)


@pytest.mark.parametrize("name", sorted(TABLES))
def test_an_unknown_key_names_the_nearest_known_one(name):
    table = TABLES[name]
    key = sorted(table)[0]
    with pytest.raises(ConfigError, match=rf"^{name}\.{key}x is not a known key: allowed .*did you mean '{key}'"):
        check_table(name, {f"{key}x": 1}, table)


def test_a_table_left_empty_is_its_defaults_and_a_required_key_is_named():
    assert check_table("sweep", {}, sweep.SWEEP_TABLE) == defaults(sweep.SWEEP_TABLE)
    with pytest.raises(ConfigError, match=r"^tune.fields is missing: allowed a non-empty list"):
        check_table("tune", {}, tune_spec.TUNE_TABLE)
    assert tune_spec.parse_spec({"fields": ["outer.T_y"]}).run_clip_norm == math.inf


def test_list_fields_check_each_entry_and_repeats():
    with pytest.raises(ConfigError, match=r"^tune.fields = \[\"outer.T_y\", \"outer.T_y\"\] names an entry twice"):
        tune_spec.parse_spec({"fields": ["outer.T_y", "outer.T_y"]})
    with pytest.raises(ConfigError, match=r"^falsify.methods: 'anneal' is unknown: allowed one of"):
        falsification.parse_methods("gradient,anneal")
    assert falsification.parse_methods("gradient, cmaes") == ("gradient", "cmaes")
    with pytest.raises(ConfigError, match=r"^tune.objective.axis_weights = -1 is out of range: allowed a number or a list of 3"):
        tune_spec.parse_spec({"fields": ["outer.T_y"], "objective": {"axis_weights": [1, -1, 1]}})
