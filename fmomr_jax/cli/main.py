"""The ``fmomr`` command line: ``fmomr simulate`` and the other subcommands.

Each subcommand lives in its own module with ``register(subparsers)`` and ``run(args)``.
A :class:`~fmomr_jax.config.ConfigError` (bad input) prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand modules, in --help order.
COMMANDS = ["simulate", "sweep", "verify", "tune", "falsify", "compare", "figures", "bench"]


def _command_module(name):
    try:
        return importlib.import_module(f"fmomr_jax.cli.commands.{name}")
    except ModuleNotFoundError as err:
        if err.name == f"fmomr_jax.cli.commands.{name}":
            return None  # not shipped yet
        raise


DESCRIPTION = ("Simulate, sweep, verify, tune, falsify, compare and benchmark the closed loop of Qin et al. (2023): a "
               "Mecanum-wheeled robot under predefined-time fuzzy neural network control.")
EPILOG = """exit status: 0 done (a verdict that the bound did not hold is a result, not a failure;
  fmomr verify: certified);
1 the job could not finish (an output that cannot be written, a Dask scheduler that cannot be
  reached or a cluster that lost its work: finished chunks are kept);
2 bad input (one line naming the field, the value and the allowed range), including an option
  whose optional dependency is not installed (--executor dask without 'fmomr_jax[dask]');
3 fmomr verify: refuted (a counterexample, worst_run.toml in --out);
4 fmomr verify: undecided after --max-runs runs.
Run 'fmomr COMMAND --help' for a command's options."""


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(prog="fmomr", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"fmomr_jax {__version__}")
    cache = parser.add_mutually_exclusive_group()
    cache.add_argument("--cache-dir", metavar="DIR",
                       help="keep compiled programs in DIR (default: the user cache directory, or "
                            "$FMOMR_JAX_CACHE_DIR; a second run of the same job then skips compiling)")
    cache.add_argument("--no-cache", action="store_true", help="do not read or write compiled programs")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = _command_module(name)
        if module is not None:
            module.register(sub)
    return parser


def main(argv=None) -> int:
    from ..engine.cache import configure
    from ..errors import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.no_cache:
        configure(enabled=False)
    elif args.cache_dir:
        configure(args.cache_dir)
    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"fmomr {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
