"""The ``fmomr`` command line: ``fmomr simulate`` and the other subcommands.

Each subcommand lives in its own module with ``register(subparsers)`` and ``run(args)``.
A :class:`~fmomr_jax.config.ConfigError` (bad input) prints one line and exits with status 2, and so
does an option that the command does not know (:class:`Parser`: ``unrecognized option --epsilonn
(did you mean --epsilon?)``).
"""

from __future__ import annotations

import argparse
import difflib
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


class Parser(argparse.ArgumentParser):
    """argparse's parser, for ``fmomr`` and each of its commands, that names a mistyped option
    first: ``fmomr verify: error: unrecognized option --epsilonn (did you mean --epsilon?)``,
    one line and status 2, before any other complaint about the same command line (a required
    option then missing, an argument left over). The rest is argparse's: unique abbreviations,
    ``--opt=value``, ``--help``, ``--version``, its messages for every other mistake.
    """

    _arguments: list[str] = []  # the command line the parser is reading (its error() looks at it)

    def parse_known_args(self, args=None, namespace=None):
        self._arguments = list(sys.argv[1:] if args is None else args)
        namespace, extras = super().parse_known_args(self._arguments, namespace)
        self._refuse_unknown(extras)  # what a command leaves over is no one's: say so here
        return namespace, extras

    def error(self, message):
        self._refuse_unknown(self._own(self._arguments))
        super().error(message)

    def _own(self, args: list[str]) -> list[str]:
        """The arguments this parser reads itself: for one with commands, those before the
        command's name (or a mistyped name), the command's parser reading the rest."""
        if not any(isinstance(action, argparse._SubParsersAction) for action in self._actions):
            return args
        with_value = {s for action in self._actions if action.nargs != 0 for s in action.option_strings}
        i = 0
        while i < len(args) and args[i][:1] in tuple(self.prefix_chars):
            i += 2 if args[i] in with_value else 1  # an option, and the value it takes
        return args[:i]

    def _refuse_unknown(self, args: list[str]) -> None:
        """Exit with status 2 and one line if ``args`` hold an option this parser does not know."""
        known = [s for action in self._actions for s in action.option_strings]
        for arg in args:
            if arg == "--":
                return  # the rest are positional
            name = self._unknown(arg, known)
            if name is not None:
                close = self._closest(name, known)
                hint = f"did you mean {close}?" if close else f"run '{self.prog} --help' for the options"
                self.exit(2, f"{self.prog}: error: unrecognized option {name} ({hint})\n")

    def _closest(self, name: str, known: list[str]) -> str | None:
        """The known option closest to ``name``, compared without their dashes (which every
        option shares) by :func:`fmomr_jax.errors.did_you_mean`'s rule; None if none is close."""
        bare = {option.lstrip(self.prefix_chars): option for option in known}
        close = difflib.get_close_matches(name.lstrip(self.prefix_chars), list(bare), n=1, cutoff=0.5)
        return bare[close[0]] if close else None

    def _unknown(self, arg: str, known: list[str]) -> str | None:
        """``arg``'s option name if argparse reads it as an option that is not in ``known``;
        None for a known one (abbreviated, ``=value`` or a short one's value attached, as argparse
        takes them), a value (a number, a text with a space) or a positional."""
        if len(arg) < 2 or arg[0] not in self.prefix_chars or arg in known or " " in arg:
            return None
        try:
            float(arg)
            return None  # a negative number: a value
        except ValueError:
            pass
        name = arg.split("=", 1)[0] if "=" in arg else arg
        if name in known:
            return None
        if arg[1] in self.prefix_chars:
            if self.allow_abbrev and any(k.startswith(name) for k in known):
                return None  # an abbreviation (argparse itself refuses an ambiguous one)
        elif arg[:2] in known:
            return None  # a short option and its value or its neighbours, -n5 or -hv
        return name


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = Parser(prog="fmomr", description=DESCRIPTION, epilog=EPILOG,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"fmomr_jax {__version__}")
    cache = parser.add_mutually_exclusive_group()
    cache.add_argument("--cache-dir", metavar="DIR",
                       help="keep compiled programs in DIR (default: the user cache directory, or "
                            "$FMOMR_JAX_CACHE_DIR; a second run of the same job then skips compiling)")
    cache.add_argument("--no-cache", action="store_true", help="do not read or write compiled programs")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)  # each command's parser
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
