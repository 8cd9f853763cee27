"""What the check "does the loop read it" costs (fmomr_jax.engine.reads), per structure.

Each repeat is a fresh process: load a preset, then time the first read_paths (the trace and
JAX's dead-code elimination) and a second one on new values (the cache look-up).

    python benchmarks/read_check_cost.py [--repeats 5] [--preset paper]
"""

import argparse
import json
import statistics
import subprocess
import sys

CHILD = r"""
import json, sys, time
import fmomr_jax as fm
from fmomr_jax.engine.reads import read_paths
cfg = fm.load_config(sys.argv[1])
p, s = cfg.params, cfg.settings
t = time.perf_counter(); read_paths(p, s); first = time.perf_counter() - t
q = fm.replace(p, **{"outer.T_y": 0.4})
t = time.perf_counter(); read_paths(q, s); again = time.perf_counter() - t
print(json.dumps({"first_s": first, "again_s": again}))
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--preset", default="paper")
    args = ap.parse_args()
    rows = [json.loads(subprocess.run([sys.executable, "-c", CHILD, args.preset], check=True, capture_output=True,
                                      text=True).stdout.strip().splitlines()[-1]) for _ in range(args.repeats)]
    for key in ("first_s", "again_s"):
        values = [r[key] for r in rows]
        print(f"{key}: median {statistics.median(values):.4f} s (min {min(values):.4f}, max {max(values):.4f}, "
              f"{len(values)} processes)")


if __name__ == "__main__":
    main()
