"""Where the closed loop's time goes: a ``jax.profiler`` trace of the compiled batched loop,
summed per XLA kernel (fusion), with the jax operation each kernel came from.

    .venv/bin/python benchmarks/profile_loop.py [--batch 4096] [--steps 50] [--top 25] [--dir /tmp/fmomr-profile]

The loop is the ``nominal`` preset split over the local devices as ``simulate_batch`` runs it.
The trace (``DIR/plugins/profile/*/perfetto_trace.json.gz``, open it in ui.perfetto.dev) is
read back here: each kernel's total time over all steps and devices as a share of all kernel
time, its output shape (one device's lanes) and the ``op_name`` XLA recorded for its root. The
profiler itself slows the run down; the shares, not the absolute times, are the result.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import shutil

import jax
import jax.numpy as jnp

import fmomr_jax as fm
from fmomr_jax.engine.batch import axes_key, simulate_batch_keyed
from fmomr_jax.engine.bench import initial_poses
from fmomr_jax.engine.devices import local_devices


def kernel_times(trace_dir):
    """{kernel name: (total microseconds, calls)} from the trace's complete events."""
    path = glob.glob(f"{trace_dir}/plugins/profile/*/perfetto_trace.json.gz")[0]
    events = json.load(gzip.open(path))["traceEvents"]
    total, calls = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and "fusion" in e["name"]:
            total[e["name"]] += e.get("dur", 0)
            calls[e["name"]] += 1
    return {name: (total[name], calls[name]) for name in total}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--dir", default="/tmp/fmomr-profile")
    args = parser.parse_args()
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={args.steps * 1e-3}"])
    params = fm.replace(cfg.params, **{"initial.pose": jnp.asarray(initial_poses(args.batch))})
    compiled = simulate_batch_keyed.lower(params, cfg.settings, axes_key(params),
                                           local_devices()).compile()
    jax.block_until_ready(compiled(params))
    shutil.rmtree(args.dir, ignore_errors=True)
    with jax.profiler.trace(args.dir, create_perfetto_trace=True):
        jax.block_until_ready(compiled(params))
    hlo = compiled.as_text()
    times = kernel_times(args.dir)
    all_us = sum(t for t, _ in times.values())
    print(f"{len(times)} kernels, {all_us / 1e3:.1f} ms of kernel time for {args.steps} steps x "
          f"{len(local_devices())} device(s), batch {args.batch}")
    print(" share  calls  kernel                            shape (one device)     from")
    for name, (us, calls) in sorted(times.items(), key=lambda kv: -kv[1][0])[: args.top]:
        m = re.search(r"%" + re.escape(name) + r" = (\S+) fusion\([^\n]*op_name=\"([^\"]*)\"", hlo)
        shape, op = (m.group(1), m.group(2).split("/")[-1]) if m else ("", "")
        print(f"{100 * us / all_us:5.1f}% {calls:6d}  {name:32s}  {shape:22s} {op}")
    library = sum(t for n, (t, _) in times.items() if n.startswith(("ynn", "xnn")))
    print(f"library calls (YNNPACK/XNNPACK fusions): {100 * library / all_us:.1f}% of kernel time")


if __name__ == "__main__":
    main()
