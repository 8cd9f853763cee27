"""Latency of one explorer update: simulate plus redraw, end to end.

Builds the explorer headless on a preset (default ``paper``, 1,000 starts over 2 s), warms it
(the compilations), then moves the T_y slider ``--updates`` times (default 20) and prints the
median and the spread of the total time of an update, and of its simulate and draw parts. The
value changes never compile (checked: the compiled-loop count is printed before and after).
An update draws the axes, ticks and labels again only when the data leave the axes' limits
(``Explorer._render``); the last lines count those updates and give their total time apart.

    .venv/bin/python benchmarks/explore_latency.py [--preset paper] [--batch 1000] [--horizon 2] [--updates 20] [--jumps 6]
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
    parser.add_argument("--jumps", type=int, default=6, help="then T_y jumps 0.05 <-> 0.5, timed apart")
    args = parser.parse_args(argv)
    ex = Explorer(args.preset, batch=args.batch, horizon=args.horizon, debounce_s=0)
    ex.controls["outer.T_y"].value = 0.45  # warm: every function compiled and run once
    compiled = ex.compilations()
    rows = []
    for i in range(args.updates):
        redraws = ex.redraws
        ex.controls["outer.T_y"].value = 0.3 + 0.01 * (i % 15)
        rows.append(dict(ex.latency, redrew=ex.redraws > redraws))
    # Jumps between far values, which move the axes' limits every time (not in the median above).
    jumps = []
    for i in range(args.jumps):
        redraws = ex.redraws
        ex.controls["outer.T_y"].value = 0.05 if i % 2 == 0 else 0.5
        jumps.append(dict(ex.latency, redrew=ex.redraws > redraws))
    assert ex.compilations() == compiled, "a value change compiled"
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"{args.preset}, {args.batch} runs x {args.horizon:g} s + one recorded run, {args.updates} updates, "
          f"{compiled} compiled loops before and after")
    for key in ("simulate_s", "draw_s", "total_s"):
        values = [r[key] for r in rows]
        print(f"{key:11s} median {statistics.median(values) * 1e3:6.0f} ms   min {min(values) * 1e3:6.0f}   "
              f"max {max(values) * 1e3:6.0f}")
    for redrew, what in ((True, "with the axes drawn again"), (False, "drawing only what changed")):
        values = [r["total_s"] for r in rows if r["redrew"] == redrew]
        if values:
            print(f"{len(values):2d} of the {args.updates} updates {what}: total median "
                  f"{statistics.median(values) * 1e3:.0f} ms")
    if jumps:
        redrew = sum(r["redrew"] for r in jumps)
        print(f"then {len(jumps)} jumps of T_y between 0.05 and 0.5 ({redrew} drew the axes again): "
              f"total median {statistics.median(r['total_s'] for r in jumps) * 1e3:.0f} ms, "
              f"draw median {statistics.median(r['draw_s'] for r in jumps) * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
