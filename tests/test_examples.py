"""The examples of examples/ run as their docs say (issue 12 item 4), shortened: a user's
outer law from its own file swept and tuned through its own gain names, the arctangent
predefined-time function in both loops against the paper's h on the same starts, a user's
disturbance whose traced parameters a sweep varies, a user's plant (weak motors), and a user's
predefined-time function (the Sanchez-Torres class) swept and tuned by its own parameter."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import fmomr_jax as fm
from fmomr_jax import cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SHORT = ["--set", "settings.t_final=0.3"]


@pytest.mark.extended
def test_a_user_outer_law_is_swept_and_tuned_from_its_own_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # outside the source tree: the law is found next to the file
    out = tmp_path / "sweep"
    assert cli.main(["sweep", str(EXAMPLES / "user_outer_law/sweep.toml"), "--runs", "8", *SHORT,
                     "--out", str(out), "--no-progress"]) == 0
    table = pq.read_table(out / "results.parquet")
    alpha = table.column("outer.alpha_y").to_numpy()
    assert np.all((alpha >= 0.6) & (alpha <= 1.4)) and len(set(alpha)) == 8
    assert np.all(table.column("bound.y").to_numpy() == 0.5)  # the law's own T_y
    assert "bound held in" in capsys.readouterr().out

    tuned = tmp_path / "tuned"
    assert cli.main(["tune", str(EXAMPLES / "user_outer_law/tune.toml"), "--steps", "2", *SHORT,
                     "--out", str(tuned)]) == 0
    report = json.loads((tuned / "report.json").read_text())
    assert set(report["fields"]) == {"outer.alpha_x", "outer.alpha_y", "outer.alpha_theta", "outer.T_y"}
    assert 0.1 < report["fields"]["outer.T_y"]["tuned"] < 0.5
    monkeypatch.chdir(tuned)  # the written files name the law's directory: they work from anywhere
    cfg = fm.load_config(config=tuned / "tuned.toml")
    assert cfg.params.outer.T_y == report["fields"]["outer.T_y"]["tuned"]
    assert cli.main(["sweep", str(tuned / "sweep_tuned.toml"), "--runs", "4", *SHORT, "--no-progress"]) == 0


@pytest.mark.extended
def test_the_arctangent_function_in_both_loops_against_the_paper_on_the_same_starts(capsys):
    spec = importlib.util.spec_from_file_location("compare", EXAMPLES / "arctan/compare.py")
    compare = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare)
    assert compare.main(["--runs", "6"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("paper h  : bound held in 6 of 6 runs")
    assert out[1].startswith("arctan g : bound held in 6 of 6 runs")
    assert out[2] == "same starts in both: True"


def _swept(example: str, tmp_path, monkeypatch, runs: int = 6):
    """The results table of ``fmomr sweep examples/<example>`` over ``runs`` short runs, run
    from outside the source tree."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "sweep"
    assert cli.main(["sweep", str(EXAMPLES / example), "--runs", str(runs), *SHORT, "--out", str(out),
                     "--no-progress"]) == 0
    return pq.read_table(out / "results.parquet")


@pytest.mark.extended  # about 11 s on 2 cores
def test_a_user_disturbance_with_traced_parameters_is_varied_by_a_sweep(tmp_path, monkeypatch):
    table = _swept("disturbance/sweep.toml", tmp_path, monkeypatch)
    amplitude = table.column("disturbance.amplitude").to_numpy()
    assert amplitude.shape == (6,) and np.all((amplitude >= 10.0) & (amplitude <= 1e5))
    frequency = table.column("disturbance.frequency").to_numpy()
    assert len(set(frequency)) == 6
    # The largest amplitude moves the loop: its error integral differs from the smallest's.
    iae = table.column("iae.x").to_numpy()
    assert np.all(np.isfinite(iae)) and len(set(iae)) == 6


@pytest.mark.extended
def test_a_user_plant_is_the_paper_plant_at_full_efficiency_and_a_sweep_varies_it(tmp_path, monkeypatch):
    table = _swept("plant/sweep.toml", tmp_path, monkeypatch)
    efficiency = table.column("plant.efficiency").to_numpy()
    assert np.all((efficiency >= 0.001) & (efficiency <= 1.0)) and len(set(efficiency)) == 6
    # At eta = 1 the user's plant is the paper's loop, bitwise; at 1 % it is another loop.
    sets = ["settings.t_final=0.3", "settings.uncertainty=paper_alt"]
    ours = fm.load_config(config=EXAMPLES / "plant/sweep.toml", sets=sets, extra_sections=("sweep",))
    paper = fm.load_config("nominal", sets=sets)
    assert type(ours.params.plant).__name__ == "WeakActuators" and ours.params.plant.uncertainty == "paper_alt"
    full = fm.simulate(ours.params, ours.settings).metrics
    for key, value in fm.simulate(paper.params, paper.settings).metrics.items():
        np.testing.assert_array_equal(np.asarray(full[key]), np.asarray(value), err_msg=key)
    before = fm.simulate._cache_size()
    weak = fm.simulate(fm.replace(ours.params, **{"plant.efficiency": np.full(4, 0.01)}), ours.settings).metrics
    assert fm.simulate._cache_size() == before  # a new efficiency is a value: nothing recompiles
    assert float(weak["iae"][1]) > float(full["iae"][1])


@pytest.mark.extended
def test_a_user_predefined_time_function_is_swept_and_tuned_by_its_own_parameter(tmp_path, monkeypatch):
    table = _swept("predefined_time/sweep.toml", tmp_path, monkeypatch)
    p = table.column("predefined_time.p").to_numpy()
    assert np.all((p >= 0.2) & (p <= 0.8)) and len(set(p)) == 6
    assert len(set(table.column("iae.y").to_numpy())) == 6  # p is read: every run differs
    tuned = tmp_path / "tuned"
    assert cli.main(["tune", str(EXAMPLES / "predefined_time/tune.toml"), "--steps", "2", *SHORT,
                     "--out", str(tuned)]) == 0
    report = json.loads((tuned / "report.json").read_text())
    assert "predefined_time.p" in report["fields"]
    assert all(0.1 <= v <= 0.9 for v in np.ravel(report["fields"]["predefined_time.p"]["tuned"]))


@pytest.mark.extended
def test_the_sanchez_torres_class_is_the_papers_h_at_sigma_one_over_root_two():
    """h(r; m, sigma) = 1 - exp(-r^(2m) / (2 sigma^2)) is g(r) = 1 - exp(-r^p) at p = 2m and
    2 sigma^2 = 1: the two loops agree to rounding, and the exact sampled error of g reaches 0
    at the sample ceil(T g(|e0|) / Ts), as the contract says."""
    import math

    import jax.numpy as jnp

    spec = importlib.util.spec_from_file_location("sanchez_torres", EXAMPLES / "predefined_time/sanchez_torres.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    g = module.SanchezTorres(jnp.asarray(0.4))
    r = jnp.linspace(0.0, 5.0, 101)
    np.testing.assert_allclose(np.asarray(g.g(r)), np.asarray(fm.PaperFunction(0.2, math.sqrt(0.5)).g(r)),
                               rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(np.asarray(g.g_inverse(g.g(r[1:]))), np.asarray(r[1:]), rtol=1e-12)
    T, dt, e0 = 0.5, 1e-3, 1.3
    e, k = jnp.asarray(e0), 0
    while float(e) != 0.0:
        e, k = g.exact_step(e, T, dt), k + 1
    assert k == math.ceil(T * float(g.g(jnp.asarray(e0))) / dt)
    sigma = [f"controller.sigma_{a}={math.sqrt(0.5)}" for a in ("x", "y", "theta", "w")]
    paper = fm.load_config("nominal", sets=["settings.t_final=0.3", "initial.pose=[0.3, 0.5, 0.4]", *sigma])
    ours = fm.load_config("nominal", {"components": {"predefined_time": "sanchez_torres:SanchezTorres"},
                                      "predefined_time": {"p": 0.4}},
                          sets=["settings.t_final=0.3", "initial.pose=[0.3, 0.5, 0.4]"],
                          base_dir=EXAMPLES / "predefined_time")
    a = fm.simulate(paper.params, paper.settings.replace(record=True))
    b = fm.simulate(ours.params, ours.settings.replace(record=True))
    assert int(a.metrics["status"]) == 0
    for key in ("error", "torque", "wheel_speed"):
        np.testing.assert_allclose(np.asarray(b.series[key]), np.asarray(a.series[key]), rtol=1e-9, atol=1e-9,
                                   err_msg=key)
