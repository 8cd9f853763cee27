"""``fmomr compare FILE``: every law at the same T over standard scenarios, in one table.

Writes ``table.md``, ``table.csv``, ``heatmap.png``, ``settling_vs_e0/LAW.png`` and
``compare.json`` into ``--out`` (each cell's sweep and search under ``cells/``, for
``--resume``); without ``--out`` prints the table. The last line printed names the law that
holds its bound in the most scenarios.
"""

from __future__ import annotations

import sys


def register(sub):
    p = sub.add_parser("compare", help="compare predefined-time laws across scenarios (compare/laws.toml)",
                       description="Run every law of the file's [compare.laws] in every scenario of its "
                                   "[compare.scenarios]: a Monte Carlo sweep and a falsifier search per "
                                   "law and scenario, with the same starts for every law. Reports the share "
                                   "of runs within the bound, settling time over T, the worst case found, "
                                   "torque, chattering and the noise floor; the last line names the law "
                                   "that holds its bound in the most scenarios.")
    p.add_argument("file", metavar="FILE.toml", help="compare file: a config plus a [compare] table, e.g. "
                                                     "compare/laws.toml")
    p.add_argument("--runs", type=int, help="override compare.runs (runs per law and scenario)")
    p.add_argument("--chunk", type=int, help="override compare.chunk (runs per chunk file)")
    p.add_argument("--seed", type=int, help="override compare.seed")
    p.add_argument("--out", metavar="DIR", help="write the tables, figures, compare.json and every cell's runs here")
    p.add_argument("--resume", action="store_true", help="finish the interrupted comparison in --out")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value in every law and scenario, VALUE in TOML syntax (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    from ...experiments.executor import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import ConfigError
    from ...experiments.compare import load_compare  # validate before compiling anything

    if args.resume and not args.out:
        raise ConfigError("--resume needs --out DIR: allowed the directory of the interrupted comparison")
    from ...experiments.executor import ExecutorError, check_available, from_arguments

    check_available(args.executor)
    if args.executor == "dask" and not args.out:
        raise ConfigError("--executor dask needs --out DIR: its workers write the chunks there "
                          "(a directory every worker can reach)")
    spec = load_compare(args.file, args.sets, args.runs, args.seed, args.chunk)

    from ...experiments.compare import compare
    from ...experiments.sweep_store import OutputError

    try:
        executor = from_arguments(args)  # connects before anything is written
    except ExecutorError as err:
        print(f"fmomr compare: error: {err}", file=sys.stderr)
        return 1
    try:
        with executor:
            if executor.name != "local":
                print(executor.describe(), file=sys.stderr, flush=True)
            result = compare(spec, out=args.out, resume=args.resume, progress=not args.no_progress,
                             plots=not args.no_plots, executor=executor)
    except (OutputError, ExecutorError) as err:
        print(f"fmomr compare: error: {err} (finished cells are kept: rerun with --resume)", file=sys.stderr)
        return 1
    t = result.summary["timing"]
    print(f"{len(spec.cells())} cells ({t['cells_computed']} computed, {t['cells_reused']} reused) in "
          f"{t['wall_s']:.1f} s, {t['compilations']} compilations ({t['compile_s']:.1f} s compiling)")
    if result.out is not None:
        print(f"wrote {result.out}/table.md, table.csv, compare.json" + ("" if args.no_plots else " and plots"))
    else:
        print(result.table.rsplit("\n", 2)[0])  # the table without its last line, printed below
    print(result.verdict)
    return 0
