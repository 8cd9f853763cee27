"""Is the lowest loss the most runs within the bound? Each path of a tuning, step by step.

Reads the ``history_path<j>.csv`` (or ``history.csv``) files that ``fmomr tune FILE --out DIR``
wrote, and verifies the gains of every ``--every``-th step, and of each path's last step, with
the hard limits on two batches: the tuning's held-out runs (as ``tune`` draws them) and the
verification sweep's fresh runs (``sweep_tuned.toml``: seed + 1, ``--runs`` runs over
``--t-final`` seconds). One line per verified step: the path, the step, its training loss and
the two shares within the bound. It prints, per path, the step of the lowest loss and the step
best on the held-out runs, both among the steps it verified.

    .venv/bin/python benchmarks/tune_along_path.py DIR [--file tuning/torque_limit.toml]
        [--every 10] [--runs 1024] [--t-final 10]
"""

import argparse
import csv
from pathlib import Path

import numpy as np

from fmomr_jax.experiments import distributions
from fmomr_jax.experiments.tune_spec import load_tuning_file
from fmomr_jax.experiments.tune_verify import verification_metrics, within_all_axes
from fmomr_jax.experiments.tuning import draw_batches

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", help="the --out folder of fmomr tune")
    parser.add_argument("--file", default=str(ROOT / "tuning/torque_limit.toml"), help="the tuning file it ran")
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--runs", type=int, default=1024)
    parser.add_argument("--t-final", type=float, default=10.0)
    args = parser.parse_args(argv)

    cfg, spec, _ = load_tuning_file(args.file)
    long_cfg, _, _ = load_tuning_file(args.file, sets=[f"settings.t_final={args.t_final!r}"])
    _, held_out = draw_batches(cfg, spec)
    params, long_params = cfg.params, long_cfg.params  # built once, not per verification
    fresh = distributions.sample(distributions.parse_vary(spec.vary, cfg.data), args.runs, spec.seed + 1, 0)
    files = sorted(Path(args.dir).glob("history_path*.csv")) or [Path(args.dir) / "history.csv"]
    print(f"{args.file}: held-out {spec.held_out_runs} runs x {cfg.settings.t_final:g} s; "
          f"fresh {args.runs} runs x {args.t_final:g} s (seed {spec.seed + 1}); hard limits")
    print(f"{'file':<20} {'step':>5} {'loss':>9} {'held-out':>9} {'fresh':>7}")
    for f in files:
        rows = list(csv.DictReader(f.open()))
        picked = rows[::args.every] + ([rows[-1]] if (len(rows) - 1) % args.every else [])
        seen = []
        for r in picked:
            values = {p: float(r[p]) for p in spec.fields}
            held = float(within_all_axes(verification_metrics(cfg, values, held_out, params=params)).mean())
            far = float(within_all_axes(verification_metrics(long_cfg, values, fresh, params=long_params)).mean())
            seen.append((int(r["step"]), float(r["loss"]), held, far))
            print(f"{f.name:<20} {r['step']:>5} {float(r['loss']):>9.5g} {held:>9.1%} {far:>7.1%}", flush=True)
        finite = [s for s in seen if np.isfinite(s[1])]
        if finite:
            low = min(finite, key=lambda s: s[1])
            top = min(finite, key=lambda s: (-s[2], s[1]))
            print(f"{f.name}: of these steps, lowest loss at step {low[0]} (held-out {low[2]:.1%}, fresh {low[3]:.1%}); best held-out "
                  f"at step {top[0]} (held-out {top[2]:.1%}, fresh {top[3]:.1%})")


if __name__ == "__main__":
    main()
