"""The Python API's shape (issue 29, item 6): fm.sweep, fm.tune and fm.falsify take a job file
(a path or its content as a dict) and one ``executor=``; fm.tune takes an optax transformation
as well as an optimiser's name; fm.load_config takes a file positionally."""

import inspect
from pathlib import Path

import numpy as np
import optax
import pytest

import fmomr_jax as fm
from fmomr_jax.experiments import falsification, sweep, tune_spec, tuning

ROOT = Path(__file__).resolve().parents[1]


def test_load_config_takes_a_file_positionally(tmp_path):
    path = tmp_path / "my.toml"
    path.write_text('preset = "nominal"\n[controller]\nT_y = 0.4\n')
    by_keyword = fm.load_config(config=str(path))
    for source in (str(path), path, {"preset": "nominal", "controller": {"T_y": 0.4}}):
        assert fm.load_config(source).data == by_keyword.data
    assert fm.load_config(str(path), sets=["outer.T_x=0.7"]).data["outer"]["T_x"] == 0.7
    assert fm.load_config("nominal").data["outer"]["T_y"] == 0.5  # a name is still a preset
    with pytest.raises(fm.ConfigError, match=r"two config files"):
        fm.load_config(str(path), str(path))
    with pytest.raises(fm.ConfigError, match=r"missing.toml does not exist"):
        fm.load_config("missing.toml")
    with pytest.raises(fm.ConfigError, match=r"^preset = 'nominl' is unknown"):
        fm.load_config("nominl")


def test_sweep_tune_and_falsify_are_top_level_with_one_executor_argument():
    assert (fm.sweep, fm.tune, fm.falsify) == (sweep.sweep, tuning.tune, falsification.falsify)
    for job in (fm.sweep, fm.tune, fm.falsify):
        parameters = inspect.signature(job).parameters
        assert "executor" in parameters and "map_fn" not in parameters, job.__name__
        assert parameters["executor"].default is None
        assert {"sets", "out", "log"} <= set(parameters), job.__name__


TUNING = {"preset": "nominal", "settings": {"t_final": 0.05},
          "tune": {"fields": ["outer.T_y", "inner.k_d"], "steps": 2, "optimizer": "adam",
                   "learning_rate": 0.1, "clip_norm": 1.0, "train_runs": 2, "held_out_runs": 2,
                   "vary": {"initial.pose": {"disk": 0.5}}}}


@pytest.mark.extended
def test_tune_takes_an_optax_transformation_and_a_file(tmp_path):
    by_name = fm.tune(TUNING, log=None, out=tmp_path / "named")
    # The file's optimiser written out as a transformation descends the same way, bit for bit.
    chain = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(learning_rate=0.1))
    by_transform = fm.tune(TUNING, optimizer=chain, log=None)
    assert by_transform.tuned == by_name.tuned
    np.testing.assert_array_equal([h["loss"] for h in by_transform.history], [h["loss"] for h in by_name.history])
    # Another transformation moves the gains elsewhere; a zero step leaves them at the start.
    frozen = fm.tune(TUNING, optimizer=optax.sgd(learning_rate=0.0), log=None)
    start = fm.load_config(TUNING, extra_sections=("tune",))
    assert frozen.tuned["inner.k_d"] == pytest.approx(float(start.params.inner.k_d), rel=1e-12)
    assert by_name.tuned != frozen.tuned
    assert {"tuned.toml", "report.json", "history.csv"} <= {p.name for p in (tmp_path / "named").iterdir()}


def test_a_bad_optimizer_is_refused_before_anything_compiles():
    with pytest.raises(fm.ConfigError, match=r"^optimizer = 'adamm' is unknown: allowed one of \['adam'"):
        fm.tune(TUNING, optimizer="adamm", log=None)
    with pytest.raises(TypeError, match=r"optax.GradientTransformation"):
        fm.tune(TUNING, optimizer=0.1, log=None)
    cfg, spec, _ = tune_spec.load_tuning_file(TUNING)
    with pytest.raises(TypeError, match=r"needs its TuneSpec"):
        fm.tune(cfg, log=None)
