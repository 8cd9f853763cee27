"""The per-call cost of ``fm.simulate`` on concrete params, compiled once: what a script or a
notebook pays for each run, the host-side check at the door included.

Through the public API only, so an older checkout is measured the same way (``-S`` from
outside the checkout, as benchmarks/compare_checkout.py says):

    .venv/bin/python benchmarks/simulate_call_cost.py            # this tree
    cd /tmp && PYTHONPATH=/tmp/before:$REPO/.venv/lib/python3.11/site-packages \\
        $REPO/.venv/bin/python -S $REPO/benchmarks/simulate_call_cost.py

Prints the package used, then for each horizon the wall time of one call (the same params
object each call, and a new params object each call from ``fm.replace``): the median and the
minimum over ``--repeats`` blocks of ``--calls`` calls. A 1-sample horizon measures the host
side alone (dispatch, the door's check, ``fm.replace``), a 1,000-sample one what it is a share of.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import jax

import fmomr_jax as fm


def _per_call(fn, calls: int, repeats: int) -> tuple[float, float]:
    """(median, min) over ``repeats`` blocks of the mean time of one of ``calls`` calls."""
    blocks = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            jax.block_until_ready(fn())
        blocks.append((time.perf_counter() - t0) / calls)
    return statistics.median(blocks), min(blocks)


def _fresh(params, settings, values):
    """One run on a new params object (a new value of T_y): the door's check runs in full."""
    return fm.simulate(fm.replace(params, **{"outer.T_y": 0.5 + 1e-9 * next(values)}), settings)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--steps", type=int, nargs="+", default=[1, 1000],
                        help="horizons in samples (1: the host-side cost alone, the run is negligible)")
    args = parser.parse_args()
    print(f"fmomr_jax from {fm.__file__}")
    cfg = fm.load_config("nominal")
    params = cfg.params
    for steps in args.steps:
        settings = cfg.settings.replace(t_final=steps * cfg.settings.dt)
        jax.block_until_ready(fm.simulate(params, settings))  # compile
        same = _per_call(functools.partial(fm.simulate, params, settings), args.calls, args.repeats)
        fresh = _per_call(functools.partial(_fresh, params, settings, iter(range(10**9))), args.calls, args.repeats)
        print(f"{steps} steps: {same[0] * 1e6:.1f} us per call on the same params (min {same[1] * 1e6:.1f}), "
              f"{fresh[0] * 1e6:.1f} us with fm.replace each call (min {fresh[1] * 1e6:.1f})")


if __name__ == "__main__":
    main()
