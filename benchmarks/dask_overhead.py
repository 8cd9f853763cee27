"""The Dask executor against the default one: throughput, overhead per chunk, the chunk that hides it.

On one file (``sweeps/settling_bound.toml`` with ``--runs`` and ``settings.t_final`` set here),
in this process:

1. **Throughput.** The default executor (this process, the batch split over one JAX device per
   core) and ``--executor dask`` with 1 and with 2 local worker processes. Each configuration
   is warmed up once (compilation: per process for the default one, per worker for Dask, kept
   between sweeps), then timed ``--repeat`` times, the configurations taking turns (so a change
   in the machine's load falls on all of them); the figure is the median of run-steps / the
   sweep's chunk-loop wall time (``summary.json`` ``timing.wall_s``: computing and writing the
   chunks, not merging or plotting, the same span for both executors). Also run-steps per
   CPU-second (this process plus its workers, ``os.times``, over the whole sweep call): on a
   machine shared with other jobs the wall-time rate depends on the share of the cores each
   configuration wins, the CPU-time rate much less.
2. **Overhead per chunk.** The same sweep in chunks of ``--small-chunk`` runs (many chunks,
   little work each) by the default executor and by Dask with 1 worker: that worker has the
   host's cores as its JAX devices, so both compute the same blocks and the difference in wall
   time per chunk (the median over rounds of the paired difference) is what a Dask task costs
   (submit, schedule, ship the spec, write on the worker, hand back).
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


def cpu_seconds() -> float:
    """User + system CPU time of this process so far (all its threads)."""
    t = os.times()
    return t.user + t.system


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


class Config:
    """One executor on one sweep: warmed up once, then timed once per round."""

    def __init__(self, name: str, spec_args: dict, executor, tmp: Path):
        from fmomr_jax.experiments.sweep import load_sweep

        self.name, self.executor, self.tmp = name, executor, tmp
        self.spec = load_sweep(FILE, **spec_args)
        self.rates: list[float] = []
        self.walls: list[float] = []
        self.cpu_rates: list[float] = []  # run-steps per CPU-second (this process and its workers)

    def run(self, tag: str) -> dict:
        from fmomr_jax.experiments.sweep import sweep

        return sweep(self.spec, out=self.tmp / f"{self.name}-{tag}", progress=False, plots=False,
                     executor=self.executor).summary["timing"]

    def warm_up(self):
        self.run("warm")

    def cpu(self) -> float:
        workers = self.executor.client.run(cpu_seconds).values() if self.executor.name == "dask" else []
        return cpu_seconds() + sum(workers)

    def time_once(self, k: int):
        cpu = self.cpu()
        t = self.run(str(k))
        cpu = self.cpu() - cpu  # the whole sweep call (merge and summary too): an upper bound
        assert t["compilations"] == 0, t  # warm: no compilation inside the timed span
        self.walls.append(t["wall_s"])
        self.rates.append(t["run_steps_computed"] / t["wall_s"])
        self.cpu_rates.append(t["run_steps_computed"] / cpu)

    def result(self) -> dict:
        return {"rate": statistics.median(self.rates), "wall_s": statistics.median(self.walls), "rates": self.rates,
                "cpu_rate": statistics.median(self.cpu_rates), "cpu_rates": self.cpu_rates,
                "walls": self.walls, "chunks": -(-self.spec.runs // self.spec.chunk), "runs": self.spec.runs,
                "chunk": self.spec.chunk}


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
    from fmomr_jax.experiments.executor import DaskExecutor, LocalExecutor
    from fmomr_jax.experiments.sweep import load_sweep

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
        clusters = {}
        try:
            for workers in (1, 2):  # both up front; an idle worker costs no CPU
                t0 = time.perf_counter()
                clusters[workers] = DaskExecutor.start(workers=workers, dashboard_address=None)
                clusters[workers].client.wait_for_workers(workers, timeout=120)
                out[f"cluster_start_s_{workers}"] = time.perf_counter() - t0
            local = LocalExecutor()
            configs = [Config("local", big, local, tmp), Config("dask1", big, clusters[1], tmp),
                       Config("dask2", big, clusters[2], tmp), Config("local_small", small, local, tmp),
                       Config("dask1_small", small, clusters[1], tmp)]
            for chunk in sorted({args.small_chunk * 4, args.chunk // 4, args.chunk, args.chunk * 2}):
                if chunk >= 1 and chunk != args.chunk and -(-args.runs // chunk) >= 2:
                    configs.append(Config(f"dask2_chunk{chunk}", {**big, "chunk": chunk}, clusters[2], tmp))
            for c in configs:
                c.warm_up()
            # Round-robin: a change in the machine's load falls on every configuration alike.
            for k in range(args.repeat):
                for c in configs:
                    c.time_once(k)
            for c in configs:
                out[c.name] = c.result()
        finally:
            for ex in clusters.values():
                ex.close()
        out["load_average_after"] = load_average()
    out["dask2_by_chunk"] = {c: out[f"dask2_chunk{c}"]["rate"] for c in sorted(
        int(k.removeprefix("dask2_chunk")) for k in out if k.startswith("dask2_chunk"))}
    out["dask2_by_chunk"][args.chunk] = out["dask2"]["rate"]

    small_local, small_dask = out["local_small"], out["dask1_small"]
    # Paired by round (the two ran one after the other), then the median.
    overhead = statistics.median(d - l for d, l in zip(small_dask["walls"], small_local["walls"])) / small_local["chunks"]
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
        f"default executor:  {out['local']['rate']:.3g} run-steps/s, {out['local']['cpu_rate']:.3g} per CPU-second "
        f"({args.runs} runs, chunk {args.chunk})",
        f"dask, 1 worker:    {out['dask1']['rate']:.3g} run-steps/s, {out['dask1']['cpu_rate']:.3g} per CPU-second "
        f"(cluster start {out['cluster_start_s_1']:.1f} s)",
        f"dask, 2 workers:   {out['dask2']['rate']:.3g} run-steps/s, {out['dask2']['cpu_rate']:.3g} per CPU-second "
        f"(cluster start {out['cluster_start_s_2']:.1f} s)",
        f"overhead per chunk: {overhead * 1e3:.1f} ms (chunks of {args.small_chunk} x {args.small_t_final:g} s: "
        f"{small_dask['wall_s']:.2f} s against {small_local['wall_s']:.2f} s for {small_local['chunks']} chunks)",
        f"chunk hiding it (overhead <= 5 % on one core): {hiding} runs of {steps} steps "
        f"(a whole block: {out['chunk_hiding_overhead_blocks']})",
        "dask, 2 workers, by chunk: " + ", ".join(f"{c}: {r:.3g}" for c, r in sorted(out["dask2_by_chunk"].items())),
    ]
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
