"""``fmomr verify FILE``: sample a sweep's distribution until the violation probability is
settled: certified below epsilon, refuted, or undecided (docs/sweeps.md, "What a verdict means")."""

from __future__ import annotations

import sys

EXIT = """exit status: 0 certified (the violation probability is below --epsilon at --confidence);
3 refuted (a counterexample is found: worst_run.toml in --out); 4 undecided after --max-runs;
1 the job could not finish (an output that cannot be written, a lost cluster); 2 bad input."""


def register(sub):
    import argparse
    import textwrap

    p = sub.add_parser(
        "verify", help="certify or refute the bound: sample until the violation probability is settled",
        description=textwrap.fill(
                    "Draw runs of the sweep file's distribution chunk after chunk (its [sweep.vary] and seed) "
                    "and stop as soon as the violation probability is settled at the confidence asked: certified "
                    "below --epsilon, refuted above it, or undecided after --max-runs. The test is sequential: its "
                    "error stays below 1 - confidence however many chunks it looks at (alpha spending over the "
                    "looks, Clopper-Pearson bounds).", 78, break_on_hyphens=False),
        epilog=EXIT, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE.toml", help="sweep file: a config plus a [sweep] table whose [sweep.vary] "
                                                     "draws at random")
    p.add_argument("--epsilon", type=float, required=True, metavar="E",
                   help="the violation probability to certify below, 0 <= E < 1 (0: refute at the first violation)")
    p.add_argument("--confidence", type=float, default=0.95, metavar="C", help="confidence, 0 < C < 1 (default 0.95)")
    p.add_argument("--max-runs", type=int, metavar="N", help="runs at most before 'undecided' (default: the file's "
                                                             "sweep.runs)")
    p.add_argument("--chunk", type=int, metavar="N", help="runs between two looks (default: the file's sweep.chunk)")
    p.add_argument("--seed", type=int, help="override sweep.seed")
    p.add_argument("--falsify", type=int, metavar="BUDGET", help="also search the same set for its worst case with "
                                                                  "the falsifier, BUDGET simulations per method")
    p.add_argument("--falsify-methods", metavar="LIST", help="the falsifier's methods, comma-separated (default: "
                                                              "its own, gradient,cmaes,sobol,random)")
    p.add_argument("--out", metavar="DIR", help="write the chunks, verify.json and the counterexample here")
    p.add_argument("--resume", action="store_true", help="finish the interrupted verification in --out")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one fixed config value, VALUE in TOML syntax (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from ...experiments.executor import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import ConfigError
    from ...experiments.verify import load_verify  # validate before compiling anything

    if args.resume and not args.out:
        raise ConfigError("--resume needs --out DIR: allowed the directory of the interrupted verification")
    spec = load_verify(args.file, epsilon=args.epsilon, confidence=args.confidence, max_runs=args.max_runs,
                       chunk=args.chunk, seed=args.seed, sets=args.sets, falsify_budget=args.falsify,
                       falsify_methods=args.falsify_methods)
    from ...experiments.executor import ExecutorError, check_available, from_arguments

    check_available(args.executor)
    if args.executor == "dask" and not args.out:
        raise ConfigError("--executor dask needs --out DIR: its workers write the chunks there "
                          "(a directory every worker can reach)")
    from ...experiments.sweep_store import OutputError
    from ...experiments.verify import verify

    try:
        with from_arguments(args) as executor:
            if executor.name != "local":
                print(executor.describe(), file=sys.stderr, flush=True)
            result = verify(spec, out=args.out, resume=args.resume, progress=not args.no_progress, executor=executor)
    except (OutputError, ExecutorError) as err:
        print(f"fmomr verify: error: {err} (finished chunks are kept: rerun with --resume)", file=sys.stderr)
        return 1
    t = result.report["timing"]
    looks = len(result.report["looks"])
    print(f"{result.runs:,} runs in {looks} look{'s' if looks > 1 else ''}, {t['wall_s']:.1f} s "
          f"({t['compile_s']:.1f} s compiling)")
    if result.out is not None:
        print(f"wrote {result.out}/verify.json" + (", worst_run.toml" if result.outcome == "refuted" else ""))
    print(result.line)
    return result.exit_status
