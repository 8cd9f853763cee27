"""Where the first call's time goes: import, tracing and lowering, XLA compilation, the run.

One run of the paper preset, compiled ahead of time. Run it twice against the same cache to see
what the persistent compilation cache saves (docs/performance.md, "Compilation cache"):

    rm -rf /tmp/cc; for i in 1 2; do FMOMR_JAX_CACHE_DIR=/tmp/cc .venv/bin/python benchmarks/compile_time.py; done

(``env -u JAX_COMPILATION_CACHE_DIR`` first if that variable is set: a cache chosen for JAX wins.)
"""

import importlib
import time


def main():
    t0 = time.perf_counter()
    jax = importlib.import_module("jax")
    fm = importlib.import_module("fmomr_jax")  # the import is timed: it is part of every command
    t1 = time.perf_counter()
    cfg = fm.load_config("paper")
    lowered = fm.simulate.lower(cfg.params, cfg.settings)
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    jax.block_until_ready(compiled(cfg.params))
    t4 = time.perf_counter()
    print(f"import {t1 - t0:.2f} s, trace+lower {t2 - t1:.2f} s, compile {t3 - t2:.2f} s, run {t4 - t3:.2f} s "
          f"(cache: {fm.engine.cache.directory_in_use()})")


if __name__ == "__main__":
    main()
