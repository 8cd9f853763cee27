"""Example (b): the paper's h against the arctangent predefined-time function, same starts.

Runs ``both_loops.toml`` as written (g in both loops) and again with the paper's h (the file
without its [components] and [predefined_time] tables); the sweep's seed fixes the starts, so
run k starts from the same pose in both. Prints, per function, how often the bound held (with
the Clopper-Pearson bound on the violation probability) and the settling times per axis.
``fmomr compare`` (docs/compare.md) runs every law of the library this way, over scenarios.

    python examples/arctan/compare.py [--runs N]
"""

import argparse
import tomllib
from pathlib import Path

import numpy as np

from fmomr_jax.experiments import confidence
from fmomr_jax.experiments.sweep import sweep

HERE = Path(__file__).resolve().parent


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=None, help="runs per function (default: the file's)")
    args = parser.parse_args(argv)
    arctan = tomllib.loads((HERE / "both_loops.toml").read_text())
    paper = {k: v for k, v in arctan.items() if k not in ("components", "predefined_time")}
    rows = {}
    for name, data in (("paper h", paper), ("arctan g", arctan)):
        table = sweep(data, runs=args.runs, progress=False, plots=False, log=lambda line: None).table
        cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
        rows[name] = cols
        ok = cols["status"] == 0
        held = int(np.sum(cols["within_bound.all"] & ok))
        upper = confidence.violation_upper_bound(ok.size - held, ok.size)
        print(f"{name:9s}: bound held in {held} of {ok.size} runs (violation probability below "
              f"{confidence.format_probability(upper)} at 95 %); settling median / max [s]: "
              + ", ".join(f"{a} {np.nanmedian(cols[f'settling_time.{a}']):.3f} / {np.nanmax(cols[f'settling_time.{a}']):.3f}"
                          for a in ("x", "y", "theta")))
    same = all(np.array_equal(rows["paper h"][f"initial.pose.{c}"], rows["arctan g"][f"initial.pose.{c}"])
               for c in ("x", "y", "theta"))
    print(f"same starts in both: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
