"""Subcommands of the ``fmomr`` CLI, one module each (``register`` + ``run``)."""


def add_config_arguments(parser, preset_default: str = "the file's `preset`, else paper"):
    """The config options every command that builds a closed loop shares.

    Args:
      parser: the subcommand's ``argparse`` parser.
      preset_default: what ``--preset`` defaults to, in words for its help (the command applies it).
    """
    parser.add_argument("--preset", choices=["paper", "nominal"], default=None,
                        help=f"base preset (default: {preset_default})")
    parser.add_argument("--config", metavar="FILE.toml", help="TOML overrides; may name a base `preset`")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one value, VALUE in TOML syntax (repeatable)")
