"""The ``fmomr`` command line: ``fmomr simulate`` and the other subcommands.

Each subcommand lives in its own module with ``register(subparsers)`` and ``run(args)``.
A :class:`~fmomr_jax.config.ConfigError` (bad input) prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand modules, in --help order.
COMMANDS = ["simulate", "sweep", "tune", "figures", "bench"]


def _command_module(name):
    try:
        return importlib.import_module(f"fmomr_jax.commands.{name}")
    except ModuleNotFoundError as err:
        if err.name == f"fmomr_jax.commands.{name}":
            return None  # not shipped yet
        raise


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fmomr", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = _command_module(name)
        if module is not None:
            module.register(sub)
    return parser


def main(argv=None) -> int:
    from .config import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"fmomr {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
