"""Tuning (issue 4): constraints by reparameterisation, a few optax steps lower the loss, the
CLI writes tuned.toml / history.csv / loss.png / report.json, and tuned.toml loads back."""

import csv
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax import cli
from fmomr_jax.config import ConfigError, schema_for
from fmomr_jax.experiments import tune_outputs, tune_spec, tune_verify, tuning
from fmomr_jax.experiments.reparam import Constraint, Reparam, constraint_for

ROOT = Path(__file__).resolve().parent.parent


def test_constraints_follow_the_schema_dt_and_user_bounds():
    s = fm.Settings()
    assert constraint_for("predefined_time.m_y", s) == Constraint("predefined_time.m_y", 0.0, 0.5)
    assert constraint_for("outer.T_y", s) == Constraint("outer.T_y", s.dt, math.inf)
    assert constraint_for("predefined_time.sigma_x", s).low == 0.0
    assert constraint_for("inner.k_d", s) == Constraint("inner.k_d", 0.0, math.inf)
    assert constraint_for("compensator.gamma_r", s).low == 0.0
    assert constraint_for("outer.T_y", s, (0.1, 0.5)) == Constraint("outer.T_y", 0.1, 0.5)
    assert constraint_for("predefined_time.m_x", s, (-1.0, 0.3)).low == 0.0  # intersected
    with pytest.raises(ConfigError, match="settings.dt"):
        constraint_for("settings.dt", s)
    with pytest.raises(ConfigError, match="low >= high"):
        constraint_for("outer.T_y", s, (0.5, 0.1))


@pytest.mark.parametrize("low, high", [(0.0, 0.5), (1e-3, math.inf), (-math.inf, 2.0), (-math.inf, math.inf)])
def test_reparameterisation_satisfies_its_constraint_and_inverts(low, high):
    c = Constraint("controller.x", low, high)
    u = jnp.linspace(-30.0, 30.0, 121)
    x = np.asarray(c.to_natural(u))
    assert np.all(x >= low) and np.all(x <= high)
    moderate = jnp.linspace(-5.0, 5.0, 21)
    x = np.asarray(c.to_natural(moderate))
    assert np.all(x > low) and np.all(x < high)  # strictly inside away from float saturation
    np.testing.assert_allclose(c.to_unconstrained(x, margin=1e-12), moderate, rtol=1e-9, atol=1e-9)


def test_a_start_on_a_bound_is_moved_inside():
    c = Constraint("outer.T_y", 0.01, 0.5)
    x = float(c.to_natural(jnp.asarray(c.to_unconstrained(0.5))))
    assert 0.01 < x < 0.5 and x == pytest.approx(0.5 - 0.02 * 0.49)
    positive = Constraint("compensator.gamma_r", 0.0, math.inf)
    assert float(positive.to_natural(jnp.asarray(positive.to_unconstrained(0.01)))) == pytest.approx(0.01, rel=1e-14)
    assert float(positive.to_natural(jnp.asarray(positive.to_unconstrained(0.0)))) == pytest.approx(0.02)


def _small_spec(**kw):
    table = {"fields": ["outer.T_y", "predefined_time.sigma_y", "predefined_time.m_y", "inner.k_d"],
             "steps": 4, "learning_rate": 0.1, "train_runs": 3, "held_out_runs": 2,
             "objective": {"iae": 1.0, "late": 1.0, "late_fraction": 0.2},
             "vary": {"initial.pose": {"disk": 0.5}}}
    table.update(kw)
    return tune_spec.parse_spec(table)


@pytest.mark.extended
def test_a_few_steps_lower_the_loss_and_keep_the_constraints():
    # A deliberately slow start (T_y = 0.9 s, sigma_y = 1.5) on a 0.1 s horizon with a 0.18 s
    # target for y: descending shortens the y transient.
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "outer.T_y=0.9", "predefined_time.sigma_y=1.5"])
    spec = _small_spec(held_out_runs=3)  # the same batch size as training: one compilation to verify
    lines = []
    result = tuning.tune(cfg, spec, log=lines.append)
    losses = [row["loss"] for row in result.history]
    assert len(lines) == len(result.history) and "loss" in lines[0] and "T_y=" in lines[0]
    assert min(losses[1:]) < losses[0]
    assert result.report["objective"]["best"] < result.report["objective"]["initial"]
    for path, value in result.tuned.items():
        c = constraint_for(path, cfg.settings)
        assert c.low < value < c.high, (path, value)
    assert 0.0 < result.tuned["predefined_time.m_y"] < 0.5
    assert set(result.report["before"]) == {"train", "held_out"} == set(result.report["after"])
    assert result.report["kept_start"] is False  # no run holds either way: the descent's gains stand


@pytest.mark.extended
def test_the_start_is_kept_when_every_path_holds_fewer_verification_runs(monkeypatch):
    # The loss is not the bound's share: a descent can lower one and the other with it. Here the
    # verification says the start holds every run and any other gains none.
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.05"])
    spec = _small_spec(steps=2, train_runs=2, held_out_runs=2, restarts=2)
    reparam = Reparam([constraint_for(p, cfg.settings, spec.bounds.get(p), schema_for(cfg.data))
                              for p in spec.fields])
    initial = {p: np.asarray(fm.get_field(cfg.params, p), np.float64) for p in spec.fields}
    start = {p: float(v) for p, v in reparam.to_natural(reparam.to_unconstrained(initial)).items()}
    real = tune_verify.verification_metrics

    def rigged(cfg_, values, batch, *args, **kw):
        out = dict(real(cfg_, values, batch, *args, **kw))
        is_start = all(np.allclose(values[p], start[p], rtol=1e-12) for p in start)
        out["within_bound"] = np.full(np.shape(out["within_bound"]), is_start)
        return out

    monkeypatch.setattr(tuning, "verification_metrics", rigged)
    lines = []
    result = tuning.tune(cfg, spec, log=lines.append)
    assert result.report["kept_start"] is True and result.rounds[0]["start_within_bound"] == 1.0
    assert result.tuned == pytest.approx(start)
    assert any("the start is kept" in line for line in lines)
    assert all(not np.allclose(p["tuned"]["outer.T_y"], start["outer.T_y"]) for p in result.report["paths"])


@pytest.mark.extended
def test_per_run_combination_without_clipping_equals_the_exact_gradient():
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.02"])
    spec = _small_spec(fields=["outer.T_y", "predefined_time.m_y"], train_runs=2)
    reparam = Reparam([constraint_for(p, cfg.settings) for p in spec.fields])
    train, _ = tuning.draw_batches(cfg, spec)
    params = tune_verify.batched_params(cfg.params, train)
    u = reparam.to_unconstrained({p: np.asarray(fm.params.get_field(cfg.params, p)) for p in spec.fields})
    settings = tuning.training_settings(cfg.settings, spec)
    exact = tuning.make_value_and_grad(reparam, params, settings, spec.objective)(u)[1]
    combined = tuning.make_value_and_grad(reparam, params, settings, spec.objective, run_clip_norm=1e300)(u)[1]
    assert all(float(jnp.abs(exact[p])) > 0 for p in spec.fields)
    for p in spec.fields:
        np.testing.assert_allclose(combined[p], exact[p], rtol=1e-10)


@pytest.mark.parametrize("aggregate", ["mean", "cvar"])
def test_run_gradients_are_clipped_then_weighted_by_the_aggregate(aggregate):
    from fmomr_jax.experiments import objectives

    objective = objectives.Objective(aggregate=aggregate, cvar_alpha=0.5)
    losses = jnp.array([1.0, 3.0, 2.0, 4.0])
    grads = {"a": jnp.array([[3.0, 4.0], [0.3, 0.4], [6.0, 8.0], [0.0, 1.0]])}  # norms 5, 0.5, 10, 1
    value, g = tuning.combine_run_gradients(losses, grads, objective, run_clip_norm=1.0)
    clipped = np.array([[0.6, 0.8], [0.3, 0.4], [0.6, 0.8], [0.0, 1.0]])
    weights = np.full(4, 0.25) if aggregate == "mean" else np.array([0.0, 0.5, 0.0, 0.5])  # worst 2 runs
    np.testing.assert_allclose(g["a"], weights @ clipped, rtol=1e-12)
    assert float(value) == pytest.approx(2.5 if aggregate == "mean" else 3.5)


TUNING_FILE = """
preset = "nominal"

[settings]
t_final = 0.05

[limits]
torque = 1e4

[tune]
fields = ["outer.T_y", "predefined_time.m_y", "predefined_time.sigma_y"]
steps = 5
train_runs = 2
held_out_runs = 2

[tune.bounds]
"outer.T_y" = [0.05, 0.5]

[tune.objective]
iae = 1.0
late = 1.0
late_fraction = 0.05

[tune.vary]
"initial.pose" = { disk = 0.3 }
"""


@pytest.mark.extended
def test_cli_writes_the_outputs_and_tuned_toml_loads_back(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TUNING_FILE)
    out = tmp_path / "out"
    assert cli.main(["tune", str(path), "--steps", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "step    0  loss" in printed and "|grad|" in printed and "held_out" in printed
    for name in ("tuned.toml", "sweep_tuned.toml", "sweep_initial.toml", "history.csv", "loss.png", "report.json"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert len(rows) == 3 and {"step", "loss", "grad_norm", "outer.T_y", "predefined_time.m_y"} <= set(rows[0])
    report = json.loads((out / "report.json").read_text())
    assert {"before", "after", "fields", "objective"} <= set(report)
    assert report["before"]["held_out"]["runs"] == 2

    tuned = fm.load_config(config=out / "tuned.toml")
    assert tuned.data["limits"]["torque"] == [1e4] * 4  # the file's own overrides are kept
    assert tuned.data["settings"]["band"] == 0.02  # nominal preset
    for p, field in report["fields"].items():
        section, key = p.split(".")
        assert tuned.data[section][key] == pytest.approx(field["tuned"])
    assert 0.05 < tuned.data["outer"]["T_y"] < 0.5
    m = fm.simulate(tuned.params, tuned.settings).metrics
    assert int(m["status"]) == 0
    assert cli.main(["simulate", "--config", str(out / "tuned.toml")]) == 0

    from fmomr_jax.experiments.sweep import load_sweep

    check = load_sweep(out / "sweep_tuned.toml")  # the verification sweep: tuned values, hard limits
    assert check.config.data["outer"]["T_y"] == pytest.approx(report["fields"]["outer.T_y"]["tuned"])
    assert check.config.data["settings"]["saturation"] == "hard" and check.seed == 1
    initial = load_sweep(out / "sweep_initial.toml")
    assert initial.config.data["predefined_time"]["m_y"] == pytest.approx(report["fields"]["predefined_time.m_y"]["initial"])


@pytest.mark.parametrize("change, message", [
    ({"optimizer": "adamm"}, "tune.optimizer = 'adamm' is unknown"),
    ({"fields": []}, "tune.fields"),
    ({"fields": ["settings.dt"], "bounds": {}}, "not a traced field"),
    ({"steps": 0}, "tune.steps = 0 is out of range"),
    ({"objective": {"aggregate": "max"}}, "tune.objective.aggregate"),
    ({"bounds": {"outer.T_x": [0.1, 1.0]}}, "not a tuned field"),
])
def test_bad_tuning_files_fail_with_one_line(tmp_path, capsys, change, message):
    import tomllib

    import tomli_w

    data = tomllib.loads(TUNING_FILE)
    data["tune"].update(change)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data))
    assert cli.main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_a_gain_of_a_part_the_config_does_not_hold_fails_with_one_line(tmp_path, capsys):
    # Without the T1FNN (ptc_no_fnn) nothing reads compensator.gamma_r: tuning it would tune nothing.
    import tomllib

    import tomli_w

    data = tomllib.loads(TUNING_FILE)
    data["settings"]["controller"] = "ptc_no_fnn"
    data["tune"]["fields"] = ["outer.T_y", "compensator.gamma_r"]
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data))
    assert cli.main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "tune.fields: compensator.gamma_r: the compensator component is none" in err, err
    assert len(err.splitlines()) == 1 and not (tmp_path / "o").exists()


@pytest.mark.parametrize("path", sorted((ROOT / "tuning").glob("*.toml")), ids=lambda p: p.name)
def test_the_shipped_tuning_files_load_and_every_tuned_field_is_held(path):
    cfg, spec, _ = tune_spec.load_tuning_file(path)
    for field in spec.fields:
        fm.get_field(cfg.params, field)  # a field of a part the config holds
        constraint_for(field, cfg.settings, spec.bounds.get(field), schema_for(cfg.data))
    assert spec.restarts >= 1 and spec.rounds >= 1 and spec.train_runs >= 1


def _restart_case(**kw):
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "outer.T_y=0.9", "predefined_time.sigma_y=1.5"])
    return cfg, _small_spec(**{"held_out_runs": 3, "steps": 3, **kw})


@pytest.mark.extended
def test_restarts_keep_path_0_as_the_single_path_and_choose_on_the_held_out_runs():
    cfg, one = _restart_case()
    single = tuning.tune(cfg, one, log=None)
    cfg, three = _restart_case(restarts=3, restart_spread=0.5)
    lines = []
    multi = tuning.tune(cfg, three, log=lines.append)
    assert multi.paths[0] == single.history  # N = 1 is path 0, untouched by the others
    assert single.paths == [single.history] and "paths" not in single.report
    assert any(line.startswith("path 2 step    0") for line in lines)
    starts = [p["start"] for p in multi.report["paths"]]
    assert starts[0] == single.initial and starts[1] != starts[0] and starts[2] != starts[1]
    shares = [p["held_out"]["within_bound_all_axes"] for p in multi.report["paths"]]
    iae = [np.mean([a["iae_mean"] for a in p["held_out"]["axes"].values()]) for p in multi.report["paths"]]
    best = min(range(3), key=lambda j: (-shares[j], iae[j], j))
    assert multi.report["chosen_path"] == best
    assert multi.tuned == multi.report["paths"][best]["tuned"]
    assert multi.report["after"]["held_out"] == multi.report["paths"][best]["held_out"]


@pytest.mark.extended
def test_a_path_that_breaks_cannot_corrupt_another(monkeypatch):
    cfg, spec = _restart_case(restarts=3, restart_spread=0.5)
    clean = tuning.tune(cfg, spec, log=None)
    original = tuning.perturbed_start

    def poisoned(u, spec, round_index, path):
        out = original(u, spec, round_index, path)
        return {k: v * np.nan for k, v in out.items()} if path == 1 else out

    monkeypatch.setattr(tuning, "perturbed_start", poisoned)
    broken = tuning.tune(cfg, spec, log=None)
    assert broken.report["paths"][1]["stopped"] == "non-finite loss or gradient"
    assert broken.paths[0] == clean.paths[0] and broken.paths[2] == clean.paths[2]
    assert broken.report["chosen_path"] != 1


@pytest.mark.extended
def test_counterexample_rounds_add_the_violators_and_stop_at_the_target():
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "limits.torque=1e3"])
    spec = _small_spec(steps=1, train_runs=4, held_out_runs=4, rounds=2, round_runs=8, target=1.0)
    result = tuning.tune(cfg, spec, log=None)
    rounds = result.rounds
    assert [r["round"] for r in rounds] == [1, 2]  # the bound never holds under this torque limit
    for k in range(1):  # round k's violators are in round k + 1's training batch
        added = rounds[k]["added"]["initial.pose"]
        assert rounds[k]["violators"] == len(added) > 0
        train_next = rounds[k + 1]["train"]["initial.pose"]
        assert rounds[k + 1]["train_runs"] == rounds[k]["train_runs"] + len(added)
        np.testing.assert_array_equal(train_next[-len(added):], added)
    # Fresh draws never repeat a training or held-out run.
    train, held_out = tuning.draw_batches(cfg, spec)
    seen = np.concatenate([train["initial.pose"], held_out["initial.pose"]])
    fresh = tuning.fresh_runs(cfg, spec, 1)["initial.pose"]
    assert not np.any(np.all(np.isclose(fresh[:, None, :], seen[None, :, :]), axis=2))
    assert result.report["rounds"][0]["fresh_runs"] == 8 and "added" not in result.report["rounds"][0]
    # each round's fresh runs state the Clopper-Pearson bound of their violators
    from fmomr_jax.experiments.confidence import violation_upper_bound

    first = result.report["rounds"][0]
    assert first["fresh_violation_upper"] == violation_upper_bound(first["violators"], 8, 0.95)

    easy = fm.load_config("nominal", sets=["settings.t_final=0.1"])
    stop = tuning.tune(easy, _small_spec(steps=1, train_runs=4, held_out_runs=4, rounds=3, round_runs=8, target=0.25),
                       log=None)
    assert len(stop.rounds) == 1 and stop.rounds[0]["stop"] == "target reached"
    assert stop.rounds[0]["fresh_within_bound"] >= 0.25


@pytest.mark.parametrize("change, message", [
    ({"restarts": 0}, "tune.restarts = 0 is out of range: allowed an integer, 1 <= restarts"),
    ({"target": 1.5}, "tune.target = 1.5 is out of range: allowed 0.0 < target <= 1.0"),
    ({"rounds": 1.5}, "tune.rounds = 1.5 has the wrong type: allowed an integer, 1 <= rounds"),
    ({"select_every": -1}, "tune.select_every = -1 is out of range: allowed an integer, 0 <= select_every"),
])
def test_bad_restart_and_round_keys_fail_with_one_line(change, message):
    with pytest.raises(fm.ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        _small_spec(**change)


def _toy_path(spec, shares, steps_seen):
    """run_path on loss sum (u - 3)^2 from u = 0 (the loss falls at every step), with a check
    that answers the given shares in the order it is called and records the u it was given."""
    reparam = Reparam([Constraint("inner.k_d", -math.inf, math.inf)])

    def value_and_grad(u):
        d = u["inner.k_d"] - 3.0
        return (jnp.sum(d**2), {"status": jnp.zeros(1)}), {"inner.k_d": 2.0 * d}

    def check(u):
        steps_seen.append(float(u["inner.k_d"]))
        return {"within_bound_all_axes": shares[len(steps_seen) - 1]}

    return tuning.run_path(value_and_grad, tuning.make_optimizer(spec), reparam, {"inner.k_d": jnp.asarray(0.0)},
                           spec, lambda line: None, check=check)


def test_a_path_hands_back_its_best_verified_point_not_its_lowest_loss():
    spec = _small_spec(steps=8, patience=100, select_every=2)
    seen: list = []
    path = _toy_path(spec, [0.2, 0.5, 0.9, 0.9, 0.7], seen)
    k_d = [row["inner.k_d"] for row in path.history]
    assert seen == pytest.approx([k_d[s] for s in (0, 2, 4, 6, 8)])  # steps 0, K, 2K, ...
    assert path.lowest_step == 8 and path.selected_step == 6  # the tie at 0.9 goes to the lower loss
    assert float(path.best_u["inner.k_d"]) == k_d[6] and path.best == path.history[6]["loss"]
    assert path.verified == {"within_bound_all_axes": 0.9} and path.lowest == path.history[8]["loss"]
    assert [row.get("verified_within_bound") for row in path.history] == [0.2, None, 0.5, None, 0.9, None, 0.9,
                                                                             None, 0.7]
    # The lowest-loss step is verified too when it is not a multiple of K, and can win.
    seen = []
    path = _toy_path(_small_spec(steps=7, patience=100, select_every=3), [0.2, 0.5, 0.5, 0.6], seen)
    assert len(seen) == 4 and path.selected_step == path.lowest_step == 7
    # select_every = 0 (the default): the lowest-loss point, nothing verified.
    seen = []
    plain = _toy_path(_small_spec(steps=8, patience=100), [], seen)
    assert seen == [] and float(plain.best_u["inner.k_d"]) == k_d[8] and plain.verified is None and plain.selection() == {}


@pytest.mark.extended
def test_tuning_with_select_every_hands_back_the_held_out_best_step(tmp_path, monkeypatch):
    cfg, spec = _restart_case(steps=4)
    plain = tuning.tune(cfg, spec, log=None)
    t_y = [row["outer.T_y"] for row in plain.history]
    assert t_y == sorted(t_y, reverse=True)  # this start's descent shortens T_y at every step
    window = (t_y[3], t_y[1])  # the verification holds every run for steps 2 and 3 only (open window)
    real = tune_verify.verification_metrics

    def rigged(cfg_, values, batch, *args, **kw):
        out = dict(real(cfg_, values, batch, *args, **kw))
        inside = window[0] - 1e-12 < float(values["outer.T_y"]) < window[1] - 1e-12
        out["within_bound"] = np.full(np.shape(out["within_bound"]), inside)
        return out

    monkeypatch.setattr(tuning, "verification_metrics", rigged)
    lines = []
    chosen = tuning.tune(cfg, _restart_case(steps=4, select_every=1)[1], log=lines.append)
    assert chosen.history == [{**row, "verified_within_bound": 1.0 if s in (2, 3) else 0.0}
                              for s, row in enumerate(plain.history)]  # the same path, verified at every step
    assert chosen.report["objective"]["selected_step"] == 3 and chosen.report["objective"]["lowest_step"] == 4
    assert chosen.tuned == {p: plain.history[3][p] for p in spec.fields}
    assert chosen.report["after"]["held_out"]["within_bound_all_axes"] == 1.0
    assert any(line.startswith("kept step 3") for line in lines)
    tune_outputs.write_outputs(chosen, {}, tmp_path)
    rows = list(csv.DictReader((tmp_path / "history.csv").open()))
    assert [r["verified_within_bound"] for r in rows] == ["0.0", "0.0", "1.0", "1.0", "0.0"]
