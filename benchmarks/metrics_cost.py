"""The cost of a change to the per-run metrics, in one process: the loop compiled with this
checkout's ``engine/metrics.py`` and with another checkout's, timed interleaved.

Two processes (``compare_checkout.py``, once per checkout) see the machine's load change between
them; here both programs run side by side, so the ratio of their times is what the metrics
cost. The loop is the same but for ``metrics.init``, ``accumulate`` and ``finalize``:

    git archive f25a6d4 | tar -x -C /tmp/before
    python benchmarks/metrics_cost.py /tmp/before 4096 300

prints each program's throughput (median of 7 interleaved calls, compile excluded), the median
and the fastest call's ratio new/old, and the load average.
"""

import importlib.util
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import fmomr_jax as fm
from fmomr_jax.engine import closed_loop
from fmomr_jax.engine import metrics as new


def old_metrics(tree: str):
    """The other checkout's metrics module, as a submodule of this package (its relative imports)."""
    spec = importlib.util.spec_from_file_location("fmomr_jax.engine._old_metrics", f"{tree}/fmomr_jax/engine/metrics.py")
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "fmomr_jax.engine"
    spec.loader.exec_module(module)
    return module


def compiled(module, params, settings):
    """The batch of closed loops, traced with ``module``'s metrics functions, compiled."""
    saved = (new.init, new.accumulate, new.finalize)
    new.init, new.accumulate, new.finalize = module.init, module.accumulate, module.finalize
    try:
        axes = fm.batch_axes(params)
        loop = jax.vmap(lambda p: closed_loop.run_loop(p, settings)[0], in_axes=(axes,))
        return jax.jit(loop).lower(params).compile()
    finally:
        new.init, new.accumulate, new.finalize = saved


def main(tree: str, batch: int, steps: int) -> None:
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={steps * 1e-3}"])
    poses = np.asarray(jax.random.uniform(jax.random.key(0), (batch, 3), minval=-1.0, maxval=1.0))
    params = fm.replace(cfg.params, **{"initial.pose": jnp.asarray(poses)})
    programs = {"old": compiled(old_metrics(tree), params, cfg.settings), "new": compiled(new, params, cfg.settings)}
    times: dict[str, list[float]] = {name: [] for name in programs}
    for _ in range(7):
        for name, program in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(program(params))
            times[name].append(time.perf_counter() - t0)
    median = {name: statistics.median(v) for name, v in times.items()}
    rates = ", ".join(f"{name} {batch * steps / t:.3g} run-steps/s" for name, t in median.items())
    print(f"B={batch} steps={steps}: {rates}; new/old time: median {median['new'] / median['old']:.3f}, "
          f"fastest {min(times['new']) / min(times['old']):.3f}; load {' '.join(open('/proc/loadavg').read().split()[:3])}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
