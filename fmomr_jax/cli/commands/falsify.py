"""``fmomr falsify FILE``: search a set for the worst case of the predefined settling bound.

Writes ``evaluations.parquet`` (every point evaluated, with its method, budget spent and
margin), ``report.json``, ``search.json`` (the gradient's measured cost, timings, the machine,
each method's candidate re-simulated in float64), ``worst.toml`` (``fmomr simulate --config``
reproduces the worst case), ``budget.png``, ``worst_trajectory.png`` and ``worst_errors.png``
into ``--out``. The last line printed is the verdict.
"""

from __future__ import annotations

import sys


def register(sub):
    p = sub.add_parser("falsify", help="search for the start, disturbance or model error that breaks the bound",
                       description="Search the set in the file's [falsify] table for the worst case of the "
                                   "predefined settling bound, with every method at the same budget of "
                                   "closed-loop simulations. The margin is 0 on the boundary and negative "
                                   "when the bound is broken.")
    p.add_argument("file", metavar="FILE.toml", help="search file: a config plus a [falsify] table, e.g. "
                                                     "falsify/torque_limit.toml")
    p.add_argument("--budget", type=int, metavar="N", help="simulations per method (overrides falsify.budget)")
    p.add_argument("--methods", metavar="LIST", help="comma-separated methods among gradient, cmaes, sobol, lhs, "
                                                     "random (overrides falsify.methods)")
    p.add_argument("--seed", type=int, metavar="N", help="seed of every method's draws (overrides falsify.seed)")
    p.add_argument("--out", metavar="DIR", help="write the report, the evaluations, the worst case and plots here")
    p.add_argument("--resume", action="store_true", help="finish the interrupted search in --out, reusing the "
                                                         "methods it finished")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value, VALUE in TOML syntax (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    from ...experiments.executor import add_arguments

    add_arguments(p)  # the random screen and the sampling methods' chunks as Dask tasks
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import ConfigError
    from ...experiments.falsification import load_falsify  # validate before compiling anything

    if args.resume and not args.out:
        raise ConfigError("--resume needs --out DIR: allowed the directory of the interrupted search")
    if args.budget is not None and args.budget < 1:
        raise ConfigError(f"--budget = {args.budget} is out of range: allowed an integer >= 1")
    spec = load_falsify(args.file, args.sets, args.budget, args.methods, args.seed)
    from ...experiments.executor import ExecutorError, check_available, from_arguments

    check_available(args.executor)

    from ...experiments.falsification import falsify
    from ...experiments.sweep_store import OutputError

    try:
        with from_arguments(args) as executor:
            if executor.name != "local":
                print(executor.describe(), flush=True)
            result = falsify(spec, out=args.out, resume=args.resume, progress=not args.no_progress,
                             plots=not args.no_plots, executor=executor)
    except OutputError as err:
        print(f"fmomr falsify: error: {err} (finished methods are kept: rerun with --resume)", file=sys.stderr)
        return 1
    except ExecutorError as err:
        print(f"fmomr falsify: error: {err} (finished methods are kept: rerun with --resume)", file=sys.stderr)
        return 1
    s = result.search
    if s["gradient_cost"] is not None:
        how = "measured" if s["gradient_cost_measured"] else "from the file"
        print(f"one gradient evaluation costs {s['gradient_cost']:.3g} simulations ({how})")
    for name, m in result.report["methods"].items():
        first = m["budget_to_first_violation"]
        print(f"{name:>9}: best margin {m['best_margin']:.4g}, first violation "
              + (f"after {first:,.0f}" if first is not None else "none")
              + f", {m['evaluations']:,} points, {m['budget_spent']:,.0f} of {spec.budget:,} simulations")
    print(f"{sum(s['method_seconds'].values()):.1f} s searching, {s['compile_s']:.1f} s compiling")
    if result.out is not None:
        print(f"wrote {result.out}/report.json, evaluations.parquet, worst.toml and plots")
    print(result.verdict)
    return 0
