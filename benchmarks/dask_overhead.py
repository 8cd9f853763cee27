"""The Dask executor against the default one: throughput, overhead per chunk, the chunk that hides it.

On one file (``sweeps/settling_bound.toml`` with ``--runs`` and ``settings.t_final`` set here),
in this process:

1. **Throughput.** The default executor (this process, the batch split over one JAX device per
   core) and ``--executor dask`` with 1 and with 2 local worker processes. Each configuration
   is warmed up once (compilation: per process for the default one, per worker for Dask, kept
   between sweeps), then timed ``--repeat`` times; the figure is the median of run-steps / the
   sweep's chunk-loop wall time (``summary.json`` ``timing.wall_s``: computing and writing the
   chunks, not merging or plotting, the same span for both executors).
2. **Overhead per chunk.** The same sweep in chunks of ``--small-chunk`` runs (many chunks,
   little work each) by the default executor and by Dask with 1 worker: that worker has the
   host's cores as its JAX devices, so both compute the same blocks and the difference in wall
   time per chunk is what a Dask task costs (submit, schedule, ship the spec, write on the
   worker, hand back).
3. **The chunk that hides it.** The smallest chunk whose compute time is at least 20 times the
   overhead (overhead <= 5 %), from the default executor's per-core rate; and the 2-worker rate
   measured at a few chunk sizes around it.

    .venv/bin/python benchmarks/dask_overhead.py                 # the figures of docs/distributed.md
    .venv/bin/python benchmarks/dask_overhead.py --runs 2048 --repeat 3 --t-final 0.5
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILE = ROOT / "sweeps" / "settling_bound.toml"


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def timed_sweeps(spec_args, executor, repeat: int, tmp: Path, tag: str) -> dict:
    """Warm up once, then ``repeat`` sweeps: median rate and wall of the chunk loop."""
    from fmomr_jax.sweep import load_sweep, sweep

    spec = load_sweep(FILE, **spec_args)
    sweep(spec, out=tmp / f"{tag}-warm", progress=False, plots=False, executor=executor)
    rates, walls = [], []
    for k in range(repeat):
        t = sweep(spec, out=tmp / f"{tag}-{k}", progress=False, plots=False, executor=executor).summary["timing"]
        assert t["compilations"] == 0, t  # warm: no compilation inside the timed span
        walls.append(t["wall_s"])
        rates.append(t["run_steps_computed"] / t["wall_s"])
    chunks = -(-spec.runs // spec.chunk)
    return {"rate": statistics.median(rates), "wall_s": statistics.median(walls), "rates": rates, "walls": walls,
            "chunks": chunks, "runs": spec.runs, "chunk": spec.chunk}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4096)
    parser.add_argument("--t-final", type=float, default=1.0, help="horizon, s (Ts = 1 ms)")
    parser.add_argument("--chunk", type=int, default=512, help="chunk for the throughput comparison")
    parser.add_argument("--small-chunk", type=int, default=16, help="chunk for the overhead measurement")
    parser.add_argument("--small-runs", type=int, default=512, help="runs for the overhead measurement")
    parser.add_argument("--small-t-final", type=float, default=0.01,
                        help="horizon for the overhead measurement, s (short: little compute per chunk)")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", metavar="FILE", help="also write the figures here")
    args = parser.parse_args(argv)

    import fmomr_jax  # noqa: F401 - one JAX device per core, the compilation cache
    from fmomr_jax.executor import DaskExecutor, LocalExecutor
    from fmomr_jax.sweep import load_sweep

    sets = [f"settings.t_final={args.t_final}"]
    big = {"runs": args.runs, "chunk": args.chunk, "sets": sets}
    small = {"runs": args.small_runs, "chunk": args.small_chunk, "sets": [f"settings.t_final={args.small_t_final}"]}
    steps = load_sweep(FILE, **big).config.settings.n_steps
    out: dict = {"machine": os.uname().nodename, "cores": os.cpu_count(), "load_average_before": load_average(),
                 "file": str(FILE.relative_to(ROOT)), "t_final": args.t_final, "steps_per_run": steps,
                 "repeat": args.repeat}
    print(f"load average before: {out['load_average_before']}", file=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        local = LocalExecutor()
        out["local"] = timed_sweeps(big, local, args.repeat, tmp, "local")
        out["local_small"] = timed_sweeps(small, local, args.repeat, tmp, "local-small")
        for workers in (1, 2):
            t0 = time.perf_counter()
            ex = DaskExecutor.start(workers=workers, dashboard_address=None)
            ex.client.wait_for_workers(workers, timeout=120)
            start_s = time.perf_counter() - t0
            try:
                row = timed_sweeps(big, ex, args.repeat, tmp, f"dask{workers}")
                row["cluster_start_s"] = start_s
                if workers == 1:
                    row["small"] = timed_sweeps(small, ex, args.repeat, tmp, "dask1-small")
                else:
                    row["by_chunk"] = {}
                    for chunk in sorted({args.small_chunk * 4, args.chunk // 4, args.chunk, args.chunk * 2}):
                        if chunk >= 1 and -(-args.runs // chunk) >= workers:
                            r = timed_sweeps({**big, "chunk": chunk}, ex, max(1, args.repeat // 2 + 1), tmp,
                                             f"dask2-c{chunk}")
                            row["by_chunk"][chunk] = r["rate"]
                out[f"dask{workers}"] = row
            finally:
                ex.close()
        out["load_average_after"] = load_average()

    small_local, small_dask = out["local_small"], out["dask1"]["small"]
    overhead = (small_dask["wall_s"] - small_local["wall_s"]) / small_local["chunks"]
    per_core_rate = out["local"]["rate"] / (os.cpu_count() or 1)
    # Runs whose compute takes 20x the overhead on one worker with one core.
    hiding = max(1, int(round(20 * max(overhead, 0.0) * per_core_rate / steps)))
    block = load_sweep(FILE, **big).block  # a chunk runs in blocks of block x devices lanes: round up to one
    out["chunk_hiding_overhead_blocks"] = -(-hiding // block) * block
    out["overhead_per_chunk_s"] = overhead
    out["chunk_hiding_overhead_runs"] = hiding

    lines = [
        f"machine {out['machine']} ({out['cores']} cores), load average {out['load_average_before']} before, "
        f"{out['load_average_after']} after",
        f"{out['file']}, t_final {args.t_final:g} s ({steps} steps), medians of {args.repeat}",
        f"default executor:  {out['local']['rate']:.3g} run-steps/s ({args.runs} runs, chunk {args.chunk})",
        f"dask, 1 worker:    {out['dask1']['rate']:.3g} run-steps/s (cluster start {out['dask1']['cluster_start_s']:.1f} s)",
        f"dask, 2 workers:   {out['dask2']['rate']:.3g} run-steps/s (cluster start {out['dask2']['cluster_start_s']:.1f} s)",
        f"overhead per chunk: {overhead * 1e3:.1f} ms (chunks of {args.small_chunk} x {args.small_t_final:g} s: "
        f"{small_dask['wall_s']:.2f} s against {small_local['wall_s']:.2f} s for {small_local['chunks']} chunks)",
        f"chunk hiding it (overhead <= 5 % on one core): {hiding} runs of {steps} steps "
        f"(a whole block: {out['chunk_hiding_overhead_blocks']})",
        "dask, 2 workers, by chunk: " + ", ".join(f"{c}: {r:.3g}" for c, r in out["dask2"]["by_chunk"].items()),
    ]
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
