"""fmomr compare: laws x scenarios, each cell a sweep and a falsifier search (docs/compare.md).

The tiny comparison: the paper's law and a law whose T (5 ms) no run can meet, noise-free and
under limits, 16 runs of 0.3 s per cell, 8 random searches. Both laws and both scenarios share
one loop structure (T and the limits are traced), so the module compiles one block (the sweep's,
with margins), which every cell's sweep and search and every run of the comparison reuse.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fmomr_jax.errors import ConfigError
from fmomr_jax.experiments import compare as C
from fmomr_jax.experiments import compare_report as R

REPO = Path(__file__).resolve().parents[1]

TINY = {
    "preset": "nominal",
    "settings": {"t_final": 0.3},
    "outer": {"T_x": 0.1, "T_y": 0.1, "T_theta": 0.1},
    "inner": {"T_w": 0.02},
    "compare": {
        "runs": 16, "chunk": 8, "seed": 3, "falsify_budget": 8, "falsify_methods": ["random"],
        "vary": {"initial.pose": {"disk": 0.2, "heading": [-0.2, 0.2]}},
        "laws": {"paper": {}, "short": {"outer.T_x": 0.005, "outer.T_y": 0.005, "outer.T_theta": 0.005}},
        "scenarios": {"ideal": {}, "limits": {"limits.torque": 1e4, "limits.twist": 5.0}},
    },
}


def tiny(**changes) -> dict:
    data = json.loads(json.dumps(TINY))
    data["compare"].update(changes)
    return data


@pytest.fixture(scope="module")
def tiny_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "out"
    result = C.compare(tiny(), out=out, progress=False, log=lambda line: None)
    return out, result


def test_every_output_and_its_numbers(tiny_out):
    out, result = tiny_out
    for name in ("table.md", "table.csv", "heatmap.png", "compare.json", "settling_vs_e0/paper.png",
                 "settling_vs_e0/short.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    rows = (out / "table.csv").read_text().splitlines()
    assert rows[0].split(",") == list(R.COLUMNS)
    assert [r.split(",")[:2] for r in rows[1:]] == [["paper", "ideal"], ["paper", "limits"], ["short", "ideal"],
                                                    ["short", "limits"]]
    summary = json.loads((out / "compare.json").read_text())
    assert summary["verdict"] == result.verdict
    assert summary["timing"]["cells_computed"] == 4
    assert summary["timing"]["compilations"] <= 1  # one structure: the searches run the sweep's program
    # Each cell's numbers are its sweep's table's, by the definitions of docs/compare.md.
    import pyarrow.parquet as pq

    table = pq.read_table(out / "cells" / "paper" / "limits" / "sweep" / "results.parquet")
    cell = result.cells["paper"]["limits"]
    ok = table.column("status").to_numpy() == 0
    ratio = np.max([np.nan_to_num(table.column(f"settling_time.{a}").to_numpy(zero_copy_only=False), nan=np.inf)
                    / table.column(f"bound.{a}").to_numpy() for a in ("x", "y", "theta")], axis=0)[ok]
    assert cell["runs"] == 16 and cell["ok"] + cell["failed"] == 16
    assert cell["within_bound_share"] == pytest.approx(table.column("within_bound.all").to_numpy()[ok].mean())
    assert cell["settling_over_T_median"] == pytest.approx(np.median(ratio))
    assert cell["settling_over_T_worst"] == np.max(ratio)
    assert cell["peak_torque"] == pytest.approx(table.column("peak_torque").to_numpy()[ok].max())
    assert cell["peak_torque"] <= 1e4 * (1 + 1e-12)  # under the torque limit
    assert cell["chattering"] == pytest.approx(np.median(table.column("torque_variation").to_numpy()[ok]))
    assert cell["mean_torque"] == pytest.approx(np.median(table.column("mean_torque").to_numpy()[ok]))
    assert cell["noise_floor_y"] == pytest.approx(np.median(table.column("floor_rms.y").to_numpy()[ok]))
    # The bound on the violation probability: Clopper-Pearson by scipy's beta quantile, every cell.
    from scipy.stats import beta

    for law, scenario in (("paper", "limits"), ("short", "ideal")):
        c = result.cells[law][scenario]
        held = pq.read_table(out / "cells" / law / scenario / "sweep" / "results.parquet").column("within_bound.all")
        k = 16 - int(np.sum(held.to_numpy()))
        assert c["violations"] == k and c["confidence_level"] == 0.95
        assert c["violation_upper"] == pytest.approx(1.0 if k == 16 else beta.ppf(0.95, k + 1, 16 - k), rel=1e-10)
    search = json.loads((out / "cells" / "paper" / "limits" / "falsify" / "report.json").read_text())
    assert cell["falsify_worst_margin"] == search["worst"]["margin"]
    assert cell["falsify_violation"] == (search["worst"]["margin"] < 0)
    # The same starts in every cell: one seed, one distribution.
    other = pq.read_table(out / "cells" / "short" / "ideal" / "sweep" / "results.parquet")
    for column in ("initial.pose.x", "initial.pose.y", "initial.pose.theta"):
        assert table.column(column).equals(other.column(column))
    md = (out / "table.md").read_text()
    assert "## ideal" in md and "## limits" in md and md.rstrip().splitlines()[-1] == result.verdict
    assert "at 95 % confidence (Clopper-Pearson" in md
    assert "| paper | 1 | 0.17 |" in md  # 16 of 16 held: the bound 1 - 0.05^(1/16)


def test_the_last_line_names_the_law_that_holds(tiny_out):
    """The 5 ms law cannot settle by T from 0.2 m; the paper's law holds noise-free."""
    _, result = tiny_out
    assert result.cells["paper"]["ideal"]["holds"]
    assert not result.cells["short"]["ideal"]["holds"] and not result.cells["short"]["limits"]["holds"]
    assert result.cells["short"]["ideal"]["within_bound_share"] < 1.0
    assert result.verdict == "holds its bound in the most scenarios (1 of 2): paper (paper: ideal)"


def test_deterministic(tiny_out, tmp_path):
    out, _ = tiny_out
    again = C.compare(tiny(), out=tmp_path / "again", progress=False, log=lambda line: None)
    assert (tmp_path / "again" / "table.csv").read_bytes() == (out / "table.csv").read_bytes()
    assert again.summary["timing"]["compilations"] == 0  # the module's programs, reused


def test_resume_after_an_interruption(tiny_out, tmp_path, monkeypatch):
    out, first = tiny_out
    calls = []
    run_cell = C._run_cell

    def interrupted(*args, **kwargs):
        if calls:
            raise KeyboardInterrupt  # a kill between the first cell and the second
        calls.append(args[1:3])
        return run_cell(*args, **kwargs)

    monkeypatch.setattr(C, "_run_cell", interrupted)
    with pytest.raises(KeyboardInterrupt):
        C.compare(tiny(), out=tmp_path / "r", progress=False, log=lambda line: None)
    assert (tmp_path / "r" / "cells" / "paper" / "ideal" / "cell.json").is_file()
    assert not (tmp_path / "r" / "table.csv").exists()
    monkeypatch.setattr(C, "_run_cell", run_cell)
    with pytest.raises(ConfigError, match="already holds a comparison"):
        C.compare(tiny(), out=tmp_path / "r", progress=False)
    with pytest.raises(ConfigError, match=r"holds a different comparison \(differs in runs\)"):
        C.compare(tiny(runs=8), out=tmp_path / "r", resume=True, progress=False)
    resumed = C.compare(tiny(), out=tmp_path / "r", resume=True, progress=False, log=lambda line: None)
    assert resumed.summary["timing"]["cells_reused"] == 1 and resumed.summary["timing"]["cells_computed"] == 3
    assert resumed.cells == first.cells  # the reused cell's numbers too (inf read back as inf)
    assert (tmp_path / "r" / "table.csv").read_bytes() == (out / "table.csv").read_bytes()
    # A cell interrupted inside its sweep: its finished chunks are reused, the table is the same.
    shutil.rmtree(tmp_path / "r" / "cells" / "short" / "limits" / "falsify")
    (tmp_path / "r" / "cells" / "short" / "limits" / "cell.json").unlink()
    (tmp_path / "r" / "cells" / "short" / "limits" / "sweep" / "chunks" / "chunk-000001.parquet").unlink()
    lines: list[str] = []
    C.compare(tiny(), out=tmp_path / "r", resume=True, progress=False, log=lines.append)
    assert "resuming: 1 of 2 chunks already done" in lines
    assert (tmp_path / "r" / "table.csv").read_bytes() == (out / "table.csv").read_bytes()


def test_the_next_cell_compiles_ahead_in_a_thread_and_its_compilations_count_there(tiny_out, tmp_path,
                                                                                  monkeypatch):
    """While a cell runs, the next cell to compute has its program compiled in a background
    thread (sweep.precompile), and what that cost is counted in the cell it was for. The real
    compilation ahead is tests/test_shared_program.py's; here a stand-in counts one."""
    import threading
    from types import SimpleNamespace

    from fmomr_jax.experiments import sweep as S

    out, _ = tiny_out
    calls = []

    def ahead(spec, runner=None):
        calls.append((spec.table["description"], threading.current_thread().name))
        return SimpleNamespace(compile_s=1.5, compilations=1)

    monkeypatch.setattr(S, "precompile", ahead)
    result = C.compare(tiny(), out=tmp_path / "a", progress=False, log=lambda line: None)
    assert [c[0] for c in calls] == ["compare: paper in limits", "compare: short in ideal", "compare: short in limits"]
    assert all(name.startswith("fmomr-compile-ahead") for _, name in calls)
    assert result.summary["timing"]["compilations"] == 3  # the stand-in's; the module's programs are reused
    cell = json.loads((tmp_path / "a" / "cells" / "short" / "ideal" / "cell.json").read_text())
    assert cell["timing"]["compilations"] == 1 and cell["timing"]["compile_s"] == pytest.approx(1.5)
    assert (tmp_path / "a" / "table.csv").read_bytes() == (out / "table.csv").read_bytes()

    def failing(spec, runner=None):
        raise RuntimeError("a compilation that fails ahead")

    monkeypatch.setattr(S, "precompile", failing)  # dropped: the cell's own run compiles (and would raise)
    again = C.compare(tiny(), out=tmp_path / "b", progress=False, log=lambda line: None)
    assert again.summary["timing"]["compilations"] == 0
    assert (tmp_path / "b" / "table.csv").read_bytes() == (out / "table.csv").read_bytes()


USER_LAW = '''
from typing import Any

import jax.numpy as jnp

import fmomr_jax as fm


@fm.component
class Exponential(fm.PredefinedTimeFunction):
    """g(r) = 1 - exp(-r^p): Sanchez-Torres et al.'s class, written by a user."""

    p: Any = fm.param(0.5, low=0.0, high=1.0)

    def g(self, r):
        return -jnp.expm1(-(r**self.p))

    def g_inverse(self, y):
        return (-jnp.log1p(-y)) ** (1.0 / self.p)
'''


def test_a_users_law_by_import_path_joins_the_table(tmp_path):
    (tmp_path / "mylab_laws.py").write_text(USER_LAW)
    data = tiny(laws={"paper": {}, "mine": {"components.predefined_time": "mylab_laws:Exponential",
                                            "predefined_time.p": 0.6}},
                scenarios={"ideal": {}}, falsify_budget=0)  # no search: one compilation for the new law
    import tomli_w

    (tmp_path / "c.toml").write_text(tomli_w.dumps(data))
    result = C.compare(tmp_path / "c.toml", out=tmp_path / "out", progress=False, log=lambda line: None)
    rows = (tmp_path / "out" / "table.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["paper", "mine"]
    mine = result.cells["mine"]["ideal"]
    assert mine["ok"] == 16 and mine["settling_over_T_median"] is not None
    assert mine["falsify_worst_margin"] is None and rows[2].split(",")[R.COLUMNS.index("falsify_violation")] == ""
    assert result.cells["mine"]["ideal"] != result.cells["paper"]["ideal"]


def test_a_bad_law_parameter_is_one_line_before_compiling():
    data = tiny(laws={"k": {"components.predefined_time": "kappa_exp", "predefined_time.rho2": 1.5}})
    with pytest.raises(ConfigError) as err:
        C.load_compare(data)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("compare.laws.k: predefined_time.rho2") and "1.5" in message and "allowed" in message


def test_an_unknown_scenario_key_is_one_line():
    data = tiny(scenarios={"limits": {"limits.torqe": 1e4}})
    with pytest.raises(ConfigError) as err:
        C.load_compare(data)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("compare.scenarios.limits (law paper):") and "limits.torqe" in message
    assert "torque" in message  # did you mean


@pytest.mark.parametrize("changes, match", [
    ({"laws": {}}, "compare.laws is empty"),
    ({"laws": {"a b": {}}}, r"compare.laws.a b: the name is not allowed"),
    ({"scenarios": {"s": {"limits": {"torque": {"x": 1}}}}}, r"compare.scenarios.s.limits.torque is a table"),
    ({"scenarios": {"s": {"torque": 1.0}}}, r"compare.scenarios.s.torque is not a config path"),
    ({"tune": {"scenario": "nowhere"}}, r"compare.tune.scenario = 'nowhere' is not a scenario"),
    ({"falsify_methods": ["annealing"]}, r"compare.falsify_methods"),
    ({"runz": 3}, r"compare.runz is not a known key.*runs"),
    ({"vary": {}}, r"compare.vary is empty, and the falsifier searches its set \(falsify_budget = 8\)"),
])
def test_bad_compare_tables(changes, match):
    with pytest.raises(ConfigError, match=match):
        C.load_compare(tiny(**changes))


def test_nested_tables_are_the_same_as_quoted_keys():
    """``limits.torque = 1e4`` in TOML (a nested table) means the same as ``"limits.torque" = 1e4``."""
    head = 'preset = "nominal"\n[compare]\nfalsify_budget = 0\n[compare.laws.paper]\n[compare.scenarios.s]\n'
    nested = tomllib.loads(head + 'limits.torque = 1e4\nlimits.twist = 5.0\n')
    quoted = tomllib.loads(head + '"limits.torque" = 1e4\n"limits.twist" = 5.0\n')
    assert C.load_compare(nested).scenarios == C.load_compare(quoted).scenarios == {
        "s": {"limits.torque": 1e4, "limits.twist": 5.0}}


def test_cli_exit_codes_and_help(tiny_out, tmp_path, capsys):
    import tomli_w

    from fmomr_jax.cli.main import main

    with pytest.raises(SystemExit) as done:
        main(["compare", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "compare file" in text and "--resume" in text and "--executor" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(tiny(laws={"k": {"components.predefined_time": "kappa_exp",
                                                   "predefined_time.rho2": 1.5}})))
    assert main(["compare", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fmomr compare: error: compare.laws.k: predefined_time.rho2") and "\n" not in err
    assert main(["compare", str(bad), "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err
    good = tmp_path / "good.toml"
    good.write_text(tomli_w.dumps(tiny()))
    assert main(["compare", str(good), "--out", str(tmp_path / "o"), "--no-progress", "--no-plots"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1] == tiny_out[1].verdict
    assert not (tmp_path / "o" / "heatmap.png").exists()
    assert (tmp_path / "o" / "table.csv").read_bytes() == (tiny_out[0] / "table.csv").read_bytes()


def test_the_shipped_file_parses_into_its_cells():
    """compare/laws.toml: its laws and scenarios, each cell's config valid (cheap: no loop traced;
    the full validation is test_the_shipped_file_validates)."""
    from fmomr_jax.config import resolve

    data = tomllib.loads((REPO / "compare" / "laws.toml").read_text())
    table = data["compare"]
    assert list(table["laws"]) == ["paper", "arctan", "kappa_exp", "kappa_rational", "exponential", "fixed_time",
                                   "fixed_time_sup", "prescribed_time", "finite_time"]
    assert list(table["scenarios"]) == ["ideal", "limits", "noise", "coarse", "disturbance", "delay", "latency"]
    spec = C.CompareSpec(base={k: v for k, v in data.items() if k != "compare"},
                         laws={n: C._overrides(n, t, ("tune",)) for n, t in table["laws"].items()},
                         tune_fields={n: tuple(t.get("tune", ())) for n, t in table["laws"].items()},
                         scenarios={n: C._overrides(n, t) for n, t in table["scenarios"].items()},
                         runs=1024, seed=0, chunk=1024, block=64, tuned=False, confidence=0.95, falsify_budget=64,
                         falsify_methods=("random", "cmaes"), vary=table["vary"], tune={}, tune_scenario="ideal")
    for law, scenario in spec.cells():
        cfg = resolve(None, spec.config_data(law, scenario))
        assert cfg["outer"]["T_x"] == 1.0 and cfg["inner"]["T_w"] == 0.2
    assert resolve(None, spec.config_data("kappa_exp", "disturbance"))["components"]["disturbance"] == "wheel_sinusoid"
    assert resolve(None, spec.config_data("finite_time", "delay"))["components"]["actuator"] == "one_sample_delay"
    late = resolve(None, spec.config_data("prescribed_time", "latency"))
    assert late["components"]["sensor"] == "delayed_gaussian" and late["noise"]["latency"] == 5
    assert late["components"]["predefined_time"] == "prescribed_time"


@pytest.mark.extended
def test_the_shipped_file_validates():
    """Every cell's sweep and search, and every law's tuning file: load_compare traces each loop
    structure once for the read check (about 80 s on 2 cores), compiles nothing."""
    spec = C.load_compare(REPO / "compare" / "laws.toml")
    assert len(spec.cells()) == 63
    data = tomllib.loads((REPO / "compare" / "laws.toml").read_text())
    data["compare"]["tuned"] = True
    C.load_compare(data)


@pytest.mark.extended
def test_tuned_mode(tmp_path):
    """Each law with a tune list is tuned (2 steps) in the named scenario, then every scenario runs
    with the tuned values; the values are in compare.json and table.md, and a resume reuses them."""
    data = tiny(tuned=True, laws={"paper": {"tune": ["predefined_time.sigma_x"]}, "short": TINY["compare"]["laws"]["short"]},
                tune={"steps": 2, "train_runs": 4, "held_out_runs": 8, "scenario": "limits"})
    result = C.compare(data, out=tmp_path / "t", progress=False, log=lambda line: None)
    tuned = result.summary["tuned"]
    assert list(tuned) == ["paper"] and set(tuned["paper"]) == {"predefined_time.sigma_x"}
    report = json.loads((tmp_path / "t" / "tuned" / "paper" / "report.json").read_text())
    assert report["fields"]["predefined_time.sigma_x"]["tuned"] == tuned["paper"]["predefined_time.sigma_x"]
    assert "## Tuned values" in result.table and "predefined_time.sigma_x" in result.table
    assert (tmp_path / "t" / "tuned" / "paper.json").is_file()
    sweep_file = json.loads((tmp_path / "t" / "cells" / "paper" / "ideal" / "sweep" / "sweep.json").read_text())
    assert sweep_file["config"]["predefined_time"]["sigma_x"] == tuned["paper"]["predefined_time.sigma_x"]
    (tmp_path / "t" / "table.csv").unlink()
    lines: list[str] = []
    C.compare(data, out=tmp_path / "t", resume=True, progress=False, log=lines.append)
    assert any("tuned values reused" in line for line in lines)


def test_the_wheel_disturbance_of_the_shipped_scenario():
    """d_i(t) = amplitude_i sin(2 pi frequency_i t + phase_i), the wheels a quarter period apart."""
    import jax.numpy as jnp

    from fmomr_jax.model.plant import WheelSinusoid
    from fmomr_jax.registry import registered

    assert registered("disturbance")["wheel_sinusoid"] is WheelSinusoid
    d = WheelSinusoid(amplitude=jnp.full(4, 2e3), frequency=jnp.full(4, 2.0),
                      phase=jnp.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2]))
    t = 0.1
    expected = 2e3 * np.sin(2 * np.pi * 2.0 * t + np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2]))
    np.testing.assert_allclose(np.asarray(d.torque(jnp.zeros(4), t)), expected, rtol=1e-14)


@pytest.mark.extended
def test_dask_executor_gives_the_same_table(tiny_out, tmp_path):
    """--executor dask: each cell's sweep chunks and random-search chunks as Dask tasks; the same
    table as in this process (about 40 s on 2 cores: two worker processes compile their own)."""
    pytest.importorskip("distributed")
    import tomli_w

    from fmomr_jax.cli.main import main

    path = tmp_path / "tiny.toml"
    path.write_text(tomli_w.dumps(tiny()))
    assert main(["compare", str(path), "--out", str(tmp_path / "d"), "--no-progress", "--no-plots",
                 "--executor", "dask", "--workers", "2"]) == 0
    assert (tmp_path / "d" / "table.csv").read_bytes() == (tiny_out[0] / "table.csv").read_bytes()
