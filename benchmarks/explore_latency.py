"""Latency of one explorer update (issue 15): simulate plus redraw, end to end.

Builds the explorer headless on a preset (default ``paper``, 1,000 starts over 2 s), warms it
(the compilations), then moves the T_y slider ``--updates`` times (default 20) and prints the
median and the spread of the total time of an update, and of its simulate and draw parts. The
value changes never compile (checked: the compiled-loop count is printed before and after).

    .venv/bin/python benchmarks/explore_latency.py [--preset paper] [--batch 1000] [--horizon 2] [--updates 20]
"""

import argparse
import os
import platform
import statistics

from fmomr_jax.experiments.explore import Explorer


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--horizon", type=float, default=2.0)
    parser.add_argument("--updates", type=int, default=20)
    args = parser.parse_args(argv)
    ex = Explorer(args.preset, batch=args.batch, horizon=args.horizon, debounce_s=0)
    ex.controls["controller.T_y"].value = 0.45  # warm: every function compiled and run once
    compiled = ex.compilations()
    rows = []
    for i in range(args.updates):
        ex.controls["controller.T_y"].value = 0.3 + 0.01 * (i % 15)
        rows.append(dict(ex.latency))
    assert ex.compilations() == compiled, "a value change compiled"
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"{args.preset}, {args.batch} runs x {args.horizon:g} s + one recorded run, {args.updates} updates, "
          f"{compiled} compiled loops before and after")
    for key in ("simulate_s", "draw_s", "total_s"):
        values = [r[key] for r in rows]
        print(f"{key:11s} median {statistics.median(values) * 1e3:6.0f} ms   min {min(values) * 1e3:6.0f}   "
              f"max {max(values) * 1e3:6.0f}")


if __name__ == "__main__":
    main()
