"""Does the paper's loop assembled from components run as fast as the hand-wired one?

The same batch (nominal preset, B starts) through the built-in ``controller = "ptc"`` and through
``components.outer = "paper"``, ``components.inner = "paper"`` (fm.PaperOuter, fm.PaperInner)
with the same gains, compiled ahead, timed interleaved (median of ``repeats``), and compared
metric by metric (bitwise).

    .venv/bin/python benchmarks/components_speed.py [BATCH] [STEPS] [REPEATS]
"""

import dataclasses
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import fmomr_jax as fm
from fmomr_jax.batch import axes_key, simulate_batch_keyed
from fmomr_jax.devices import local_devices


def main(batch=4096, steps=300, repeats=7):
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={steps * 1e-3}"])
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-1, 1, batch), rng.uniform(0, 2, batch), rng.uniform(-0.5, 0.5, batch)])
    wired = fm.replace(cfg.params, **{"initial.pose": jnp.asarray(poses)})
    c = wired.controller
    parts = dataclasses.replace(
        wired, outer=fm.PaperOuter(c.T_x, c.T_y, c.T_theta, c.m_x, c.m_y, c.m_theta, c.sigma_x, c.sigma_y, c.sigma_theta),
        inner=fm.PaperInner(c.T_w, c.m_w, c.sigma_w, c.k_d))
    compiled, compile_s = {}, {}
    for name, p in (("hand-wired", wired), ("components", parts)):
        t0 = time.perf_counter()
        compiled[name] = simulate_batch_keyed.lower(p, cfg.settings, axes_key(p), local_devices()).compile()
        compile_s[name] = time.perf_counter() - t0
        jax.block_until_ready(compiled[name](p))
    times = {name: [] for name in compiled}
    outputs = {}
    for _ in range(repeats):
        for name, p in (("hand-wired", wired), ("components", parts)):
            t0 = time.perf_counter()
            outputs[name] = jax.block_until_ready(compiled[name](p))
            times[name].append(time.perf_counter() - t0)
    same = all(np.array_equal(np.asarray(outputs["hand-wired"].metrics[k]), np.asarray(outputs["components"].metrics[k]),
                              equal_nan=True) for k in outputs["hand-wired"].metrics)
    for name in compiled:
        median = statistics.median(times[name])
        print(f"{name:10s}: {batch * steps / median:.3g} run-steps/s (median of {repeats}), "
              f"trace+compile {compile_s[name]:.2f} s")
    print(f"metrics bitwise equal: {same}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:4]))
