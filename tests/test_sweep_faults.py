"""Sweep reliability (issue 8, items 2-4): failed runs in aggregates, kills, full and unwritable
output directories, corrupted chunks, determinism. The soak (item 5) is benchmarks/soak_sweep.py.

SIGKILL tests run the CLI in a subprocess; everything else runs in-process on 0.2 s horizons.
"""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import tomli_w
from helpers import assert_tables_identical, tiny_sweep

import fmomr_jax as fm
from fmomr_jax import cli
from fmomr_jax.experiments import sweep_store
from fmomr_jax.experiments.sweep import BlockRunner, load_sweep, run_config, sweep
from fmomr_jax.experiments.sweep_store import OutputError


def spec_dict(**sweep_changes):
    """The shared tiny sweep in chunks of 6 runs (4 chunks: room to kill between them)."""
    return tiny_sweep(**{"chunk": 6, **sweep_changes})


def no_partial_files(out: Path):
    """Every visible file is complete: no temp files left, every chunk matches its checksum."""
    leftovers = [p.name for p in out.rglob(".*.tmp")]
    assert leftovers == [], leftovers
    for data in (out / "chunks").glob("chunk-*.parquet"):
        digest = data.with_suffix(".sha256")
        if digest.exists():
            assert sweep_store.sha256(data.read_bytes()) == digest.read_text().strip(), data.name


@pytest.fixture(scope="module")
def reference():
    return sweep(spec_dict(), progress=False).table


# ---------------------------------------------------------------------------------------------
# Item 2: failed runs are excluded from aggregates and counted; healthy runs are untouched
# ---------------------------------------------------------------------------------------------


@pytest.mark.extended
def test_failed_runs_are_counted_and_excluded_and_healthy_runs_exact():
    data = spec_dict(chunk=24)
    # Wheels at rest or at 2e6 rad/s against the 1e6 divergence threshold: a mixed batch, over a
    # horizon long enough for some healthy runs to settle (else every fraction is 0 whichever
    # runs it is taken over, and the check below could not fail).
    data["sweep"]["vary"]["initial"]["wheel_speed"] = {"choice": [0.0, 2e6]}
    data["settings"]["t_final"] = 0.6
    result = sweep(data, progress=False)
    table, s = result.table, result.summary
    status = table.column("status").to_numpy()
    ok = status == 0
    assert 0 < ok.sum() < len(status)
    assert (s["ok"], s["diverged"], s["non_finite"]) == (ok.sum(), (status == 1).sum(), (status == 2).sum())
    assert s["runs"] == s["ok"] + s["diverged"] + s["non_finite"] == 24
    failed = s["diverged"] + s["non_finite"]
    assert f"; {failed:,} failed (" in result.verdict
    assert any("failed" in w for w in s["warnings"])
    # Aggregates over ok runs only, counted here independently.
    col = lambda name: table.column(name).to_numpy()  # noqa: E731
    assert s["peak_torque_quantiles"]["q100"] == pytest.approx(col("peak_torque")[ok].max())
    for axis in fm.AXES:
        expected = (col(f"settling_time.{axis}")[ok] <= col(f"bound.{axis}")[ok]).mean()
        assert s["settled_by_T"][axis] == pytest.approx(expected)
    assert 0 < s["settled_by_T"]["x"] < 1
    assert s["bound_held"] == (col("within_bound.all") & ok).sum()
    assert s["worst"]["inputs"]["run_id"] in set(col("run_id")[ok].tolist())
    assert all(f["status"] != 0 for f in s["failed_examples"])
    # A failed run has no settling time; its aggregates never carry NaN into the summary.
    assert np.isnan(col("settling_time.y")[~ok]).all()
    assert all(v is None or np.isfinite(v) for v in s["peak_torque_quantiles"].values())
    # A healthy run, computed alone (a block of copies of itself), equals its row bitwise.
    spec = load_sweep(data)
    run_id = int(col("run_id")[ok][0])
    cfg = fm.Config(run_config(spec, table, run_id))
    params = fm.replace(cfg.params, **{"initial.pose": cfg.params.initial.pose[None]})
    alone = BlockRunner(spec.block)(params, 1, cfg.settings)
    for i, axis in enumerate(fm.AXES):
        for name in ("iae", "ise", "overshoot", "settling_time"):
            assert np.array_equal(alone[name][0, i], col(f"{name}.{axis}")[run_id], equal_nan=True), (name, axis)


# ---------------------------------------------------------------------------------------------
# Item 3: kills, corrupted chunks, full and unwritable directories
# ---------------------------------------------------------------------------------------------


def _cli(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "fmomr_jax.cli", "sweep", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, **kw)


def _kill_after(proc, chunks_dir: Path, target: int, timeout=240.0):
    """SIGKILL ``proc`` once ``target`` chunk checksums exist (polling every 2 ms)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(chunks_dir.glob("chunk-*.sha256"))) >= target:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.002)
    proc.communicate(timeout=60)
    return proc.returncode


@pytest.mark.extended
def test_sigkill_at_random_points_then_resume_gives_the_uninterrupted_table(tmp_path):
    # 0.5 s horizon, 8 chunks of 8: each chunk takes long enough for a kill to land between or
    # inside chunk writes.
    data = spec_dict(runs=64, chunk=8, block=8)
    data["settings"]["t_final"] = 0.5
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(data))
    out = tmp_path / "out"
    rng = np.random.default_rng(int(time.time()))  # random points; the chunk counts are reported on failure
    first, second = sorted(rng.choice(np.arange(1, 7), size=2, replace=False).tolist())
    codes = []
    for target, extra in ((first, []), (second, ["--resume"])):
        proc = _cli([str(path), "--out", str(out), "--no-progress", "--no-plots", *extra])
        codes.append(_kill_after(proc, out / "chunks", target))
        no_partial_files(out)
        assert not (out / "summary.json").exists()
    # The first kill must land; the second may come after the last chunk (then it finished).
    assert codes[0] == -signal.SIGKILL and codes[1] in (0, -signal.SIGKILL), (first, second, codes)
    lines = []
    resumed = sweep(path, out=out, resume=True, progress=False, plots=False, log=lines.append)
    assert any(line.startswith("resuming:") for line in lines), lines
    uninterrupted = sweep(path, progress=False).table
    assert_tables_identical(resumed.table, uninterrupted)
    assert resumed.table.column("run_id").to_pylist() == list(range(64))  # none lost, none twice
    assert_tables_identical(pq.read_table(out / "results.parquet"), uninterrupted)


def test_corrupted_truncated_or_foreign_chunks_are_recomputed_on_resume(tmp_path, reference):
    out = tmp_path / "out"
    sweep(spec_dict(), out=out, progress=False, plots=False)
    chunks = out / "chunks"
    c0, c1, c2, c3 = (chunks / f"chunk-{i:06d}.parquet" for i in range(4))
    c0.write_bytes(c0.read_bytes()[: c0.stat().st_size // 2])  # truncated
    raw = bytearray(c1.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # one flipped byte
    c1.write_bytes(bytes(raw))
    c2.with_suffix(".sha256").unlink()  # killed between data and checksum
    c3.write_bytes(c2.read_bytes())  # another chunk's runs with a matching checksum
    c3.with_suffix(".sha256").write_text(sweep_store.sha256(c2.read_bytes()))
    (out / "results.parquet").unlink()
    (out / "summary.json").unlink()
    lines = []
    result = sweep(spec_dict(), out=out, resume=True, progress=False, plots=False, log=lines.append)
    assert lines[:4] == ["chunk 0: checksum mismatch (truncated or corrupted); recomputing",
                         "chunk 1: checksum mismatch (truncated or corrupted); recomputing",
                         "chunk 2: no checksum; recomputing",
                         "chunk 3: holds other runs; recomputing"]
    assert result.summary["timing"]["runs_computed"] == 24
    assert_tables_identical(result.table, reference)
    no_partial_files(out)


class _FullDisk:
    """``open`` for sweep_store: files whose name contains ``marker`` fill the disk halfway through."""

    def __init__(self, marker):
        self.marker = marker

    def __call__(self, path, mode="r", *args, **kwargs):
        fh = open(path, mode, *args, **kwargs)
        if self.marker not in str(path) or "w" not in mode:
            return fh
        real_write = fh.write

        def write(data):
            real_write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        fh.write = write
        return fh


@pytest.mark.parametrize("marker", ["chunk-000002.parquet", "summary.json"])
def test_full_disk_gives_a_clear_error_and_no_complete_looking_file(tmp_path, monkeypatch, reference, marker):
    out = tmp_path / "out"
    monkeypatch.setattr(sweep_store, "open", _FullDisk(marker), raising=False)
    with pytest.raises(OutputError) as err:
        sweep(spec_dict(), out=out, progress=False, plots=False)
    target = out / "chunks" / marker if marker.startswith("chunk") else out / marker
    assert str(err.value) == f"cannot write {target}: No space left on device"
    no_partial_files(out)
    assert not target.exists()  # neither half a file nor an empty one under the real name
    assert not (out / "summary.json").exists()
    monkeypatch.undo()
    result = sweep(spec_dict(), out=out, resume=True, progress=False, plots=False)
    assert_tables_identical(result.table, reference)
    assert json.loads((out / "summary.json").read_text())["runs"] == 24


def test_full_disk_from_the_cli_is_one_line_and_exit_1(tmp_path, monkeypatch, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(spec_dict()))
    monkeypatch.setattr(sweep_store, "open", _FullDisk("chunk-000001.parquet"), raising=False)
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fmomr sweep: error: cannot write {tmp_path / 'out' / 'chunks' / 'chunk-000001.parquet'}: "
                   f"No space left on device (finished chunks are kept: rerun with --resume)"]


def test_unwritable_output_directory_is_one_line_before_compiling(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(spec_dict()))
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert cli.main(["sweep", str(path), "--out", str(blocker / "out"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fmomr sweep: error: cannot create {blocker / 'out' / 'chunks'}: Not a directory "
                   f"(finished chunks are kept: rerun with --resume)"]


def test_resume_refuses_another_sweep_and_a_rerun_needs_resume(tmp_path):
    out = tmp_path / "out"
    sweep(spec_dict(runs=8), out=out, progress=False, plots=False)
    with pytest.raises(fm.ConfigError, match=r"already holds a sweep: allowed --resume"):
        sweep(spec_dict(runs=8), out=out, progress=False)
    with pytest.raises(fm.ConfigError, match=r"holds a different sweep \(differs in runs\)"):
        sweep(spec_dict(runs=9), out=out, resume=True, progress=False)


def test_processes_share_chunks_and_one_merges(tmp_path, reference):
    out = tmp_path / "out"
    lines = []
    part = sweep(spec_dict(), out=out, progress=False, plots=False, process_index=1, process_count=2,
                 log=lines.append)
    assert part.summary is None and "2 of 4 not there yet" in lines[-1]
    written = sorted(p.name for p in (out / "chunks").glob("*.parquet"))
    assert written == ["chunk-000001.parquet", "chunk-000003.parquet"]
    merged = sweep(spec_dict(), out=out, resume=True, progress=False, plots=False, process_index=0, process_count=2)
    assert merged.summary["timing"]["runs_computed"] == 12
    assert_tables_identical(merged.table, reference)


# ---------------------------------------------------------------------------------------------
# Item 4: determinism
# ---------------------------------------------------------------------------------------------


@pytest.mark.extended
def test_same_seed_is_bitwise_identical_and_another_seed_gives_other_noise():
    data = spec_dict(runs=8, chunk=8)
    data["preset"] = "paper"  # measurement noise on
    data["settings"]["band"] = 0.05
    data["sweep"]["vary"] = {}  # every run the same but for its noise seed
    first = sweep(data, progress=False).table
    assert_tables_identical(first, sweep(data, progress=False).table)
    other = sweep(data, seed=4, progress=False).table
    assert set(first.column("noise_seed").to_pylist()).isdisjoint(other.column("noise_seed").to_pylist())
    for table in (first, other):  # the noise is the only difference between runs: all floors differ
        assert len(set(table.column("floor_rms.x").to_pylist())) == 8
    assert not np.array_equal(first.column("iae.y").to_numpy(), other.column("iae.y").to_numpy())
    # Control: without noise the same runs are identical, so the differences above are the noise.
    data["preset"] = "nominal"
    quiet = sweep(data, progress=False).table
    assert len(set(quiet.column("floor_rms.x").to_pylist())) == 1
