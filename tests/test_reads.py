"""Nothing that changes nothing (fmomr_jax.engine.reads): a field the loop as configured reads
changes a run when it changes; one it does not read changes nothing, and naming it to change
(--set, [sweep.vary], [tune] fields, [falsify.vary], the explorer) is a one-line error before
anything compiles. Checked as a property over every traced field of every shipped component,
and of a user's predefined-time function, outer law and plant."""

import textwrap
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.config import load_config
from fmomr_jax.engine.reads import check_read, read_paths
from fmomr_jax.model.predefined_time import PredefinedTimeFunction

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["settings.t_final=0.03"]
# Off the reference on every axis, so that every law's predicted band entry depends on its gains.
START = ["initial.pose=[0.3, 0.5, 0.4]"]


@fm.component
class ExpClass(PredefinedTimeFunction):
    """A user's predefined-time function, g(r) = 1 - exp(-r^q), 0 < q < 1 (numeric inverse)."""

    q: Any = fm.param(0.5, low=0.0, high=1.0)

    def g(self, r):
        return -jnp.expm1(-(r**self.q))


def _configs():
    """(name, params, settings) of every shipped component, and of a user's g, law and plant."""
    user_g = {"components": {"predefined_time": "test_reads:ExpClass"}, "predefined_time": {"q": 0.5}}
    law = {"components": {"outer": "bounded_arctan:BoundedArctanLaw"}}
    plant = {"components": {"plant": "actuators:WeakActuators"}}
    disturbance = {"components": {"disturbance": "sinusoids:WheelSinusoids"}}
    cases = {
        "paper (ptc, filter, noise)": ("paper", None, [], None),
        "nominal (noise off)": ("nominal", None, [], None),
        "ptc_no_fnn, no filter, coupling": ("paper", None, ["settings.controller=ptc_no_fnn", "settings.filter=false",
                                                             "settings.coupling=true"], None),
        "smc": ("paper", None, ["settings.controller=smc"], None),
        "fpfnnsmc, explicit": ("paper", None, ["settings.controller=fpfnnsmc", "settings.discretization=explicit"],
                               None),
        "kinematic plant, figure8": ("paper", None, ["settings.plant=kinematic", "settings.reference=figure8"], None),
        "arctan": ("nominal", {"components": {"predefined_time": "arctan"}}, [], None),
        "a user's g": ("nominal", user_g, [], Path(__file__).parent),
        "a user's outer law": ("nominal", law, [], ROOT / "examples" / "user_outer_law"),
        "a user's plant": ("nominal", plant, [], ROOT / "examples" / "plant"),
        "a user's disturbance": ("nominal", disturbance, [], ROOT / "examples" / "disturbance"),
    }
    for name, (preset, data, sets, base_dir) in cases.items():
        cfg = load_config(preset, data, sets=[*SHORT, *START, *sets], base_dir=base_dir)
        yield name, cfg.params, cfg.settings.replace(record=True)


CONFIGS = list(_configs())


def _nudge(x):
    """Another value of a leaf: an integer (a seed) + 1, inf (no limit) 1, 0 0.001, else 3 % less."""
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.integer):
        return x + 1
    return jnp.where(jnp.isinf(x), 1.0, jnp.where(x == 0, 1e-3, 0.97 * x)).astype(x.dtype)


def _leaves_with_paths(params):
    return [(".".join(str(k.name) for k in path), leaf) for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]]


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


@pytest.mark.parametrize("name, params, settings", CONFIGS, ids=[c[0] for c in CONFIGS])
@pytest.mark.extended
def test_a_field_is_read_exactly_when_changing_it_changes_the_run(name, params, settings):
    read = read_paths(params, settings)
    base = fm.simulate(params, settings)
    paths = _leaves_with_paths(params)
    unread = []
    for path, leaf in paths:
        changed = fm.simulate(fm.replace(params, **{path: _nudge(leaf)}), settings)
        differs = not _same(base, changed)
        assert differs == (path in read), f"{name}: {path} read={path in read} but changing it changes the run: {differs}"
        if path in read:
            assert check_read(params, settings, path) == path
        else:
            unread.append(path)
            with pytest.raises(fm.ConfigError, match=rf"^{path} changes nothing: the loop as configured does not read"):
                check_read(params, settings, path)
    assert fm.simulate._cache_size() >= 1  # the nudges are values: one compiled loop per config (below)
    assert len(read) + len(unread) == len(paths)


def test_the_nudges_are_values_and_never_recompile():
    name, params, settings = CONFIGS[1]
    fm.simulate(params, settings)
    before = fm.simulate._cache_size()
    for path, leaf in _leaves_with_paths(params)[:5]:
        fm.simulate(fm.replace(params, **{path: _nudge(leaf)}), settings)
    assert fm.simulate._cache_size() == before


def test_what_each_shipped_loop_leaves_unread():
    """The unread fields, named: the noise's with the noise off, h's wheel loop under the
    sliding-mode wheel law."""
    unread = {name: {p for p, _ in _leaves_with_paths(params)} - read_paths(params, settings)
              for name, params, settings in CONFIGS}
    assert unread["paper (ptc, filter, noise)"] == set()
    noise = {"sensor.position_std", "sensor.velocity_std", "sensor.seed"}
    assert unread["nominal (noise off)"] == noise
    # Another g: the paper's m and sigma are gone with h, so nothing of it is left unread.
    assert unread["arctan"] == noise
    assert unread["a user's g"] == noise
    # The sliding-mode wheel law has no predefined-time term: h's wheel-loop m and sigma.
    assert unread["smc"] == {"predefined_time.m_w", "predefined_time.sigma_w"}
    assert unread["a user's outer law"] >= noise


def _write(tmp_path, text):
    (tmp_path / "mylab.py").write_text(textwrap.dedent('''
        from typing import Any
        import jax.numpy as jnp
        import fmomr_jax as fm
        from fmomr_jax.model.predefined_time import PredefinedTimeFunction

        @fm.component
        class ExpClass(PredefinedTimeFunction):
            q: Any = fm.param(0.5, low=0.0, high=1.0)

            def g(self, r):
                return -jnp.expm1(-(r ** self.q))
        '''))
    path = tmp_path / "job.toml"
    path.write_text('preset = "nominal"\n[components]\npredefined_time = "mylab:ExpClass"\n[settings]\n'
                    't_final = 0.2\n' + textwrap.dedent(text))
    return path


def _write_smc(tmp_path, text):
    path = tmp_path / "smc.toml"
    path.write_text('preset = "nominal"\n[settings]\ncontroller = "smc"\nt_final = 0.2\n' + textwrap.dedent(text))
    return path


# The sliding-mode wheel law has no predefined-time term: the wheel loop's m and sigma of h are
# unread (the outer axes' are read: the FP baseline's predicted band entry uses h).
MESSAGE = (r"predefined_time.m_w changes nothing: the loop as configured does not read predefined_time.m_w of "
           r"fmomr_jax.model.predefined_time:PaperPredefinedTime \(of predefined_time it reads m_x, m_y, m_theta, "
           r"sigma_x, sigma_y, sigma_theta\)$")
# Beside a user's g, the paper's m and sigma are not fields at all; their alias says whose they were.
ALIAS = (r"controller.m_y is predefined_time.m_y: the predefined_time component is mylab:ExpClass, which has no "
         r"m_y; its fields are q$")


@pytest.mark.extended
def test_a_sweep_of_a_gain_the_loop_does_not_read_is_an_error_before_compiling(tmp_path):
    from fmomr_jax.experiments.sweep import sweep

    before = fm.simulate._cache_size()
    path = _write_smc(tmp_path, '[sweep]\nruns = 8\nseed = 0\n[sweep.vary]\n"predefined_time.m_w" = { uniform = [0.1, 0.4] }\n')
    with pytest.raises(fm.ConfigError, match=r"^sweep.vary." + MESSAGE):
        sweep(str(path), progress=False, plots=False, log=lambda *_: None)
    path = _write(tmp_path, '[sweep]\nruns = 8\nseed = 0\n[sweep.vary]\n"controller.m_y" = { uniform = [0.1, 0.4] }\n')
    with pytest.raises(fm.ConfigError, match=r"^sweep.vary." + ALIAS):
        sweep(str(path), progress=False, plots=False, log=lambda *_: None)
    assert fm.simulate._cache_size() == before
    # The function's own parameter is swept by its name.
    path = _write(tmp_path, '[sweep]\nruns = 2\nseed = 0\n[sweep.vary]\n"predefined_time.q" = { uniform = [0.3, 0.7] }\n')
    table = sweep(str(path), progress=False, plots=False, log=lambda *_: None).table.to_pandas()
    assert table["iae.y"].nunique() == 2


def test_a_tuning_of_a_gain_the_loop_does_not_read_is_an_error(tmp_path):
    from fmomr_jax.experiments.tune_spec import load_tuning_file
    from fmomr_jax.experiments.tuning import tune

    path = _write_smc(tmp_path, '[tune]\nfields = ["outer.kp_y", "predefined_time.m_w"]\nsteps = 1\ntrain_runs = 2\n'
                                'held_out_runs = 2\n')
    cfg, spec, _ = load_tuning_file(str(path))
    with pytest.raises(fm.ConfigError, match=r"^tune.fields: " + MESSAGE):
        tune(cfg, spec, log=None)
    path = _write(tmp_path, '[tune]\nfields = ["outer.T_y", "controller.m_y"]\nsteps = 1\ntrain_runs = 2\n')
    cfg, spec, _ = load_tuning_file(str(path))
    with pytest.raises(fm.ConfigError, match=r"^tune.fields: predefined_time.m_y is not a known key: allowed \['q'\]$"):
        tune(cfg, spec, log=None)


def test_a_search_over_a_gain_the_loop_does_not_read_is_an_error(tmp_path):
    from fmomr_jax.experiments.falsification import load_falsify

    path = _write_smc(tmp_path, '[falsify]\nbudget = 8\n[falsify.vary]\n"predefined_time.m_w" = { box = [0.1, 0.4] }\n')
    with pytest.raises(fm.ConfigError, match=r"^falsify.vary." + MESSAGE):
        load_falsify(str(path))
    path = _write(tmp_path, '[falsify]\nbudget = 8\n[falsify.vary]\n"controller.m_y" = { box = [0.1, 0.4] }\n')
    with pytest.raises(fm.ConfigError, match=r"^falsify.vary." + ALIAS):
        load_falsify(str(path))


def test_a_set_the_loop_does_not_read_is_an_error(tmp_path, capsys):
    from fmomr_jax.cli import main

    path = _write_smc(tmp_path, "")
    assert main(["simulate", "--config", str(path), "--set", "predefined_time.m_w=0.3"]) == 2
    assert capsys.readouterr().err.strip().endswith(MESSAGE.replace("\\", "").rstrip("$"))
    path = _write(tmp_path, "")
    assert main(["simulate", "--config", str(path), "--set", "controller.m_y=0.3"]) == 2
    assert capsys.readouterr().err.strip().endswith(ALIAS.replace("\\", "").rstrip("$"))
    # A user's outer law: the paper's K_p is not a field of the loop at all; its own T_y is.
    law = ROOT / "examples" / "user_outer_law"
    data = {"components": {"outer": "bounded_arctan:BoundedArctanLaw"}}
    with pytest.raises(fm.ConfigError, match=r"^--set controller.kp_x is outer.kp_x: the outer component is "
                                             r"bounded_arctan:BoundedArctanLaw, which has no kp_x; its fields are "
                                             r"T_x, T_y, T_theta, alpha_x"):
        load_config("nominal", data, sets=["controller.kp_x=3"], base_dir=law)
    assert float(load_config("nominal", data, sets=["controller.T_y=0.3"], base_dir=law).params.outer.T_y) == 0.3
    # The noise off: its seed changes nothing, and the message names the option.
    with pytest.raises(fm.ConfigError, match=r"^--set noise.seed changes nothing: .* of "
                                             r"fmomr_jax.model.sensor:GaussianNoise \(its options: enabled = false"):
        load_config("nominal", sets=["noise.seed=3"])
    assert float(load_config("paper", sets=["noise.seed=3"]).params.sensor.seed) == 3  # on: it is read


def test_a_sweep_or_search_set_the_loop_does_not_read_is_an_error(tmp_path):
    from fmomr_jax.experiments.falsification import load_falsify
    from fmomr_jax.experiments.sweep import load_sweep

    path = _write_smc(tmp_path, '[sweep]\nruns = 2\nseed = 0\n[sweep.vary]\n"outer.kp_y" = { uniform = [3, 7] }\n')
    with pytest.raises(fm.ConfigError, match=r"^--set " + MESSAGE):
        load_sweep(str(path), sets=["predefined_time.m_w=0.3"])
    assert load_sweep(str(path), sets=["outer.T_y=0.3"]).config.data["outer"]["T_y"] == 0.3
    path = _write(tmp_path, '[falsify]\nbudget = 8\n[falsify.vary]\n"predefined_time.q" = { box = [0.3, 0.7] }\n')
    with pytest.raises(fm.ConfigError, match=r"^--set " + ALIAS):
        load_falsify(str(path), sets=["controller.m_y=0.3"])


def test_a_set_read_by_one_group_of_a_sweep_is_accepted(tmp_path):
    from fmomr_jax.experiments.sweep import load_sweep

    path = tmp_path / "controllers.toml"
    path.write_text('preset = "nominal"\n[settings]\nt_final = 0.2\n[sweep]\nruns = 4\nseed = 1\n'
                    '[sweep.vary]\n"settings.controller" = { grid = ["ptc", "smc"] }\n')
    load_sweep(str(path), sets=["outer.kp_x=3.0"])  # smc's groups read it, ptc's do not
    with pytest.raises(fm.ConfigError, match=r"^--set noise.seed changes nothing"):
        load_sweep(str(path), sets=["noise.seed=3"])  # no group does (the noise is off)


SHIPPED = sorted([*ROOT.glob("sweeps/*.toml"), *ROOT.glob("tuning/*.toml"), *ROOT.glob("falsify/*.toml"),
                  *ROOT.glob("examples/*/*.toml")])


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(ROOT)) for p in SHIPPED])
def test_every_shipped_job_file_names_only_what_its_loop_reads(path):
    """Every [sweep.vary], [tune] fields and [falsify.vary] path of the shipped files passes the
    check (it runs when the file is loaded)."""
    from fmomr_jax.config import read_toml
    from fmomr_jax.experiments.falsification import load_falsify
    from fmomr_jax.experiments.sweep import load_sweep
    from fmomr_jax.experiments.tune_spec import load_tuning_file

    data = read_toml(path)
    if "sweep" in data:
        load_sweep(str(path))
    if "falsify" in data:
        load_falsify(str(path))
    if "tune" in data:
        cfg, spec, _ = load_tuning_file(str(path))
        for field in spec.fields:
            check_read(cfg.params, cfg.settings, field, "tune.fields: ")
