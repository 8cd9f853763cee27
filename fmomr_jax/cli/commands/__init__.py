"""Subcommands of the ``fmomr`` CLI, one module each (``register`` + ``run``)."""


def add_config_arguments(parser):
    """The config options every command that builds a closed loop shares."""
    parser.add_argument("--preset", choices=["paper", "nominal"], default=None,
                        help="base preset (default: the file's `preset`, else paper)")
    parser.add_argument("--config", metavar="FILE.toml", help="TOML overrides; may name a base `preset`")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one value, VALUE in TOML syntax (repeatable)")
