"""``fmomr tune FILE``: gradient-based tuning of the gains named in the file's ``[tune]`` table.

Writes ``tuned.toml`` (an override file for ``fmomr simulate --config``), ``sweep_tuned.toml``
and ``sweep_initial.toml`` (``fmomr sweep`` files checking the tuned and the initial gains on
fresh start conditions), ``history.csv``, ``loss.png`` and ``report.json`` (hard-limit
metrics before and after, on the training and the held-out batch) into ``--out`` (default
``runs/tune-<file stem>``). ``--restarts`` and ``--rounds`` override ``[tune] restarts`` and ``rounds``.
``--executor dask`` runs the hard-limit verifications (held-out runs, fresh runs of each round,
before and after) as Dask tasks of ``--verify-chunk`` runs; the optimiser stays in this process.
"""

from __future__ import annotations

import sys
from pathlib import Path


def register(sub):
    p = sub.add_parser("tune", help="tune gains by gradient descent through the closed loop (optax)")
    p.add_argument("file", metavar="FILE", help="tuning file (TOML with a [tune] table), e.g. tuning/torque_limit.toml")
    p.add_argument("--steps", type=int, default=None, help="optimiser steps at most (overrides tune.steps)")
    p.add_argument("--restarts", type=int, default=None, metavar="N",
                   help="optimiser paths from perturbed starts, the best on the held-out runs kept (overrides tune.restarts)")
    p.add_argument("--rounds", type=int, default=None, metavar="K",
                   help="counterexample rounds: fresh runs that break the bound join the training batch (overrides tune.rounds)")
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/tune-<FILE stem>)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value, VALUE in TOML syntax (repeatable)")
    from ...experiments.executor import add_arguments
    from ...experiments.tune_verify import VERIFY_CHUNK

    add_arguments(p)  # the hard-limit verifications run there; the optimiser runs here
    p.add_argument("--verify-chunk", type=int, default=VERIFY_CHUNK, metavar="N",
                   help=f"with --executor dask: runs per verification task (default {VERIFY_CHUNK})")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses

    from ...config import ConfigError
    from ...experiments.tune_outputs import write_outputs
    from ...experiments.tune_spec import load_tuning_file
    from ...experiments.tuning import tune, with_sets

    cfg, spec, overrides = load_tuning_file(args.file, args.sets)
    if args.steps is not None:
        if args.steps < 1:
            raise ConfigError(f"--steps = {args.steps} is out of range: allowed an integer >= 1")
        spec = dataclasses.replace(spec, steps=args.steps)
    for name in ("restarts", "rounds"):
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                raise ConfigError(f"--{name} = {value} is out of range: allowed an integer >= 1")
            spec = dataclasses.replace(spec, **{name: value})
    overrides = with_sets(overrides, args.sets)  # keep --set overrides in tuned.toml too
    out = Path(args.out) if args.out else Path("runs") / f"tune-{Path(args.file).stem}"
    if args.verify_chunk < 1:
        raise ConfigError(f"--verify-chunk = {args.verify_chunk} is out of range: allowed an integer >= 1")
    from ...experiments.executor import ExecutorError, check_available, from_arguments

    check_available(args.executor)
    print(f"tuning {', '.join(spec.fields)} over {spec.train_runs} runs x {cfg.settings.t_final:g} s "
          f"({spec.optimizer}, lr {spec.learning_rate:g}, at most {spec.steps} steps"
          + (f", {spec.restarts} paths" if spec.restarts > 1 else "")
          + (f", up to {spec.rounds} counterexample rounds" if spec.rounds > 1 else "") + ")")
    try:
        with from_arguments(args) as executor:
            if executor.name != "local":
                print(executor.describe(), flush=True)
            result = tune(cfg, spec, log=lambda line: print(line, flush=True), executor=executor,
                          verify_chunk_runs=args.verify_chunk)
    except ExecutorError as err:
        print(f"fmomr tune: error: {err}", file=sys.stderr)
        return 1
    files = write_outputs(result, overrides, out, source=str(args.file), spec=spec)
    report = result.report
    best = "objective at the kept step" if spec.select_every else "best objective"
    print(f"stopped: {result.stopped}; {best} {report['objective']['best']:.6g} "
          f"(initial {report['objective']['initial']:.6g})")
    kept = report["kept_start"]
    for j, path in enumerate(report.get("paths", [])):
        on = "held_out" if "held_out" in path else "train"
        chosen = j == report["chosen_path"] and not kept
        where = (f" at step {path['selected_step']} (lowest {path['lowest']:.6g} at step {path['lowest_step']})"
                 if "selected_step" in path else "")
        print(f"   path {j}: {'objective' if where else 'best objective'} {path['best_objective']:.6g}{where}, {on} "
              f"within the bound {path[on]['within_bound_all_axes']:.1%}" + ("  <- chosen" if chosen else ""))
    if kept:
        print("   kept: the last round's start, which holds the bound in more verification runs than every path")
    for batch in ("train", "held_out"):
        if batch in report["after"]:
            before = report["before"][batch]["within_bound_all_axes"]
            after = report["after"][batch]["within_bound_all_axes"]
            runs = report["after"][batch]["runs"]
            print(f"{batch:>9}: within the bound on every axis (hard limits) {before:.1%} -> {after:.1%} of {runs} runs")
    print(f"wrote {out}/" + ", ".join(files))
    return 0
