"""The cost per step of each registered predefined-time law in the robot loop, in one process.

Each law runs the noise-free ``nominal`` loop (both loops: the outer law on x, y, theta and the
wheel loop) from ``batch`` random starts for ``steps`` samples of 1 ms, compiled once; the
figure is lane-steps per second (runs x steps / wall time), the median of ``repeats`` calls
with compilation excluded, the laws interleaved so that a change of load moves all of them.
``fixed_time_sup (bisection)`` is the same law with g^-1 by the 64-step bisection of
:func:`fmomr_jax.model.predefined_time.numeric_inverse` instead of its Newton inverse, so the
two lines show what the closed-form-free inverse costs:

    python benchmarks/law_cost.py 512 300 5              # every law
    python benchmarks/law_cost.py 512 300 5 paper fixed_time   # some (paper always runs: the unit)
"""

import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import fmomr_jax as fm
from fmomr_jax.engine import closed_loop
from fmomr_jax.model import components, laws
from fmomr_jax.model.predefined_time import (
    PREDEFINED_TIME_FUNCTIONS,
    numeric_inverse,
    register_predefined_time_function,
)


@components.component
class BisectedFixedTimeSup(laws.FixedTimeSupFunction):
    """fixed_time_sup with the generic bisection inverse, for the comparison only."""

    def g_inverse(self, y):
        return numeric_inverse(self.g, y)


def compiled(name, batch, steps):
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={steps * 1e-3}", f"components.predefined_time={name}"])
    poses = np.asarray(jax.random.uniform(jax.random.key(0), (batch, 3), minval=-1.0, maxval=1.0))
    params = fm.replace(cfg.params, **{"initial.pose": jnp.asarray(poses)})
    axes = fm.batch_axes(params)
    loop = jax.vmap(lambda p: closed_loop.run_loop(p, cfg.settings)[0], in_axes=(axes,))
    t0 = time.perf_counter()
    program = jax.jit(loop).lower(params).compile()
    return program, params, time.perf_counter() - t0


def main(batch: int, steps: int, repeats: int, only: list[str]) -> None:
    register_predefined_time_function("fixed_time_sup_bisection", BisectedFixedTimeSup)
    names = [n for n in PREDEFINED_TIME_FUNCTIONS if n != "fixed_time_sup_bisection"] + ["fixed_time_sup_bisection"]
    if only:
        names = [n for n in names if n in only or n == "paper"]
    programs = {}
    for name in names:
        programs[name] = compiled(name, batch, steps)
        print(f"compiled {name} in {programs[name][2]:.1f} s", file=sys.stderr, flush=True)
    times: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeats):
        for name, (program, params, _) in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(program(params))
            times[name].append(time.perf_counter() - t0)
    paper = statistics.median(times["paper"])
    print(f"{batch} runs x {steps} steps, median of {repeats}, jax {jax.__version__}, {jax.devices()[0].platform}, "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"{'law':<28} {'lane-steps/s':>13} {'x paper':>8} {'compile s':>10}")
    for name in names:
        median = statistics.median(times[name])
        label = "fixed_time_sup (bisection)" if name == "fixed_time_sup_bisection" else name
        print(f"{label:<28} {batch * steps / median:>13.3g} {median / paper:>8.1f} {programs[name][2]:>10.1f}")


if __name__ == "__main__":
    sizes = [int(a) for a in sys.argv[1:4]] or [512, 300, 5]
    main(*sizes, sys.argv[4:])
