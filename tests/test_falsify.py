"""Falsification (issue 13): the robustness margin against NumPy and the hard metrics, the smooth
margin's gradient against finite differences, projection, the methods at equal budget, the
command line, and the shipped search files (slow).

Small on purpose: a 0.3 s horizon with bounds T of 0.1-0.2 s, budgets of a few dozen runs. One
search structure is compiled once for the module (the searches share the process-wide cache)."""

import copy
import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import spy_for_batch

import fmomr_jax as fm
from fmomr_jax import cli
from fmomr_jax.engine import margin as M
from fmomr_jax.errors import ConfigError
from fmomr_jax.experiments.falsification import Evaluator, falsify, load_falsify

ROOT = Path(__file__).resolve().parent.parent

SEARCH = {
    "preset": "nominal",
    "settings": {"t_final": 0.3},
    "controller": {"T_x": 0.2, "T_y": 0.1, "T_theta": 0.2},
    "falsify": {
        "budget": 64, "seed": 0, "block": 16, "starts": 4, "cmaes_population": 16, "gradient_cost": 3.0,
        "methods": ["gradient", "cmaes", "sobol", "random"],
        "vary": {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]},
                 "limits.torque": {"log_uniform": [1e3, 1e6]}},
    },
}


def search(**changes):
    data = copy.deepcopy(SEARCH)
    data["falsify"].update(changes)
    return data


@pytest.fixture(scope="module")
def spec():
    return load_falsify(search())


@pytest.fixture(scope="module")
def evaluator(spec):
    return Evaluator(spec)


@pytest.fixture(scope="module")
def first(spec):
    return falsify(spec, progress=False, log=lambda line: None)


def numpy_margin(error, bound, band, dt):
    """rho_i / b recomputed from a recorded error series ``(N, 3)``: min over the samples
    k with (k + 1) Ts > T_i, and the last sample, of (b - |e_i|)."""
    n = error.shape[0]
    k = np.arange(n)
    out = []
    for i in range(3):
        use = ((k + 1) * dt > bound[i]) | (k == n - 1)
        out.append(np.min(band - np.abs(error[use, i])) / band)
    return np.array(out)


@pytest.mark.extended
def test_exact_margin_matches_numpy_and_the_hard_verdict(spec, evaluator):
    rng = np.random.default_rng(7)
    z = spec.space.from_unit(rng.random((16, spec.space.dim)))
    out = evaluator.forward(z)
    params = jax.vmap(lambda zz: spec.space.apply(spec.config.params, zz))(z)
    settings = spec.config.settings.replace(record=True)
    result = fm.simulate_batch(params, settings)
    error = np.asarray(result.series["error"])
    bound = np.asarray(result.metrics["bound"])
    for j in range(z.shape[0]):
        expected = numpy_margin(error[j], bound[j], settings.band, settings.dt)
        # Two compiled programs (the search block, simulate_batch): equal to rounding.
        np.testing.assert_allclose(out["margin_axes"][j], expected, rtol=0, atol=1e-9)
    within = np.asarray(result.metrics["within_bound"]).all(axis=1)
    assert 0 < within.sum() < within.size  # both verdicts occur in this batch
    np.testing.assert_array_equal(out["margin"] >= 0, within)
    settling = np.asarray(result.metrics["settling_time"])
    expected_time = np.where(np.isnan(settling), -np.inf, bound - settling)
    np.testing.assert_array_equal(out["time_margin"], expected_time)
    # The soft min lies below the min, by at most tau log(3 N).
    tau, n = spec.temperature, settings.n_steps
    assert np.all(out["smooth_margin"] <= out["margin"] + 1e-12)
    assert np.all(out["smooth_margin"] >= out["margin"] - tau * math.log(3 * n) - 1e-12)


@pytest.mark.extended
def test_smooth_margin_gradient_matches_finite_differences(spec, evaluator):
    rng = np.random.default_rng(3)
    z = spec.space.from_unit(rng.random((spec.starts, spec.space.dim))) * 0.8 + 0.1 * spec.space.centre()
    out, grads = evaluator.value_and_grad(z)
    # The values of the same compiled call (the gradient's model: smooth saturation) at z +- h.
    h = 1e-6
    for i in range(spec.space.dim):
        step = np.zeros_like(z)
        step[:, i] = h
        up = evaluator.value_and_grad(z + step)[0]["smooth_margin"]
        down = evaluator.value_and_grad(z - step)[0]["smooth_margin"]
        fd = (up - down) / (2 * h)
        np.testing.assert_allclose(grads[:, i], fd, rtol=2e-4, atol=1e-6 * np.max(np.abs(fd)) + 1e-9,
                                   err_msg=f"coordinate {i}")
    # The exact margin of that model lies above its soft min.
    assert np.all(out["smooth_margin"] <= out["margin"] + 1e-12)


@pytest.mark.extended
def test_projection_keeps_every_candidate_in_the_set(spec, first):
    rng = np.random.default_rng(1)
    z = rng.normal(0.0, 3.0, (500, spec.space.dim))
    p = spec.space.project(z)
    assert spec.space.contains(p).all()
    np.testing.assert_allclose(spec.space.project(p), p)  # a point of the set is its own projection
    inside = spec.space.from_unit(rng.random((200, spec.space.dim)))
    np.testing.assert_allclose(spec.space.project(inside), inside)
    evaluated = np.column_stack([first.evaluations[f"z[{j}]"] for j in range(spec.space.dim)])
    assert spec.space.contains(evaluated).all()
    pose = np.column_stack([first.evaluations[c] for c in ("initial.pose.x", "initial.pose.y")])
    start = np.array(spec.space.entries[0].centre[:2])
    assert np.all(np.hypot(*(pose - start).T) <= 1.0 + 1e-12)
    torque = first.evaluations["limits.torque"]
    assert np.all((torque >= 1e3 * (1 - 1e-12)) & (torque <= 1e6 * (1 + 1e-12)))


@pytest.mark.extended
def test_search_report_budget_and_reproducibility(spec, first):
    report = first.report
    assert set(report) == {"methods", "worst"}
    assert set(report["worst"]) == {"method", "margin", "inputs"}
    for name, m in report["methods"].items():
        assert set(m) == {"best_margin", "budget_to_first_violation", "evaluations", "budget_spent"}
        assert m["budget_spent"] <= spec.budget + 1e-9
        rows = first.evaluations["method"] == name
        assert rows.sum() == m["evaluations"]
        assert np.all(np.diff(first.evaluations["budget"][rows]) > 0)
        # The reported best is the lowest margin evaluated, re-simulated in float64 (same model here).
        assert m["best_margin"] == pytest.approx(first.evaluations["margin"][rows].min(), abs=1e-12)
        first_violation = np.flatnonzero(first.evaluations["margin"][rows] < 0)
        if first_violation.size:
            assert m["budget_to_first_violation"] == first.evaluations["budget"][rows][first_violation[0]]
    for name in ("cmaes", "sobol", "random"):
        assert report["methods"][name]["evaluations"] == spec.budget
    # gradient: a screen of 4 (one per start), whole steps of 4 starts x (gradient 3 + 1 forward
    # run), and the remainder in more draws after the descent: 64 = 4 + 3 x 16 + 12.
    assert report["methods"]["gradient"]["evaluations"] == 4 + 3 * 4 + 12
    rows = first.evaluations["method"] == "gradient"
    steps, budget = first.evaluations["step"][rows], first.evaluations["budget"][rows]
    assert list(steps[4:16]) == [1] * 4 + [2] * 4 + [3] * 4 and np.all(steps[:4] < 0) and np.all(steps[16:] < 0)
    # A step's iterates are simulated before the next gradient is paid for: the first iterate
    # costs the screen, one gradient per start, and its own forward run.
    assert budget[4] == pytest.approx(4 + 4 * 3.0 + 1)
    assert budget[8] == pytest.approx(4 + 4 * 3.0 + 4 + 4 * 3.0 + 1)
    assert report["worst"]["margin"] == min(m["best_margin"] for m in report["methods"].values())
    assert report["worst"]["margin"] < 0  # tight torque limits in the set break the bound
    assert first.verdict.startswith("bound broken: worst margin")
    # Same seed, same report; another seed, another report; neither compiles anything again.
    again = falsify(spec, progress=False, log=lambda line: None)
    assert again.report == report
    assert again.search["compilations"] == 0
    other = falsify(spec, seed=1, progress=False, log=lambda line: None)
    assert other.search["compilations"] == 0
    assert other.report != report


@pytest.mark.extended
def test_a_line_search_tries_each_fraction_and_goes_on_from_the_lowest_margin(spec, evaluator, first):
    import dataclasses

    searched = falsify(dataclasses.replace(spec, line_search=(0.5, 1.0), methods=("gradient",)), progress=False,
                       log=lambda line: None)
    assert searched.search["compilations"] == 0  # the fractions are values of the search, not of the program
    ev = searched.evaluations
    # A step costs 3 (the gradient) + 2 forward runs per start: 64 = 4 (screen) + 3 steps x 4 starts x 5.
    steps = (64 - 4) // (4 * 5)
    assert list(ev["step"][4:4 + 8 * steps]) == sum([[s] * 8 for s in range(1, steps + 1)], [])
    z = np.column_stack([ev[f"z[{j}]"] for j in range(spec.space.dim)])
    np.testing.assert_allclose(z[8:12], first_step_iterates(first, spec), rtol=0, atol=1e-12)  # the full step
    # The rule, replayed with optax: each start goes on from the lower margin of its two tries.
    import jax
    import jax.numpy as jnp
    import optax

    order = np.argsort(ev["margin"][:4], kind="stable")
    params = jnp.asarray(z[:4][order])
    adam = optax.adam(spec.learning_rate)
    state = adam.init(params)
    for step in range(steps):
        grads = evaluator.value_and_grad(np.asarray(params))[1]
        with jax.numpy_dtype_promotion("standard"):  # as the method does (optax mixes int counts in)
            updates, state = adam.update(jnp.asarray(grads), state, params)
        tries = [spec.space.project(np.asarray(params) + f * np.asarray(updates)) for f in (0.5, 1.0)]
        rows = 4 + 8 * step
        np.testing.assert_allclose(z[rows:rows + 4], tries[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(z[rows + 4:rows + 8], tries[1], rtol=0, atol=1e-9)
        lower = ev["margin"][rows:rows + 4] < ev["margin"][rows + 4:rows + 8]
        params = jnp.asarray(np.where(lower[:, None], tries[0], tries[1]))


def first_step_iterates(result, spec):
    """The plain method's first iterates (``first`` ran with the default ``line_search = [1.0]``)."""
    ev = result.evaluations
    rows = np.flatnonzero(ev["method"] == "gradient")
    z = np.column_stack([ev[f"z[{j}]"][rows] for j in range(spec.space.dim)])
    return z[4:8]


@pytest.mark.extended
def test_a_diverging_candidate_is_flagged_ranked_worst_and_leaves_its_batch_alone():
    data = search(methods=["random"], budget=16)
    # Under a 1e3 N m limit the first step barely moves the robot: starts beyond 0.6 m (a
    # component of the world-frame error) are flagged diverged at the first step.
    data["settings"]["divergence_position"] = 0.6
    data["limits"] = {"torque": 1e3}
    data["falsify"]["vary"] = {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]}}
    spec = load_falsify(data)
    evaluator = Evaluator(spec)
    z = spec.space.from_unit(np.random.default_rng(5).random((16, spec.space.dim)))
    out = evaluator.forward(z)
    failed = out["status"] != 0
    assert 0 < failed.sum() < failed.size
    assert np.all(out["margin"][failed] == M.failed_margin(spec.config.settings))
    assert np.all(out["margin"][~failed] > M.failed_margin(spec.config.settings))
    assert np.all(np.isneginf(out["time_margin"][failed]))
    assert np.all(np.isfinite(out["margin"]))
    # Each healthy lane has the value it has in a block of healthy lanes only.
    healthy = z[~failed]
    alone = evaluator.forward(np.resize(healthy, (16, spec.space.dim)))
    np.testing.assert_allclose(alone["margin"][: healthy.shape[0]], out["margin"][~failed], rtol=1e-12)
    result = falsify(spec, progress=False, log=lambda line: None)
    assert result.report["worst"]["margin"] == M.failed_margin(spec.config.settings)


def test_bad_search_tables_fail_in_one_line_before_compiling():
    cases = [
        ({"budget": 0}, "falsify.budget = 0 is out of range"),
        ({"methods": ["gradient", "anneal"]}, "falsify.methods: 'anneal' is unknown"),
        ({"vary": {"predefined_time.m_x": {"uniform": [0.1, 0.7]}}}, "falsify.vary.predefined_time.m_x: uniform bound"),
        ({"vary": {"outer.T_y": {"normal": [0.3, 0.1], "within": [0.1, 0.5]}}},
         "normal is not a bounded set"),
        ({"vary": {"limits.torque": {"box": [[1.0, 2.0], [3.0, 4.0]]}}}, "falsify.vary.limits.torque: box low"),
        ({"vary": {"robot.wheels": {"box": [0.0, 1.0]}}}, "falsify.vary.robot.wheels"),
        ({"vary": {"outer.T_y": {"uniform": [1e-4, 0.4]}}}, "settings.dt = 0.001 is out of range"),
        ({"budgte": 3}, "did you mean 'budget'"),
        ({"line_search": [0.5, -1.0]}, "falsify.line_search = [0.5, -1.0] is out of range"),
        ({"line_search": []}, "falsify.line_search = [] is out of range"),
    ]
    for change, expected in cases:
        data = copy.deepcopy(SEARCH)
        if "vary" in change:
            data["falsify"]["vary"] = change["vary"]
        else:
            data["falsify"].update(change)
        with pytest.raises(ConfigError) as err:
            load_falsify(data)
        assert expected in str(err.value), (change, str(err.value))
        assert "\n" not in str(err.value)


def test_a_gain_of_a_part_the_config_does_not_hold_fails_with_one_line():
    data = search()
    data["settings"]["controller"] = "ptc_no_fnn"  # no T1FNN: nothing reads compensator.gamma_r
    data["falsify"]["vary"]["compensator.gamma_r"] = {"uniform": [1e-3, 1e-2]}
    with pytest.raises(ConfigError) as err:
        load_falsify(data)
    assert str(err.value).startswith("falsify.vary.compensator.gamma_r: the compensator component is none")
    assert "\n" not in str(err.value)


def test_a_box_on_a_number_searches_that_number():
    data = search()
    data["falsify"]["vary"] = {"inner.k_d": {"box": [0.5, 2.0]}}
    spec = load_falsify(data)
    assert spec.space.dim == 1
    z = np.array([[0.0], [0.5], [1.0]])
    np.testing.assert_allclose(spec.space.columns(z)["inner.k_d"], [0.5, 1.25, 2.0])
    params = spec.space.apply(spec.config.params, np.array([0.5]))
    assert np.shape(fm.get_field(params, "inner.k_d")) == ()
    assert float(fm.get_field(params, "inner.k_d")) == 1.25
    assert spec.space.inputs(np.array([0.5])) == {"inner.k_d": 1.25}


@pytest.mark.extended
def test_a_noisy_search_tells_the_sensor_its_seed_is_shared_and_each_point_is_its_own_run(monkeypatch):
    told = spy_for_batch(monkeypatch)
    data = search(block=4)
    data["preset"] = "paper"  # noise on, one seed for every point
    spec = load_falsify(data)
    z = np.random.default_rng(4).uniform(0.0, 1.0, (4, spec.space.dim))
    out = Evaluator(spec).forward(z)
    assert told and all(varying == frozenset() for varying in told)  # only the pose and limits vary
    settings = spec.config.settings.replace(record=False)
    for i in range(4):  # each point run alone, without the hint
        metrics, margins = M.run_margin(spec.space.apply(spec.config.params, z[i]), settings, spec.temperature)
        np.testing.assert_allclose(out["margin_axes"][i], np.asarray(margins["margin_axes"]), rtol=1e-11, atol=1e-13)
        np.testing.assert_array_equal(out["settling_time"][i], np.asarray(metrics["settling_time"]))


def write_search(path, data):
    import tomli_w

    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.extended
def test_command_line_writes_the_outputs_and_worst_toml_reproduces(tmp_path, capsys, first):
    source = write_search(tmp_path / "search.toml", search())
    out = tmp_path / "out"
    code = cli.main(["falsify", str(source), "--budget", "32", "--methods", "random,lhs,gradient", "--out", str(out),
                     "--no-progress"])
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith(("bound broken: worst margin", "no violation found"))
    for name in ("evaluations.parquet", "report.json", "search.json", "worst.toml", "budget.png",
                 "worst_trajectory.png", "worst_errors.png"):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    assert list(report["methods"]) == ["random", "lhs", "gradient"]
    search_record = json.loads((out / "search.json").read_text())
    candidate = search_record["candidates"][report["worst"]["method"]]
    # fmomr simulate --config worst.toml: the same run, the same settling times and verdict.
    cfg = fm.load_config(config=out / "worst.toml")
    metrics = fm.simulate(cfg.params, cfg.settings).metrics
    settling = np.asarray(metrics["settling_time"])
    np.testing.assert_allclose(settling, [candidate["settling_time"][a] if candidate["settling_time"][a] is not None
                                          else np.nan for a in fm.AXES], rtol=0, atol=1e-12)
    assert bool(np.all(np.asarray(metrics["within_bound"]))) == (report["worst"]["margin"] >= 0)
    # --resume reuses the finished methods: same report.
    code = cli.main(["falsify", str(source), "--budget", "32", "--methods", "random,lhs,gradient", "--out", str(out),
                     "--no-progress", "--resume"])
    assert code == 0
    assert json.loads((out / "report.json").read_text()) == report
    resumed = capsys.readouterr().err
    assert all(f"{m}: resumed from {out}" in resumed for m in ("random", "lhs", "gradient"))
    # A bad table exits 2 with one line.
    bad = search()
    bad["falsify"]["screen"] = 1.5
    code = cli.main(["falsify", str(write_search(tmp_path / "bad.toml", bad))])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "falsify.screen = 1.5 is out of range" in err


@pytest.mark.slow
@pytest.mark.parametrize("name", ["holds", "torque_limit", "disturbance"])
def test_shipped_search_files(name):
    """(a) no method reports a violation, the margin agrees with the analytic band entry; (b) a
    rare violation (under 1 in 100 random draws) is found at a fixed seed within the budget;
    (c) the 16-parameter disturbance breaks the bound."""
    result = falsify(ROOT / "falsify" / f"{name}.toml", progress=False, log=lambda line: None)
    methods = result.report["methods"]
    if name == "holds":
        assert all(m["budget_to_first_violation"] is None and m["best_margin"] > 0 for m in methods.values())
        for c in result.search["candidates"].values():
            assert min(c["time_margin"].values()) > 0
        # Every point evaluated enters the band on each axis soon after the later of its own
        # analytic t_b of (29)-(31) and the heading's (the body frame turns with the heading
        # until the heading has settled): measured within 22 ms, allowed 30 ms.
        e = result.evaluations
        settling = np.column_stack([e[f"settling_time.{a}"] for a in fm.AXES])
        predicted = np.column_stack([e[f"predicted.{a}"] for a in fm.AXES])
        assert np.all(settling <= np.maximum(predicted, predicted[:, 2:3]) + 0.03)
    elif name == "torque_limit":
        random_rows = result.evaluations["method"] == "random"
        assert (result.evaluations["margin"][random_rows] < 0).mean() < 0.01
        assert result.report["worst"]["margin"] < 0
        # Found within a small budget at seed 0 (measured: CMA-ES after 69 simulations).
        firsts = [m["budget_to_first_violation"] for m in methods.values() if m["budget_to_first_violation"]]
        assert min(firsts) <= 250
    else:
        assert result.search["dimension"] == 16
        assert result.report["worst"]["margin"] < 0
