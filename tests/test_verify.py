"""``fmomr verify``: sequential sampling until the violation probability is settled
(fmomr_jax.experiments.verify). It certifies the main job's distribution, refutes sweeps/limits.toml
with a replayable counterexample, resumes to the same outcome and run count, refuses what is not
i.i.d., and its sequential test keeps its error below 1 - C on Bernoulli streams of known p."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax import cli
from fmomr_jax.experiments import confidence as C
from fmomr_jax.experiments import verify as V

ROOT = Path(__file__).parent.parent
MAIN_JOB = str(ROOT / "sweeps" / "settling_bound.toml")
LIMITS = str(ROOT / "sweeps" / "limits.toml")
SHORT = ["--set", "settings.t_final=1.2", "--no-progress"]


@pytest.mark.extended
def test_the_main_jobs_distribution_is_certified_at_a_few_hundred_runs_worth_of_epsilon(tmp_path, capsys):
    """epsilon = 0.05 at 95 %: the fixed-sample test needs 59 clean runs; the sequential one
    certifies at its second look of 64 (its bound at look 1, 0.053, is above epsilon)."""
    code = cli.main(["verify", MAIN_JOB, "--epsilon", "0.05", "--chunk", "64", "--max-runs", "512",
                     "--out", str(tmp_path / "v"), *SHORT])
    lines = capsys.readouterr().out.strip().splitlines()
    assert code == 0, lines
    report = json.loads((tmp_path / "v" / "verify.json").read_text())
    assert (report["outcome"], report["runs"], report["violations"], report["fixed_sample_runs"]) == ("certified", 128,
                                                                                                      0, 59)
    first, second = report["looks"]
    assert first["upper"] > 0.05 > second["upper"]
    np.testing.assert_allclose(second["upper"], C.violation_upper_bound(0, 128, 1 - V.look_alpha(2, 0.95)))
    assert lines[-1].startswith("certified: violation probability below 0.05 at 95 % confidence after 128 runs "
                                "(a fixed-sample test needs 59 clean runs), 0 violations")


@pytest.mark.extended  # 13 s on 2 cores
def test_limits_is_refuted_with_a_counterexample_that_replays(tmp_path, capsys):
    out = tmp_path / "v"
    code = cli.main(["verify", LIMITS, "--epsilon", "0.1", "--chunk", "32", "--max-runs", "256", "--out", str(out),
                     "--set", "settings.t_final=1.5", "--no-progress"])
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert code == 3 and line.startswith("refuted: violation probability above ")
    report = json.loads((out / "verify.json").read_text())
    assert report["outcome"] == "refuted" and report["runs"] == 32 and report["looks"][-1]["lower"] > 0.1
    cfg = fm.load_config(config=str(out / "worst_run.toml"))
    replay = fm.simulate(cfg.params, cfg.settings).metrics
    assert not bool(np.all(np.asarray(replay["within_bound"])))  # the counterexample breaks the bound again
    assert f"counterexample run {report['counterexample']['run_id']}" in line


def test_epsilon_zero_refutes_at_the_first_violation_and_undecided_exits_4(tmp_path):
    spec = V.load_verify(LIMITS, epsilon=0.0, chunk=8, max_runs=64, sets=["settings.t_final=1.5"])
    result = V.verify(spec, progress=False)
    assert result.outcome == "refuted" and result.runs == 8 and result.violations >= 1 and result.exit_status == 3
    # 0.001 cannot be certified from 48 clean runs (a fixed test needs 2,995): undecided
    held = V.verify(V.load_verify(MAIN_JOB, epsilon=1e-3, chunk=16, max_runs=48, sets=["settings.t_final=1.2"]),
                    progress=False)
    assert (held.outcome, held.runs, held.violations, held.exit_status) == ("undecided", 48, 0, 4)
    assert held.line.startswith("undecided after 48 runs (at most 48) (a fixed-sample test needs 2,995 clean runs)")


def test_resume_reuses_the_chunks_and_reaches_the_same_outcome_and_run_count(tmp_path):
    spec = V.load_verify(MAIN_JOB, epsilon=0.02, chunk=16, max_runs=64, sets=["settings.t_final=1.2"])
    out = tmp_path / "v"
    full = V.verify(spec, out=out, progress=False)
    # as if killed after two chunks: the later chunks and the report gone
    for path in sorted((out / "chunks").glob("chunk-*"))[4:]:
        path.unlink()
    (out / "verify.json").unlink()
    again = V.verify(spec, out=out, resume=True, progress=False)
    assert (again.outcome, again.runs, again.violations) == (full.outcome, full.runs, full.violations)
    assert again.report["timing"]["chunks_reused"] == 2 and again.report["looks"] == full.report["looks"]
    with pytest.raises(fm.ConfigError, match="holds a different sweep"):  # another epsilon: not the same test
        V.verify(V.load_verify(MAIN_JOB, epsilon=0.03, chunk=16, max_runs=64, sets=["settings.t_final=1.2"]),
                 out=out, resume=True, progress=False)


@pytest.mark.extended
def test_sigkill_then_resume_gives_the_same_outcome_and_run_count(tmp_path):
    args = [MAIN_JOB, "--epsilon", "0.01", "--chunk", "16", "--max-runs", "96", "--set", "settings.t_final=1.2",
            "--no-progress"]
    reference = V.verify(V.load_verify(MAIN_JOB, epsilon=0.01, chunk=16, max_runs=96,
                                       sets=["settings.t_final=1.2"]), progress=False)
    out = tmp_path / "v"
    proc = subprocess.Popen([sys.executable, "-m", "fmomr_jax.cli", "verify", *args, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "chunks").glob("chunk-*.sha256"))) >= 2:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.002)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL and not (out / "verify.json").exists()
    done = subprocess.run([sys.executable, "-m", "fmomr_jax.cli", "verify", *args, "--out", str(out), "--resume"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == reference.exit_status, done.stderr
    report = json.loads((out / "verify.json").read_text())
    assert (report["outcome"], report["runs"], report["violations"]) == (reference.outcome, reference.runs,
                                                                         reference.violations)
    assert report["timing"]["chunks_reused"] >= 2 and done.stdout.strip().splitlines()[-1] == reference.line


@pytest.mark.parametrize(("source", "sets", "message"), [
    ({"preset": "nominal", "sweep": {"runs": 8, "vary": {"settings.dt": {"choice": [1e-3, 2e-3]},
                                                         "initial.pose": {"disk": 1.0}}}}, [],
     "fmomr verify samples one compiled loop, and settings.dt splits the runs into groups"),
    ({"preset": "nominal", "sweep": {"runs": 8, "vary": {"outer.T_y": {"grid": [0.3, 0.5]},
                                                         "initial.pose": {"disk": 1.0}}}}, [],
     "fmomr verify draws i.i.d. runs from the sweep's distribution, and here outer.T_y is a grid"),
    ({"preset": "nominal", "sweep": {"runs": 8}}, [],
     "fmomr verify draws i.i.d. runs from the sweep's distribution, and here nothing is drawn at random "
     "(every run is the same closed loop)"),
])
def test_what_is_not_iid_is_refused_in_one_line(source, sets, message):
    if isinstance(source, dict):
        source["settings"] = {"t_final": 0.1}
    with pytest.raises(fm.ConfigError, match="^" + message.replace("(", r"\(").replace(")", r"\)")) as err:
        V.load_verify(source, epsilon=0.01, sets=sets)
    assert "\n" not in str(err.value)


def test_bad_options_are_one_line_and_exit_2(capsys):
    assert cli.main(["verify", MAIN_JOB, "--epsilon", "1.5"]) == 2
    assert capsys.readouterr().err.strip() == ("fmomr verify: error: --epsilon = 1.5 is out of range: allowed "
                                                "0 <= epsilon < 1")
    assert cli.main(["verify", MAIN_JOB, "--epsilon", "0.1", "--confidence", "1"]) == 2
    assert "--confidence = 1.0 is out of range: allowed 0 < confidence < 1" in capsys.readouterr().err


def test_a_violation_the_falsifier_finds_overrides_a_certificate(monkeypatch):
    """The joining rule, with the falsifier's answer given: a negative margin makes a
    certificate a refutation and the line says why."""
    from fmomr_jax.experiments import falsification

    spec = V.load_verify(MAIN_JOB, epsilon=0.3, chunk=16, max_runs=32, sets=["settings.t_final=1.2"],
                         falsify_budget=4, falsify_methods="random")

    class Found:
        report = {"worst": {"margin": -0.5, "method": "random", "inputs": {"initial.pose": [0.1, 0.2, 0.3]}}}
        verdict = "bound broken: ..."

    monkeypatch.setattr(falsification, "falsify", lambda *a, **k: Found())
    result = V.verify(spec, progress=False)
    assert result.outcome == "refuted" and result.exit_status == 3
    assert result.line.startswith("refuted by the falsifier (it overrides the statistical certified): statistical: "
                                  "certified: ")
    assert "worst case found: margin -0.5 at initial.pose = [0.1, 0.2, 0.3]" in result.line


@pytest.mark.parametrize(("p", "wrong"), [(0.05, "certified"), (0.05, "refuted")])
def test_the_sequential_error_at_the_boundary_stays_below_one_minus_c(p, wrong):
    """p = epsilon, the hardest case for both errors: certifying (p is not below epsilon) and
    refuting (p is not above) are both wrong, each at most 1 - C = 5 % (here, with 1,500
    streams, within 3 standard errors of that)."""
    shares, _ = V.operating_characteristic(p, 0.05, 0.95, chunk=50, max_runs=2000, streams=1500, seed=1)
    assert shares[wrong] <= 0.05 + 3 * (0.05 * 0.95 / 1500) ** 0.5, shares
