"""The command line: ``fmomr`` (:mod:`~fmomr_jax.cli.main`) and its subcommands
(:mod:`fmomr_jax.cli.commands`)."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
