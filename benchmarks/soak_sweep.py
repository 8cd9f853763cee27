"""Soak: a 100,000-run sweep over a short horizon, peak memory against the number of runs.

Each size runs ``fmomr sweep sweeps/settling_bound.toml --runs N --set settings.t_final=T``
in its own process; the peak RSS of that process comes from ``os.wait4`` (the kernel's
``ru_maxrss``), its wall time from the parent. Memory should be flat in N: finished chunks
live on disk only, the merge streams one chunk at a time, and the summary reads the table
back once (about 0.5 kB per run of columns, so 100,000 runs add some 50 MB at most).

    .venv/bin/python benchmarks/soak_sweep.py                      # 1,000 / 10,000 / 100,000 runs
    .venv/bin/python benchmarks/soak_sweep.py --runs 1000 5000 --t-final 0.02
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def soak(runs: int, t_final: float, chunk: int, out: Path) -> dict:
    cmd = [sys.executable, "-m", "fmomr_jax.cli", "sweep", str(ROOT / "sweeps" / "settling_bound.toml"),
           "--runs", str(runs), "--chunk", str(chunk), "--set", f"settings.t_final={t_final}",
           "--out", str(out), "--no-progress", "--no-plots"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{stderr}")
    summary = json.loads((out / "summary.json").read_text())
    return {
        "runs": runs,
        "steps_per_run": int(round(t_final / 1e-3)),
        "peak_rss_mb": usage.ru_maxrss / 1024.0,  # Linux reports kB
        "wall_s": wall,
        "sweep_s": summary["timing"]["wall_s"],
        "run_steps_per_s": summary["timing"]["run_steps_per_s"],
        "ok": summary["ok"],
        "verdict": stdout.strip().splitlines()[-1],
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--t-final", type=float, default=0.05, help="horizon, s (Ts = 1 ms)")
    parser.add_argument("--chunk", type=int, default=4096)
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for runs in args.runs:
            row = soak(runs, args.t_final, args.chunk, Path(tmp) / f"soak_{runs}")
            rows.append(row)
            print(f"{row['runs']:>8,} runs x {row['steps_per_run']} steps: peak RSS {row['peak_rss_mb']:7.1f} MB, "
                  f"wall {row['wall_s']:6.1f} s (sweep {row['sweep_s']:6.1f} s, {row['run_steps_per_s']:.3g} "
                  f"run-steps/s), ok {row['ok']:,}", flush=True)
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
