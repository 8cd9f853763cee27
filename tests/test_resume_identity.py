"""What makes two sweeps (or two searches) the same: a property over every field of their
identity. Change any one (the run count, the seed, the chunk size, the block, the varied
distributions, or any value of the config, section by section) and a resume into the first
one's directory is refused in one line naming what differs, instead of reusing its chunks.
(A tuning has no resume: it writes its outputs at the end, so it has no identity to guard.)

Nothing is simulated: the identities come from the loaded specs, and the directories' markers
from opening their stores."""

import copy

import pytest

import fmomr_jax as fm
from fmomr_jax.config import SCHEMA
from fmomr_jax.experiments.falsification import load_falsify
from fmomr_jax.experiments.falsify_report import Store
from fmomr_jax.experiments.sweep import load_sweep
from fmomr_jax.experiments.sweep_store import SweepStore

SWEEP = {"preset": "nominal", "settings": {"t_final": 0.2},
         "sweep": {"runs": 8, "seed": 1, "chunk": 4, "block": 4,
                   "vary": {"initial.pose": {"disk": 0.5, "heading": [-0.2, 0.2]}}}}
SEARCH = {"preset": "nominal", "settings": {"t_final": 0.2},
          "falsify": {"budget": 16, "seed": 0, "methods": ["random", "sobol"],
                      "vary": {"initial.pose": {"disk": 0.5, "heading": [-0.2, 0.2]}}}}


def _nudged(value):
    """A valid value next to ``value``: a number a little larger (a vector's entries alike; no
    limit becomes a finite one); a switch flipped."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, float):
        return 1e3 if value == float("inf") else value * (1 + 1e-6) if value else 1e-6
    if isinstance(value, list) and value and all(isinstance(v, float) for v in value):
        return [_nudged(v) for v in value]
    return None


def _config_changes():
    """(section, key, new value) for one numeric value of every section of the base config."""
    data = fm.load_config("nominal", {"settings": {"t_final": 0.2}}).data
    out = []
    for section in SCHEMA:
        if section in ("components", "settings") or section not in data:
            continue
        for key, value in data[section].items():
            new = _nudged(value)
            if new is not None and SCHEMA[section][key].kind in ("float", "vector", "bool"):
                out.append((section, key, new))
                break
    out.append(("settings", "band", data["settings"]["band"] * 1.5))
    out.append(("settings", "dt", 5e-4))
    return out


CONFIG_CHANGES = _config_changes()


def test_every_section_of_the_config_is_changed_once():
    sections = {s for s, _, _ in CONFIG_CHANGES}
    assert {"robot", "limits", "initial", "outer", "inner", "compensator", "predefined_time", "filter",
            "noise", "reference", "settings"} <= sections


def _sweep_variants():
    out = [("runs", lambda d: d["sweep"].update(runs=12)),
           ("seed", lambda d: d["sweep"].update(seed=2)),
           ("chunk", lambda d: d["sweep"].update(chunk=2)),
           ("block", lambda d: d["sweep"].update(block=8)),
           ("vary", lambda d: d["sweep"]["vary"]["initial.pose"].update(disk=0.6))]
    for section, key, value in CONFIG_CHANGES:
        out.append(("config", lambda d, s=section, k=key, v=value: d.setdefault(s, {}).update({k: v})))
    return out


VARIANTS = _sweep_variants()


@pytest.mark.parametrize("differs, change", VARIANTS,
                         ids=[f"{d}-{i}" for i, (d, _) in enumerate(VARIANTS)])
def test_a_resume_into_another_sweeps_directory_is_refused(tmp_path, differs, change):
    first = load_sweep(copy.deepcopy(SWEEP))
    SweepStore(tmp_path, first.identity(), resume=False).open()
    SweepStore(tmp_path, load_sweep(copy.deepcopy(SWEEP)).identity(), resume=True).open()  # the same: reopens
    data = copy.deepcopy(SWEEP)
    change(data)
    other = load_sweep(data)
    assert [k for k in first.identity() if first.identity()[k] != other.identity()[k]] == [differs]
    with pytest.raises(fm.ConfigError) as err:
        SweepStore(tmp_path, other.identity(), resume=True).open()
    assert f"holds a different sweep (differs in {differs})" in str(err.value) and "\n" not in str(err.value)


SEARCH_VARIANTS = [("budget", lambda d: d["falsify"].update(budget=32)),
                   ("seed", lambda d: d["falsify"].update(seed=1)),
                   ("methods", lambda d: d["falsify"].update(methods=["random"])),
                   ("falsify", lambda d: d["falsify"].update(temperature=0.05)),
                   ("falsify", lambda d: d["falsify"]["vary"]["initial.pose"].update(disk=0.6))]
SEARCH_VARIANTS += [("config", lambda d, s=s, k=k, v=v: d.setdefault(s, {}).update({k: v}))
                    for s, k, v in CONFIG_CHANGES]


@pytest.mark.parametrize("differs, change", SEARCH_VARIANTS,
                         ids=[f"{d}-{i}" for i, (d, _) in enumerate(SEARCH_VARIANTS)])
def test_a_resume_into_another_searchs_directory_is_refused(tmp_path, differs, change):
    first = load_falsify(copy.deepcopy(SEARCH))
    Store(tmp_path, first.identity(), resume=False)
    Store(tmp_path, load_falsify(copy.deepcopy(SEARCH)).identity(), resume=True)  # the same: reopens
    data = copy.deepcopy(SEARCH)
    change(data)
    other = load_falsify(data)
    changed = [k for k in first.identity() if first.identity()[k] != other.identity()[k]]
    assert differs in changed
    with pytest.raises(fm.ConfigError, match=r"^--resume: .* holds another search") as err:
        Store(tmp_path, other.identity(), resume=True)
    assert "\n" not in str(err.value)
