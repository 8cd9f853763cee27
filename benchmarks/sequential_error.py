"""The sequential test of ``fmomr verify`` on Bernoulli streams of known violation probability p.

For each p, ``--streams`` independent streams are fed to :func:`fmomr_jax.experiments.verify.decide`
(:func:`~fmomr_jax.experiments.verify.operating_characteristic`)
in looks of ``--chunk`` draws, up to ``--max-runs``: the share of each outcome and the median runs
a decided stream used, against the fixed-sample count ln(1/(1 - C)) / epsilon. At p = epsilon
both a certificate and a refutation are wrong, and each must stay below 1 - C; far from epsilon
the test should decide, and the runs show what looking costs.

    python benchmarks/sequential_error.py --epsilon 0.01 --streams 4000
"""

from __future__ import annotations

import argparse
import time

from fmomr_jax.experiments import confidence as C
from fmomr_jax.experiments.verify import operating_characteristic


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--epsilon", type=float, default=0.01)
    ap.add_argument("--confidence", type=float, default=0.95)
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--max-runs", type=int, default=20_000)
    ap.add_argument("--streams", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    eps, conf = args.epsilon, args.confidence
    print(f"epsilon {eps:g}, confidence {conf:g}, looks of {args.chunk}, at most {args.max_runs:,} runs, "
          f"{args.streams:,} streams per p; fixed-sample test: {C.runs_for(eps, conf):,} clean runs")
    print("| p | certified | refuted | undecided | median runs when decided |")
    print("|---|---|---|---|---|")
    t0 = time.perf_counter()
    for factor in (0.0, 0.25, 0.5, 1.0, 2.0, 4.0):
        share, runs = operating_characteristic(factor * eps, eps, conf, chunk=args.chunk, max_runs=args.max_runs,
                                               streams=args.streams, seed=args.seed)
        runs_text = f"{runs:,.0f}" if runs is not None else "-"
        print(f"| {factor:g} epsilon | {share['certified']:.4f} | {share['refuted']:.4f} | {share['undecided']:.4f} | "
              f"{runs_text} |")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
