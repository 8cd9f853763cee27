"""Sweeps on a Dask cluster (issue 14): one local cluster of 2 worker processes for the module.

The must-holds: the same table bitwise as the local executor; a worker SIGKILLed mid-sweep costs
only its lost chunks; a client SIGKILLed mid-sweep is finished by ``--resume`` with the local
executor; an unreachable scheduler is one line and exit 1 within the connect timeout, with
nothing written. Tiny sweeps (0.2-0.4 s horizons) keep the module near 40 s on 2 cores.
"""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import tomli_w
from helpers import assert_tables_identical, tiny_sweep

from fmomr_jax import cli
from fmomr_jax.experiments.sweep import sweep
from fmomr_jax.experiments.sweep_store import OutputError, SweepStore

pytest.importorskip("distributed")

from fmomr_jax.experiments.executor import DaskExecutor  # noqa: E402


def spec_dict(**changes):
    """The shared tiny sweep in chunks of 6 (4 chunks: 2 per worker)."""
    return tiny_sweep(**{"chunk": 6, **changes})


def long_spec():
    """8 chunks that each take long enough (0.4 s horizon) for a kill to land inside one."""
    data = spec_dict(runs=48)
    data["settings"]["t_final"] = 0.4
    return data


@pytest.fixture(scope="module")
def executor():
    ex = DaskExecutor.start(workers=2, dashboard_address=None)
    ex.client.wait_for_workers(2, timeout=120)
    yield ex
    ex.close()


def worker_pids(ex) -> dict:
    """Worker address -> the pid of its process (not its nanny's)."""
    return ex.client.run(os.getpid)


def writes(out) -> dict:
    """Chunk index -> the processes that wrote it (the store's write log)."""
    return SweepStore(out, {}, resume=True).writes()


@pytest.mark.extended
def test_same_table_bitwise_as_the_local_executor_and_each_worker_compiles_once(tmp_path, executor):
    local = sweep(spec_dict(), progress=False)
    first = sweep(spec_dict(), out=tmp_path / "a", progress=False, plots=False, executor=executor)
    assert_tables_identical(first.table, local.table)
    assert first.verdict == local.verdict
    assert first.summary["timing"]["executor"].startswith("dask executor")
    # Every chunk written once, by the workers (not this process).
    w = writes(tmp_path / "a")
    assert sorted(w) == [0, 1, 2, 3] and all(len(v) == 1 for v in w.values()), w
    me = f"-{os.getpid()}"
    assert not any(who.endswith(me) for v in w.values() for who in v), w
    # One static group: at most one compilation per worker; a second sweep reuses them (none).
    t = first.summary["timing"]
    assert 1 <= t["compilations"] <= t["workers"] <= 2, t
    again = sweep(spec_dict(), out=tmp_path / "b", progress=False, plots=False, executor=executor)
    assert again.summary["timing"]["compilations"] == 0, again.summary["timing"]
    assert_tables_identical(again.table, local.table)


@pytest.mark.extended
def test_client_killed_mid_sweep_then_resume_locally_gives_the_same_table(tmp_path, executor):
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(long_spec()))
    out = tmp_path / "out"
    address = executor.client.scheduler.address
    proc = subprocess.Popen([sys.executable, "-m", "fmomr_jax.cli", "sweep", str(path), "--out", str(out),
                             "--no-progress", "--no-plots", "--executor", "dask", "--scheduler", address],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and len(writes(out) if out.exists() else {}) < 2:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.returncode  # killed mid-sweep, not finished
    assert not (out / "summary.json").exists() and not (out / "results.parquet").exists()
    lines = []
    resumed = sweep(path, out=out, resume=True, progress=False, plots=False, log=lines.append)
    assert any(line.startswith("resuming:") for line in lines), lines
    assert_tables_identical(resumed.table, sweep(path, progress=False).table)
    assert resumed.table.column("run_id").to_pylist() == list(range(48))


class Recording:
    """An executor that notes which chunks it has handed back (to compare with the kill)."""

    def __init__(self, ex):
        self.ex, self.name, self.handed_back = ex, ex.name, []

    def describe(self):
        return self.ex.describe()

    def map_unordered(self, fn, items, label="fmomr"):
        for item, result in self.ex.map_unordered(fn, items, label):
            self.handed_back.append(item.index)
            yield item, result


@pytest.mark.extended
def test_worker_sigkilled_mid_sweep_recomputes_only_its_lost_chunks(tmp_path, executor):
    data = long_spec()
    out = tmp_path / "out"
    pids = worker_pids(executor)
    recording = Recording(executor)
    killed = {}

    def kill_one_worker():
        # Once a chunk's result has come back, SIGKILL the worker that wrote it (it is then
        # busy with its next chunk): its finished chunk must not be computed again.
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            handed_back = list(recording.handed_back)
            w = writes(out) if handed_back else {}
            for pid in pids.values():
                if any(w.get(i, [""])[0].endswith(f"-{pid}") for i in handed_back):
                    os.kill(pid, signal.SIGKILL)
                    killed.update(pid=pid, written=sum(len(v) for v in w.values()), handed_back=handed_back)
                    return
            time.sleep(0.002)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    result = sweep(data, out=out, progress=False, plots=False, executor=recording)
    killer.join()
    assert killed, "no worker was killed"
    assert killed["written"] < 8  # the kill landed mid-sweep
    assert_tables_identical(result.table, sweep(data, progress=False).table)
    w = writes(out)
    assert sorted(w) == list(range(8)), w
    victim = f"-{killed['pid']}"
    twice = {i: who for i, who in w.items() if len(who) > 1}
    # Only the killed worker's chunks can be written again: one it was writing or had written
    # but not yet handed back when it died. No chunk is written twice by the survivors, nor
    # twice by the victim; at most the chunk it held and the one it was computing.
    for i, who in w.items():
        assert sum(x.endswith(victim) for x in who) <= 1 and sum(not x.endswith(victim) for x in who) <= 1, (i, who)
    assert all(any(x.endswith(victim) for x in who) for who in twice.values()), (twice, killed)
    # A chunk whose result had come back before the kill is never computed again.
    assert not set(twice) & set(killed["handed_back"]), (twice, killed)
    assert len(twice) <= 2, (twice, killed)
    t = result.summary["timing"]
    assert t["runs_computed"] == 48  # each chunk counted once: the lost one's retry, not both


def test_unreachable_scheduler_is_one_line_and_exit_1_within_the_timeout(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(spec_dict()))
    out = tmp_path / "out"
    started = time.monotonic()
    code = cli.main(["sweep", str(path), "--out", str(out), "--no-progress", "--executor", "dask",
                     "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "2"])
    elapsed = time.monotonic() - started
    assert code == 1
    assert elapsed < 2 + 8, elapsed  # the timeout plus the client's own start and close
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fmomr sweep: error: cannot reach the Dask scheduler at "
                                               "tcp://127.0.0.1:9 within 2 s"), err
    assert not out.exists()  # connected (or not) before anything is written


def test_without_dask_the_flag_is_one_line_naming_the_extra_and_exit_2(tmp_path, capsys, monkeypatch):
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(spec_dict()))
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "out"), "--executor", "dask", "--workers", "2"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["fmomr sweep: error: --executor dask needs Dask, which is not installed: allowed "
                   "pip install 'fmomr_jax[dask]' (or --executor local)"]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, message", [
    (["--executor", "dask"], "--executor dask needs one of --workers N"),
    (["--executor", "dask", "--workers", "2", "--scheduler", "tcp://x:1"], "--executor dask needs one of --workers N"),
    (["--workers", "2"], "--workers and --scheduler go with --executor dask"),
    (["--executor", "dask", "--workers", "0"], "--workers = 0 is out of range"),
    (["--executor", "dask", "--workers", "2", "--process-index", "0", "--process-count", "2"],
     "with --executor dask the scheduler does"),
])
def test_bad_executor_flags_are_one_line_and_exit_2(tmp_path, capsys, args, message):
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(spec_dict()))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.extended
def test_a_task_that_fails_raises_its_error_here_and_nothing_looks_complete(tmp_path, executor):
    # Chunk 0 cannot be written (a directory stands where its file goes, root or not): its
    # task's OutputError is retried, then raised here (the command prints it, exit 1).
    out = tmp_path / "out"
    (out / "chunks" / "chunk-000000.parquet").mkdir(parents=True)
    with pytest.raises(OutputError, match="cannot write .*chunk-000000.parquet: Is a directory"):
        sweep(spec_dict(), out=out, progress=False, plots=False, executor=executor)
    assert not (out / "summary.json").exists() and not (out / "results.parquet").exists()


@pytest.mark.extended
def test_tuning_verification_on_the_cluster_gives_the_local_rows(executor):
    import fmomr_jax as fm
    from fmomr_jax.experiments import tune_spec, tune_verify, tuning

    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "limits.torque=1e3"])
    spec = tune_spec.parse_spec({"fields": ["outer.T_y"], "train_runs": 4, "held_out_runs": 7,
                              "vary": {"initial.pose": {"disk": 0.5}}})
    _, batch = tuning.draw_batches(cfg, spec)
    values = {"outer.T_y": 0.4}
    local = tune_verify.verification_metrics(cfg, values, batch)
    # 7 runs in tasks of 3 lanes: 3 tasks, the last one padded with copies of its last run.
    remote = tune_verify.verification_metrics(cfg, values, batch, Recording(executor), chunk=3)
    assert sorted(remote) == sorted(local)
    for name in ("status", "within_bound"):
        np.testing.assert_array_equal(remote[name], local[name], err_msg=name)
    for name in ("iae", "settling_time", "peak_torque"):
        np.testing.assert_allclose(remote[name], local[name], rtol=1e-9, err_msg=name)
    assert local["within_bound"].shape == (7, 3)


@pytest.mark.slow
def test_tune_verifies_on_the_cluster_with_the_local_outcome(executor):
    # Slow: two tunings, each compiling its gradient per round (about 30 s each on 2 cores).
    import fmomr_jax as fm
    from fmomr_jax.experiments import tune_spec, tuning

    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "limits.torque=1e3"])
    spec = tune_spec.parse_spec({"fields": ["outer.T_y", "predefined_time.sigma_y"], "steps": 1, "learning_rate": 0.1,
                              "train_runs": 4, "held_out_runs": 4, "rounds": 2, "round_runs": 8, "target": 1.0,
                              "vary": {"initial.pose": {"disk": 0.5}}})
    local = tuning.tune(cfg, spec, log=None)
    calls = []

    class Counting(Recording):
        def map_unordered(self, fn, items, label="fmomr"):
            items = list(items)
            calls.append((label, len(items)))
            yield from self.ex.map_unordered(fn, items, label)

    remote = tuning.tune(cfg, spec, log=None, executor=Counting(executor), verify_chunk_runs=3)
    # Per round: held-out 4 runs = 2 tasks (3 lanes, the last padded), fresh 8 = 3 tasks; then
    # before and after on the training and held-out batches, 2 tasks each.
    assert calls == [("tune_verify", 2), ("tune_verify", 3)] * 2 + [("tune_verify", 2)] * 4, calls
    assert remote.tuned == local.tuned  # the optimiser ran here both times
    for key in ("fresh_runs", "fresh_within_bound", "violators"):
        assert [r[key] for r in remote.report["rounds"]] == [r[key] for r in local.report["rounds"]], key
    for when in ("before", "after"):
        for batch in ("train", "held_out"):
            a, b = remote.report[when][batch], local.report[when][batch]
            assert (a["runs"], a["status"], a["within_bound_all_axes"]) == (b["runs"], b["status"], b["within_bound_all_axes"])
            for axis in a["axes"]:
                assert a["axes"][axis]["iae_mean"] == pytest.approx(b["axes"][axis]["iae_mean"], rel=1e-9)


def test_tune_flags_unreachable_scheduler_exit_1_and_missing_dask_exit_2(tmp_path, capsys, monkeypatch):
    path = tmp_path / "tune.toml"
    path.write_text(tomli_w.dumps({"preset": "nominal", "settings": {"t_final": 0.1},
                                   "tune": {"fields": ["outer.T_y"], "steps": 1, "train_runs": 2}}))
    out = tmp_path / "out"
    assert cli.main(["tune", str(path), "--out", str(out), "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9",
                     "--connect-timeout", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fmomr tune: error: cannot reach the Dask scheduler"), err
    assert cli.main(["tune", str(path), "--out", str(out), "--verify-chunk", "0"]) == 2
    assert "--verify-chunk = 0 is out of range" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert cli.main(["tune", str(path), "--out", str(out), "--executor", "dask", "--workers", "2"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "fmomr tune: error: --executor dask needs Dask, which is not installed: allowed "
        "pip install 'fmomr_jax[dask]' (or --executor local)"]
    assert not out.exists()  # nothing tuned, nothing written


@pytest.mark.extended
def test_falsify_sampling_chunks_as_dask_tasks_give_the_local_report(executor, tmp_path, capsys):
    """The random and Sobol draws run as forward_chunk tasks on the workers: the same report."""
    from fmomr_jax.experiments.falsification import falsify, load_falsify

    data = {"preset": "nominal", "settings": {"t_final": 0.2}, "controller": {"T_x": 0.2, "T_y": 0.1, "T_theta": 0.2},
            "falsify": {"budget": 48, "seed": 3, "block": 16, "methods": ["sobol", "random"],
                        "vary": {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]},
                                 "limits.torque": {"log_uniform": [1e3, 1e6]}}}}
    spec = load_falsify(data)
    local = falsify(spec, progress=False, log=lambda line: None)
    calls = []

    class Counting:  # the module's cluster, counting the tasks it is given
        name = "dask"

        def map_unordered(self, fn, items, label="fmomr"):
            items = list(items)
            calls.append((label, len(items)))
            return executor.map_unordered(fn, items, label=label)

    remote = falsify(spec, progress=False, log=lambda line: None, executor=Counting())
    assert calls == [("falsify_points", 3), ("falsify_points", 3)]  # 48 points in blocks of 16, per method
    assert remote.report == local.report  # its candidates are re-simulated here, in float64
    # A worker splits a block over its own devices (one here, two in this process): the last bit
    # of a margin may differ, as for tune's verification tasks (docs/distributed.md).
    np.testing.assert_allclose(remote.evaluations["margin"], local.evaluations["margin"], rtol=1e-12, atol=1e-12)
    # The command line: the flags, and an unreachable scheduler is one line and exit 1.
    path = tmp_path / "search.toml"
    path.write_text(tomli_w.dumps(data))
    assert cli.main(["falsify", str(path), "--no-progress", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9",
                     "--connect-timeout", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fmomr falsify: error: cannot reach the Dask scheduler"), err


@pytest.mark.extended
def test_verify_on_the_cluster_reaches_the_local_outcome_and_looks(executor, tmp_path):
    """fmomr verify with chunks as Dask tasks (two at once): the same looks, outcome and run count
    as in this process; the runs are the same lanes, so the same numbers."""
    from fmomr_jax.experiments.verify import load_verify, verify

    data = spec_dict(runs=24)
    spec = load_verify(data, epsilon=0.2, chunk=6, max_runs=24)
    local = verify(spec, progress=False)
    remote = verify(spec, out=tmp_path / "v", progress=False, executor=executor)
    assert (remote.outcome, remote.runs, remote.violations) == (local.outcome, local.runs, local.violations)
    assert remote.report["looks"] == local.report["looks"]
    assert_tables_identical(remote.table, local.table)
