"""Validation at its edges, generated from the schema: for every ranged field of the config's
SCHEMA and of every registered component's section (and of a user's law, the example's), the
end value itself and its nearest neighbour beyond are each on the right side of the range,
through the config's own validation (``config.validate``); and every predefined time (a field
declared ``above_dt``) equal to the sample time is refused, one float above it accepted."""

from pathlib import Path

import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.config import SCHEMA, is_paper_choice, schema_for, validate
from fmomr_jax.registry import KINDS, registered

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "user_outer_law"
USER_LAW = {"components": {"outer": "bounded_arctan:BoundedArctanLaw", "search_path": [str(EXAMPLE)]}}


def _sections():
    """(label, components table, section, key, field) for every field of every section."""
    for section, fields in SCHEMA.items():
        for key, field in fields.items():
            yield section, {}, section, key, field
    for kind in KINDS:
        for name in sorted(registered(kind)):
            if is_paper_choice(kind, name):
                continue  # read from the paper's section of its kind ([filter], [noise], ...): above
            components = {"components": {kind: name}}
            for key, field in schema_for(components)[kind].items():
                yield f"{kind}={name}", components, kind, key, field
    for key, field in schema_for(USER_LAW)["outer"].items():
        yield "outer=BoundedArctanLaw", USER_LAW, "outer", key, field


def _edges(field):
    """(value, accepted) at each finite end of a numeric field's range. A closed end: the end is
    accepted, its nearest neighbour beyond refused. An open end: the end is refused, its nearest
    neighbour inside accepted. (Neighbour: the next integer, or the next float.)"""
    out = []
    ends = [(field.low, field.low_open, -1), (field.high, field.high_open, 1)]
    if field.kind == "rules":  # a rule base's widths: each > low
        ends = ends[:1]
    for end, is_open, outward in ends:
        if end is None:
            continue
        if field.kind == "int":
            beyond, inside = int(end) + outward, int(end) - outward
            end = int(end)
        else:
            end = float(end)
            beyond, inside = (float(np.nextafter(end, outward * np.inf)), float(np.nextafter(end, -outward * np.inf)))
        out += [(end, False), (inside, True)] if is_open else [(end, True), (beyond, False)]
    return out


CASES = [(label, components, section, key, value, ok)
         for label, components, section, key, field in _sections()
         if field.kind in ("float", "int", "vector", "rules") for value, ok in _edges(field)]


@pytest.mark.parametrize("label, components, section, key, value, ok", CASES,
                         ids=[f"{c[0]}:{c[2]}.{c[3]}={c[4]!r}" for c in CASES])
def test_every_end_of_every_range_is_on_the_right_side(label, components, section, key, value, ok):
    schema = schema_for(components)
    data = {section: {key: value}}
    if ok:
        out = validate(data, schema)[section]
        got = out.get(key, out.get({"position_covariance": "position_std",
                                   "velocity_covariance": "velocity_std"}.get(key, key)))
        assert np.all(np.isfinite(np.asarray(got, float)) | np.isinf(value))
    else:
        with pytest.raises(fm.ConfigError) as err:
            validate(data, schema)
        message = str(err.value)
        assert "\n" not in message and message.startswith(f"{section}.{key}") and "allowed" in message


def test_the_cases_cover_every_ranged_field():
    ranged = {(c[0], c[2], c[3]) for c in CASES}
    assert ("settings", "settings", "dt") in ranged and ("predefined_time=arctan", "predefined_time", "rho2") in ranged
    assert ("outer=BoundedArctanLaw", "outer", "alpha_y") in ranged
    assert len(ranged) >= 76, len(ranged)


# The config's sections (what the presets hold) and a user's law; a registered class of a paper
# section has the same paths as the section.
ABOVE_DT = sorted({(label, section, key) for label, components, section, key, field in _sections()
                   if field.above_dt and "=" not in label or label == "outer=BoundedArctanLaw" and field.above_dt})


@pytest.mark.parametrize("label, section, key", ABOVE_DT, ids=[f"{a}:{b}.{c}" for a, b, c in ABOVE_DT])
def test_a_predefined_time_equal_to_the_sample_time_is_refused_one_float_above_accepted(label, section, key):
    base = USER_LAW if label == "outer=BoundedArctanLaw" else {}
    dt = fm.load_config("nominal", base or None).data["settings"]["dt"]
    with pytest.raises(fm.ConfigError) as err:
        fm.load_config("nominal", base or None, sets=[f"{section}.{key}={dt!r}"])
    assert str(err.value) == f"settings.dt = {dt} is out of range: allowed 0 < dt < {section}.{key} = {dt}"
    above = float(np.nextafter(dt, np.inf))
    cfg = fm.load_config("nominal", base or None, sets=[f"{section}.{key}={above!r}"])
    assert cfg.data[section][key] == above


def test_every_predefined_time_is_in_the_cases():
    assert {("outer", "outer", k) for k in ("T_x", "T_y", "T_theta")} <= set(ABOVE_DT)
    assert ("inner", "inner", "T_w") in ABOVE_DT and ("outer=BoundedArctanLaw", "outer", "T_y") in ABOVE_DT
