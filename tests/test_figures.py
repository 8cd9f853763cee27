"""``fmomr figures``: every figure and table for a short horizon, tables equal to the rollouts'
metrics, and each claim's verdict computed from data (flip the data, the verdict flips)."""

import csv
import math

import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.cli import main
from fmomr_jax.engine.metrics import AXES
from fmomr_jax.paper import claims as paper
from fmomr_jax.paper import figures

T_FINAL = 0.5
FILES = [*figures.FIGURES, "table4.md", "table4.csv", "claims.md"]


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    path = tmp_path_factory.mktemp("figures")
    assert main(["figures", "--out", str(path), "--t-final", str(T_FINAL), "--no-sensitivity"]) == 0
    return path


@pytest.mark.extended
def test_every_figure_and_table_is_written(out):
    for name in FILES:
        assert (out / name).stat().st_size > 0, name
    for name in figures.FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not (out / "sensitivity.md").exists()


@pytest.mark.extended
def test_table4_equals_the_metrics_of_a_direct_rollout(out):
    with (out / "table4.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6
    for controller in ("ptc", "fpfnnsmc"):
        cfg = paper.scenario("clean", controller, T_FINAL)
        result = fm.simulate(cfg.params, cfg.settings)
        m, s = result.metrics, result.series
        # the metrics themselves, recomputed from the recorded series with numpy
        np.testing.assert_allclose(paper.settling_time(s["t"], s["error"], cfg.settings.band), m["settling_time"])
        np.testing.assert_allclose(paper.overshoot(np.asarray(s["error"])), m["overshoot"])
        for i, axis in enumerate(AXES):
            (row,) = [r for r in rows if r["axis"] == axis and r["controller"] == paper.LABELS[controller]]
            settle = float(m["settling_time"][i])
            assert (row["settling_time"] == "") if math.isnan(settle) else float(row["settling_time"]) == settle
            assert float(row["overshoot"]) == float(m["overshoot"][i])
            assert (float(row["overshoot_paper"]), float(row["settling_time_paper"])) == paper.TABLE4[controller][axis]


@pytest.mark.extended
def test_claims_file_carries_the_verdicts_judged_from_the_runs(out):
    text = (out / "claims.md").read_text()
    runs = figures.run_reproduction(T_FINAL)  # compiled already by the fixture: cached
    for kind in ("clean", "noisy"):
        for claim in figures.judge(figures.claim_inputs(runs, kind)):
            verdict = "held" if claim.held else "did not hold"
            assert f"- {kind}: **{verdict}**. {claim.evidence}." in text


def test_settling_time_and_overshoot_helpers_by_hand():
    t = np.arange(6) * 0.1
    e = np.array([1.0, 0.5, 0.01, 0.03, 0.01, 0.0])
    assert paper.settling_time(t, e, 0.02) == pytest.approx(0.4)  # last outside: sample 3
    assert paper.settling_time(t, 0.01 * np.ones(6), 0.02) == 0.0
    assert np.isnan(paper.settling_time(t, np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.5], 0.02))
    assert paper.overshoot(np.array([1.0, -0.2, 0.1])) == pytest.approx(-0.2)
    assert paper.overshoot(np.array([-1.0, 0.3, -0.1])) == pytest.approx(0.3)
    assert paper.overshoot(np.array([0.0, 0.1, -0.3])) == pytest.approx(-0.3)
    assert paper.overshoot(np.array([1.0, 0.5, 0.0])) == 0.0


# --- each verdict flips with its data ---------------------------------------------------------


def _flips(make, good, bad):
    assert make(good).held and not make(bad).held


def test_tracking_claims_flip():
    good = {"ptc": 0.1, "fpfnnsmc": 0.2, "smc": 0.3}
    bad = {"ptc": 0.3, "fpfnnsmc": 0.2, "smc": 0.1}
    _flips(paper.claim_tracking, good, bad)
    _flips(paper.claim_smc_worst, good, bad)
    assert not paper.claim_tracking({"ptc": 0.25, "fpfnnsmc": 0.2, "smc": 0.3}).held  # worse than FPFNNSMC


def test_table4_claim_flips_and_counts_never_as_slowest():
    fast = {a: (0.01, 0.1) for a in AXES}
    slow = {a: (-0.05, 0.5) for a in AXES}
    assert paper.claim_table4(fast, slow).held and not paper.claim_table4(slow, fast).held
    never = {a: (0.01, math.nan) for a in AXES}
    assert not paper.claim_table4(never, slow).held and paper.claim_table4(slow, never).checks["settling_x smaller"]
    one_axis = dict(fast, theta=(0.1, 0.1))  # a larger theta overshoot alone breaks it
    assert not paper.claim_table4(one_axis, slow).held


def test_wheel_and_network_claims_flip():
    good = {"ptc": (0.1, 1.0), "fpfnnsmc": (0.2, 2.0), "smc": (0.3, 3.0)}
    bad = {"ptc": (0.3, 3.0), "fpfnnsmc": (0.2, 2.0), "smc": (0.1, 1.0)}
    _flips(paper.claim_wheel1, good, bad)
    assert paper.claim_network_wheel_error(0.1, 0.2, 1.0).held
    assert not paper.claim_network_wheel_error(0.2, 0.1, 1.0).held
    low = {k: [1.0, 1.0, 1.0] for k in ("itae", "iae", "ise")}
    high = {k: [2.0, 2.0, 2.0] for k in ("itae", "iae", "ise")}
    assert paper.claim_network_indices(low, high).held and not paper.claim_network_indices(high, low).held


def test_filter_and_bound_claims_flip():
    small, large = [0.02, 0.02, 0.02], [0.1, 0.1, 0.1]
    assert paper.claim_filter(small, large).held and not paper.claim_filter(large, small).held
    assert paper.claim_filter_tracking(small, large, 1.0).held
    assert not paper.claim_filter_tracking(large, small, 1.0).held
    bound = [1.0, 0.5, 1.0]
    assert paper.claim_predefined_bound([0.1, 0.45, 0.0], bound).held
    assert not paper.claim_predefined_bound([0.1, 0.554, 0.0], bound).held  # the paper's own Table 4 y
    assert not paper.claim_predefined_bound([0.1, math.nan, 0.0], bound).held


@pytest.mark.extended
def test_judge_uses_the_measured_numbers():
    """Swap the proposed controller's and FPFNNSMC's numbers in real inputs: the table4 verdicts swap."""
    runs = figures.run_reproduction(T_FINAL, noisy=False)
    data = figures.claim_inputs(runs, "clean")
    before = {c.key: c for c in figures.judge(data)}
    swapped = dict(data, table4={"ptc": data["table4"]["fpfnnsmc"], "fpfnnsmc": data["table4"]["ptc"]})
    after = {c.key: c for c in figures.judge(swapped)}
    for name in ("settling_y smaller",):  # strict in the run: ptc settles y first
        assert before["table4"].checks[name] != after["table4"].checks[name]


@pytest.mark.extended
def test_sensitivity_rows_match_single_runs():
    rows = figures.sensitivity(T_FINAL, kinds=("clean",))
    used = [r for r in rows if r["variant"].endswith("(used)") and r["scenario"] == "clean"]
    assert {r["controller"] for r in used} == {"T1FNNPTC", "FPFNNSMC"}
    for r in used:
        key = {v: k for k, v in paper.LABELS.items()}[r["controller"]]
        cfg = paper.scenario("clean", key, T_FINAL)  # the fixture's settings: compiled already
        m = fm.simulate(cfg.params, cfg.settings).metrics
        np.testing.assert_allclose([r[f"overshoot_{a}"] for a in AXES], m["overshoot"], rtol=1e-12, atol=1e-15)
        assert r["position_iae"] == pytest.approx(float(m["iae"][0] + m["iae"][1]), rel=1e-12)
    assert not any(r["controller"] == "T1FNNPTC" and "baseline" in r["variant"] for r in rows)


def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["figures", "--out", str(tmp_path), "--t-final", "0"]) == 2
    assert main(["figures", "--out", str(tmp_path), "--set", "limits.twist=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("fmomr figures: error:") for line in err)
    assert "limits.twist" in err[1]


def test_noise_level_differences_do_not_count():
    """A 0.1 % difference is inside MARGIN: neither 'lower' nor 'worse'."""
    assert not paper.claim_network_wheel_error(10.0, 10.01, 1.0).held
    assert paper.claim_tracking({"ptc": 0.2002, "fpfnnsmc": 0.2, "smc": 0.3}).held  # as good, within 1 %
    assert not paper.claim_smc_worst({"ptc": 0.1, "fpfnnsmc": 0.2, "smc": 0.2001}).held
