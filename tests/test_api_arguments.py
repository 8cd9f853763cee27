"""No argument that does nothing (issue 43, item 3): every argument of the Python API's entry
points acts or is refused with one line naming it, its value and why.

``fm.sweep(SweepSpec, runs=, seed=, chunk=)`` acts as with a file; ``sets`` with a spec
object, ``resume`` without ``out``, ``devices`` under a remote executor, and the other cases
found in fm.falsify, fm.tune, fm.compare, verify, the explorer and the batch functions are
refused before anything compiles. Tiny horizons (0.2 s), one block width: the sweeps and the
verification share one compiled program.
"""

import copy
import re

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tiny_sweep

import fmomr_jax as fm
from fmomr_jax.experiments import compare as C
from fmomr_jax.experiments.falsification import falsify, load_falsify
from fmomr_jax.experiments.sweep import load_sweep, sweep
from fmomr_jax.experiments.tune_spec import load_tuning_file
from fmomr_jax.experiments.verify import load_verify, verify

QUIET = dict(progress=False, plots=False, log=lambda line: None)


def small(**changes) -> dict:
    """The tiny sweep with one block width for every sweep of this file."""
    return tiny_sweep(**{"runs": 6, "chunk": 3, "block": 4, "seed": 3, **changes})


class Remote:
    """Stands in for a Dask executor: only its name is read before the refusals."""

    name = "dask"

    def map_unordered(self, fn, items, label="fmomr"):  # pragma: no cover - never reached
        raise AssertionError("the refusal comes before any task")


# ---------------------------------------------------------------------------------------------
# fm.sweep given a SweepSpec: runs, seed and chunk act, as they do on a file
# ---------------------------------------------------------------------------------------------


def test_sweep_of_a_spec_applies_runs_seed_and_chunk_as_with_a_file(tmp_path):
    spec = load_sweep(small())
    by_spec = sweep(spec, runs=5, seed=11, chunk=2, out=tmp_path / "spec", **QUIET)
    by_file = sweep(small(), runs=5, seed=11, chunk=2, out=tmp_path / "file", **QUIET)
    own = sweep(spec, **QUIET)
    table = by_spec.table
    # The run count and the draws are the overrides', exactly as the file's overrides give them.
    assert table.num_rows == by_spec.summary["runs"] == 5
    assert table.column("run_id").to_pylist() == list(range(5))
    for name in ("initial.pose.x", "limits.torque", "noise_seed", "settling_time.y"):
        np.testing.assert_array_equal(table.column(name).to_numpy(), by_file.table.column(name).to_numpy())
    # ... and not the spec's own (seed 3, 6 runs).
    assert own.table.num_rows == 6
    assert not np.array_equal(table.column("initial.pose.x").to_numpy(),
                              own.table.column("initial.pose.x").to_numpy()[:5])
    # chunk: five runs in chunks of two are three chunk files; the record names the sizes run.
    assert len(list((tmp_path / "spec" / "chunks").glob("chunk-*.parquet"))) == 3
    assert {k: by_spec.summary["reproduce"]["sweep"][k] for k in ("runs", "seed", "chunk")} == {
        "runs": 5, "seed": 11, "chunk": 2}
    assert by_spec.summary["reproduce"]["seed"] == 11


@pytest.mark.parametrize("kwargs, message", [
    (dict(runs=0), "sweep.runs = 0 is out of range: allowed an integer, 1 <= runs"),
    (dict(chunk=0), "sweep.chunk = 0 is out of range"),
    (dict(seed=-1), "sweep.seed = -1 is out of range"),
    (dict(sets=["settings.t_final=0.3"]), "sets = ['settings.t_final=0.3'] with a SweepSpec: its config is "
                                          "resolved already, so they would change nothing: allowed "
                                          "load_sweep(FILE, sets=...)"),
    (dict(resume=True), "resume = True needs out: allowed the directory of the interrupted sweep"),
    (dict(process_index=1), "process_index = 1 is out of range: allowed 0 <= index < process_count = 1"),
    (dict(process_index=2, process_count=2), "process_index = 2 is out of range"),
    (dict(process_count=0), "process_count = 0 is out of range: allowed an integer >= 1"),
])
def test_sweep_refuses_an_argument_that_would_change_nothing(kwargs, message):
    with pytest.raises(fm.ConfigError) as err:
        sweep(load_sweep(small()), **QUIET, **kwargs)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_sweep_refuses_devices_under_a_remote_executor(tmp_path):
    import jax

    devices = jax.local_devices()[:1]
    with pytest.raises(fm.ConfigError, match=r"^devices = \[.*\] with the dask executor: its workers shard their "
                                             r"chunks over their own devices"):
        sweep(load_sweep(small()), out=tmp_path, devices=devices, executor=Remote(), **QUIET)
    assert not any(tmp_path.iterdir())  # refused before anything is written


# ---------------------------------------------------------------------------------------------
# fm.falsify, verify, fm.compare: the same arguments on a spec, the same refusals
# ---------------------------------------------------------------------------------------------


SEARCH = {"preset": "nominal", "settings": {"t_final": 0.2},
          "falsify": {"budget": 8, "methods": ["random"], "block": 4,
                      "vary": {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]}}}}


@pytest.mark.parametrize("kwargs, message", [
    (dict(budget=0), "falsify.budget = 0 is out of range"),  # was taken as "no override"
    (dict(seed=-2), "falsify.seed = -2 is out of range"),
    (dict(sets=["settings.t_final=0.3"]), "sets = ['settings.t_final=0.3'] with a FalsifySpec: its config is "
                                          "resolved already"),
    (dict(resume=True), "resume = True needs out: allowed the directory of the interrupted search"),
])
def test_falsify_of_a_spec_checks_its_overrides_and_refuses_what_would_change_nothing(kwargs, message):
    with pytest.raises(fm.ConfigError) as err:
        falsify(load_falsify(copy.deepcopy(SEARCH)), progress=False, log=lambda line: None, **kwargs)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_falsify_of_a_spec_records_its_overrides_as_a_file_does():
    from fmomr_jax.experiments.falsification import with_options

    spec = with_options(load_falsify(copy.deepcopy(SEARCH)), budget=16, seed=4)
    by_file = load_falsify(copy.deepcopy(SEARCH), budget=16, seed=4)
    assert (spec.budget, spec.seed) == (16, 4)
    assert spec.identity() == by_file.identity()  # a resumed search sees the same search either way


def test_verify_of_a_spec_applies_epsilon_confidence_and_max_runs():
    spec = load_verify(small(runs=12), epsilon=0.01, max_runs=12)
    result = verify(spec, epsilon=0.9, confidence=0.8, max_runs=4, progress=False)
    assert (result.report["epsilon"], result.report["confidence"], result.report["max_runs"]) == (0.9, 0.8, 4)
    assert result.runs <= 4


@pytest.mark.parametrize("kwargs, message", [
    (dict(sets=["settings.t_final=0.3"]), "sets = ['settings.t_final=0.3'] with a VerifySpec: its config is "
                                          "resolved already"),
    (dict(epsilon=1.5), "--epsilon = 1.5 is out of range: allowed 0 <= epsilon < 1"),
    (dict(confidence=1.0), "--confidence = 1.0 is out of range"),
    (dict(max_runs=0), "--max-runs = 0 is out of range"),
    (dict(resume=True), "resume = True needs out: allowed the directory of the interrupted verification"),
])
def test_verify_refuses_an_argument_that_would_change_nothing(kwargs, message):
    with pytest.raises(fm.ConfigError) as err:
        verify(load_verify(small(), epsilon=0.01), progress=False, **kwargs)
    assert str(err.value).startswith(message)


def test_verify_refuses_a_resume_without_out_and_methods_without_a_search():
    with pytest.raises(fm.ConfigError, match=r"^resume = True needs out"):
        verify(small(), epsilon=0.01, resume=True, progress=False)
    with pytest.raises(fm.ConfigError, match=r"^--falsify-methods = 'random' without --falsify BUDGET: no search "
                                             r"runs, so they would change nothing"):
        load_verify(small(), epsilon=0.01, falsify_methods="random")


COMPARE = {"preset": "nominal", "settings": {"t_final": 0.2},
           "compare": {"runs": 6, "chunk": 3, "block": 4, "seed": 3, "falsify_budget": 0,
                       "vary": {"initial.pose": {"disk": 0.5, "heading": [-0.2, 0.2]}},
                       "laws": {"paper": {}}, "scenarios": {"ideal": {}}}}


@pytest.mark.parametrize("kwargs, message", [
    (dict(runs=0), "compare.runs = 0 is out of range"),  # was ignored with a spec
    (dict(chunk=0), "compare.chunk = 0 is out of range"),
    (dict(sets=["settings.t_final=0.3"]), "sets = ['settings.t_final=0.3'] with a CompareSpec"),
])
def test_compare_of_a_spec_checks_its_overrides_and_refuses_sets(kwargs, message):
    with pytest.raises(fm.ConfigError) as err:
        fm.compare(C.load_compare(copy.deepcopy(COMPARE)), progress=False, log=lambda line: None, **kwargs)
    assert str(err.value).startswith(message)


def test_compare_of_a_spec_applies_runs_seed_and_chunk():
    spec = C.with_sizes(C.load_compare(copy.deepcopy(COMPARE)), runs=4, seed=9, chunk=2)
    by_file = C.load_compare(copy.deepcopy(COMPARE), runs=4, seed=9, chunk=2)
    assert (spec.runs, spec.seed, spec.chunk) == (4, 9, 2)
    assert spec.identity() == by_file.identity() and spec.sweep_file("paper", "ideal") == by_file.sweep_file(
        "paper", "ideal")
    result = fm.compare(C.load_compare(copy.deepcopy(COMPARE)), runs=4, progress=False, log=lambda line: None)
    assert result.cells["paper"]["ideal"]["runs"] == 4


# ---------------------------------------------------------------------------------------------
# fm.tune
# ---------------------------------------------------------------------------------------------


TUNING = {"preset": "nominal", "settings": {"t_final": 0.05},
          "tune": {"fields": ["inner.k_d"], "steps": 1, "optimizer": "adam", "learning_rate": 0.1,
                   "clip_norm": 1.0, "train_runs": 2, "held_out_runs": 2,
                   "vary": {"initial.pose": {"disk": 0.5}}}}


def test_tune_refuses_sets_with_a_config_and_a_verify_chunk_without_a_remote_executor():
    cfg, spec, _ = load_tuning_file(copy.deepcopy(TUNING))
    with pytest.raises(fm.ConfigError, match=re.escape("sets = ['outer.T_y=0.4'] with a loaded Config: its values "
                                                       "are resolved already")):
        fm.tune(cfg, spec, sets=["outer.T_y=0.4"], log=None)
    with pytest.raises(fm.ConfigError, match=r"^verify_chunk_runs \(--verify-chunk\) = 64 without a remote "
                                             r"executor: the verifications run in this process as one batch"):
        fm.tune(copy.deepcopy(TUNING), verify_chunk_runs=64, log=None)
    with pytest.raises(fm.ConfigError, match=r"^verify_chunk_runs \(--verify-chunk\) = 0 is out of range"):
        fm.tune(copy.deepcopy(TUNING), verify_chunk_runs=0, log=None, executor=Remote())


@pytest.mark.extended
def test_tune_draws_the_held_out_runs_when_only_the_training_batch_is_given():
    train = {"initial.pose": np.array([[0.3, 0.1, 0.0], [-0.2, 0.4, 0.1]])}
    result = fm.tune(copy.deepcopy(TUNING), train=train, log=None)
    assert result.report["before"]["train"]["runs"] == 2
    assert result.report["before"]["held_out"]["runs"] == 2  # spec.held_out_runs, drawn from [tune.vary]


# ---------------------------------------------------------------------------------------------
# The explorer, fm.simulate_batch, fm.simulate_initial_conditions
# ---------------------------------------------------------------------------------------------


def test_the_explorer_takes_the_horizon_from_the_sets_and_refuses_two_of_them():
    pytest.importorskip("ipywidgets")
    from fmomr_jax.experiments.explore import Explorer

    with pytest.raises(fm.ConfigError, match=r"^horizon = 0.5 and settings.t_final = 0.3 \(in config or sets\) "
                                             r"disagree"):
        Explorer("nominal", sets=["settings.t_final=0.3"], horizon=0.5, batch=2, debounce_s=0)
    ex = Explorer("nominal", sets=["settings.t_final=0.2"], batch=2, debounce_s=0)
    assert ex.base.settings.t_final == 0.2  # was replaced by the default horizon, 2 s
    assert ex.static["t_final"].value == 0.2


def test_the_batch_functions_refuse_shapes_that_would_not_batch(nominal):
    p, s = nominal.params, nominal.settings
    with pytest.raises(fm.ConfigError, match=re.escape("poses has shape (3,): allowed (N, 3), one start pose")):
        fm.simulate_initial_conditions(p, s, jnp.zeros(3))
    with pytest.raises(fm.ConfigError, match=re.escape("poses has shape (2, 4): allowed (N, 3)")):
        fm.simulate_initial_conditions(p, s, jnp.zeros((2, 4)))
    with pytest.raises(fm.ConfigError, match=re.escape("wheel_speeds has shape (3, 4) for 2 poses: allowed (2, 4)")):
        fm.simulate_initial_conditions(p, s, jnp.zeros((2, 3)), jnp.zeros((3, 4)))
    with pytest.raises(fm.ConfigError, match=r"^simulate_batch: no field of params has a batch axis"):
        fm.simulate_batch(p, s)
