"""``fmomr sweep FILE``: a Monte Carlo sweep of closed loops and its verdict on the bound."""

from __future__ import annotations

import sys


def register(sub):
    p = sub.add_parser("sweep", help="run a Monte Carlo sweep (sweeps/*.toml) and check the predefined bound")
    p.add_argument("file", metavar="FILE.toml", help="sweep file: a config plus a [sweep] table")
    p.add_argument("--runs", type=int, help="override sweep.runs")
    p.add_argument("--chunk", type=int, help="override sweep.chunk (runs per chunk file)")
    p.add_argument("--seed", type=int, help="override sweep.seed")
    p.add_argument("--out", metavar="DIR", help="write chunks, results.parquet, summary.json and plots here")
    p.add_argument("--resume", action="store_true", help="finish the interrupted sweep in --out")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one fixed config value, VALUE in TOML syntax (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--process-index", type=int, help="this process's share of chunks (job arrays; default jax's)")
    p.add_argument("--process-count", type=int, help="number of processes sharing --out (default jax's)")
    from ...experiments.executor import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import ConfigError
    from ...experiments.sweep import load_sweep  # validate before compiling anything

    if args.resume and not args.out:
        raise ConfigError("--resume needs --out DIR: allowed the directory of the interrupted sweep")
    if (args.process_index is None) != (args.process_count is None):
        raise ConfigError("--process-index and --process-count go together: allowed both or neither")
    count, index = args.process_count, args.process_index
    if count is not None and not (count >= 1 and 0 <= index < count):
        raise ConfigError(f"--process-index = {args.process_index} is out of range: allowed 0 <= index < "
                          f"--process-count = {args.process_count} (>= 1)")
    from ...experiments.executor import ExecutorError, check_available, from_arguments

    check_available(args.executor)
    if args.executor == "dask":
        if not args.out:
            raise ConfigError("--executor dask needs --out DIR: its workers write the chunks there "
                              "(a directory every worker can reach)")
        if count is not None:
            raise ConfigError("--process-index/--process-count split the chunks between job-array processes; "
                              "with --executor dask the scheduler does: allowed one or the other")
    spec = load_sweep(args.file, args.sets, args.runs, args.chunk, args.seed)

    from ...experiments.sweep import sweep
    from ...experiments.sweep_store import OutputError

    try:
        executor = from_arguments(args)  # connects before anything is written
    except ExecutorError as err:
        print(f"fmomr sweep: error: {err}", file=sys.stderr)
        return 1
    try:
        with executor:
            if executor.name != "local":
                print(executor.describe(), file=sys.stderr, flush=True)
            result = sweep(spec, out=args.out, resume=args.resume, progress=not args.no_progress,
                           process_index=args.process_index, process_count=args.process_count,
                           plots=not args.no_plots, executor=executor)
    except (OutputError, ExecutorError) as err:
        print(f"fmomr sweep: error: {err} (finished chunks are kept: rerun with --resume)", file=sys.stderr)
        return 1
    if result.summary is None:
        return 0
    s = result.summary
    t = s["timing"]
    for warning in s["warnings"]:
        print(f"warning: {warning}")
    rate = f"{t['run_steps_per_s']:.3g}" if t["run_steps_per_s"] else "n/a"
    print(f"{t['runs_computed']:,} runs computed in {t['wall_s']:.1f} s ({t['compile_s']:.1f} s compiling), "
          f"{rate} run-steps/s")
    if result.out is not None:
        print(f"wrote {result.out}/results.parquet, summary.json and plots")
    print(result.verdict)
    return 0
