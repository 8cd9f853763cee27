"""A sweep and a falsifier search of one config share one compiled program (``[sweep] margin``).

A sweep with ``margin = true`` adds each run's robustness margins (fmomr_jax.engine.margin) to its
results; a search given the sweep's :class:`BlockRunner` evaluates its points through that same
program and compiles nothing for its forward blocks. Small: 0.3 s runs, 16 starts, 16 searched.
"""

import copy

import numpy as np
import pytest

from fmomr_jax.experiments.falsification import Evaluator, falsify, load_falsify
from fmomr_jax.experiments.sweep import BlockRunner, load_sweep, precompile, sweep

CONFIG = {
    "preset": "nominal",
    "settings": {"t_final": 0.3},
    "controller": {"T_x": 0.2, "T_y": 0.1, "T_theta": 0.2},
    "limits": {"torque": 3e5},  # where 7 of the 16 starts hold their bound and 9 do not
}
VARY = {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]}}
BLOCK = 8


def sweep_file(**table):
    return {**copy.deepcopy(CONFIG), "sweep": {"runs": 16, "seed": 2, "block": BLOCK, "vary": VARY, **table}}


def search_file():
    return {**copy.deepcopy(CONFIG), "falsify": {"budget": 16, "seed": 1, "block": 16, "cmaes_population": 8,
                                                 "methods": ["random", "cmaes"], "vary": VARY}}


@pytest.fixture(scope="module")
def swept():
    return sweep(load_sweep(sweep_file(margin=True)), progress=False, plots=False, log=lambda line: None)


def column(table, name):
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


def test_a_sweep_with_margin_has_each_runs_margins_and_they_agree_with_its_verdicts(swept):
    table = swept.table
    for name in ("margin", "smooth_margin", "margin_axes.x", "margin_axes.theta", "time_margin.y"):
        assert name in table.column_names, name
    ok = column(table, "status") == 0
    assert ok.all()
    # rho >= 0 exactly when the bound held on the sampled run (engine/margin.py), run by run.
    held = column(table, "within_bound.all")
    assert np.array_equal(column(table, "margin") >= 0, held)
    assert held.any() and not held.all()  # both verdicts occur, so the check can fail
    for axis in ("x", "y", "theta"):
        settled = column(table, f"settling_time.{axis}")
        np.testing.assert_allclose(column(table, f"time_margin.{axis}"),
                                   column(table, f"bound.{axis}") - settled, rtol=0, atol=1e-12)
    # Without margin = true the columns are absent and the rest is the same, bitwise.
    plain = sweep(load_sweep(sweep_file()), progress=False, plots=False, log=lambda line: None).table
    assert "margin" not in plain.column_names
    for name in plain.column_names:
        assert plain.column(name).equals(table.column(name)), name


def test_the_sweeps_margin_is_the_searchs_own_margin_of_the_same_start(swept):
    """The sweep's starts mapped into the search's coordinates (the disk over its radius, the
    heading over its range) give the same margin in the search's own compiled block."""
    table, spec = swept.table, load_falsify(search_file())
    (disk,) = spec.space.entries
    (cx, cy, ch), (h0, h1) = disk.centre, disk.heading
    pose = np.stack([column(table, f"initial.pose.{a}") for a in ("x", "y", "theta")], axis=1)
    z = np.stack([(pose[:, 0] - cx) / disk.radius, (pose[:, 1] - cy) / disk.radius,
                  (pose[:, 2] - ch - h0) / (h1 - h0)], axis=1)
    own = Evaluator(spec).forward(z)
    np.testing.assert_allclose(own["margin"], column(table, "margin"), rtol=0, atol=1e-12)


def test_a_search_through_the_sweeps_program_compiles_nothing_and_finds_the_same(swept):
    spec = load_falsify(search_file())
    shared = falsify(spec, progress=False, plots=False, log=lambda line: None, runner=BlockRunner(BLOCK))
    assert shared.search["compilations"] == 0  # the sweep's program, with margins, reused
    own = falsify(spec, progress=False, plots=False, log=lambda line: None)
    assert shared.report["worst"]["margin"] == pytest.approx(own.report["worst"]["margin"], abs=1e-12)
    np.testing.assert_allclose(shared.report["worst"]["inputs"]["initial.pose"],
                               own.report["worst"]["inputs"]["initial.pose"], rtol=0, atol=1e-12)


def test_the_gradient_cost_is_timed_per_point_of_the_runners_block(monkeypatch):
    """With a runner one forward call is a block of the runner's lanes: the cost of a gradient
    start is measured against the time per point of such a block, not of ``falsify.block``."""
    import time

    spec = load_falsify(search_file())
    evaluator = Evaluator(spec, runner=BlockRunner(32))  # 32 lanes a device; the file's block is 16
    assert evaluator.width == 32 * len(evaluator.runner.devices) != spec.block
    clock = {"t": 0.0}
    seen = []

    def forward(z):  # one second per forward call, whatever its points
        seen.append(len(z))
        clock["t"] += 1.0

    def value_and_grad(z):  # one second per gradient call of the starts
        clock["t"] += 1.0

    monkeypatch.setattr(evaluator, "forward", forward)
    monkeypatch.setattr(evaluator, "value_and_grad", value_and_grad)
    monkeypatch.setattr(time, "perf_counter", lambda: clock["t"])
    cost = evaluator.measure_gradient_cost(repeats=2)
    assert set(seen) == {evaluator.width}
    assert cost == pytest.approx(evaluator.width / spec.starts)


def test_a_sweep_compiled_ahead_in_another_thread_compiles_nothing_and_gives_the_same_table(swept):
    """precompile in a background thread while the sweep starts: the sweep waits for that
    program (or finds it) instead of compiling it again, and its table is the one-thread sweep's."""
    import threading

    spec = load_sweep(sweep_file(margin=True, block=4))  # a block width no other test compiles
    ahead = {}
    thread = threading.Thread(target=lambda: ahead.setdefault("runner", precompile(spec)))
    thread.start()
    result = sweep(spec, progress=False, plots=False, log=lambda line: None)
    thread.join(60)
    assert ahead["runner"].compilations + result.summary["timing"]["compilations"] == 1
    assert precompile(spec).compilations == 0  # in the process's store now
    for name in swept.table.column_names:  # the block width moves last bits (docs/sweeps.md#determinism)
        got, want = column(result.table, name), column(swept.table, name)
        if got.dtype.kind == "f":
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=name)
        else:
            assert np.array_equal(got, want), name
