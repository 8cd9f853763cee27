"""mkdocs hooks of the docs site (mkdocs.yml ``hooks:``).

- The notebooks (``notebooks/*.ipynb``) and the changelog (``CHANGELOG.md``) live outside
  ``docs/``: :func:`on_files` adds them as files of the site, read where they are, so that
  mkdocs-jupyter renders the notebooks and the pages link ``notebooks/00_explore.ipynb`` and
  ``changelog.md``.
- The CLI reference (``docs/cli.md``) is written from the parser at build time:
  :func:`on_page_markdown` replaces its marker by ``fmomr --help`` and ``fmomr COMMAND --help``
  for every command, formatted at a fixed width so that the page does not depend on the terminal.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

try:
    from mkdocs.plugins import event_priority
except ImportError:  # the docs extra is not installed: site_files() still serves the link checker

    def event_priority(priority):
        return lambda hook: hook

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = ROOT / "notebooks"
CHANGELOG = ROOT / "CHANGELOG.md"
CLI_MARKER = "<!-- cli-reference -->"
HELP_COLUMNS = "80"  # argparse wraps help at $COLUMNS - 2


def site_files() -> dict[str, Path]:
    """The files of the site that live outside ``docs/``: the path a page links (relative to
    ``docs/``) -> the file in the repository. A page links ``notebooks/00_explore.ipynb`` and
    ``changelog.md`` (a link checker of the sources reads them through this)."""
    found = {f"notebooks/{notebook.name}": notebook for notebook in sorted(NOTEBOOKS.glob("*.ipynb"))}
    found["changelog.md"] = CHANGELOG
    return found


@event_priority(100)  # before mkdocs-jupyter's on_files, which wraps the notebooks
def on_files(files, config):
    """Add the notebooks as ``notebooks/NAME.ipynb`` and the changelog as ``changelog.md``."""
    from mkdocs.structure.files import File

    for uri, path in site_files().items():
        if path.suffix == ".ipynb":
            # A file of the repository root's tree, not a generated one: mkdocs-jupyter reads
            # a notebook from its source directory.
            files.append(File(uri, src_dir=str(ROOT), dest_dir=config.site_dir,
                              use_directory_urls=config.use_directory_urls))
        else:
            files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


def on_serve(server, config, builder):
    """``mkdocs serve`` rebuilds when a notebook, the changelog, the CLI or a docstring changes."""
    for path in (NOTEBOOKS, CHANGELOG, ROOT / "fmomr_jax"):
        server.watch(str(path))
    return server


def on_page_markdown(markdown: str, page, config, files) -> str:
    """Write the CLI reference in place of its marker (docs/cli.md)."""
    if CLI_MARKER not in markdown:
        return markdown
    return markdown.replace(CLI_MARKER, cli_reference())


def cli_reference() -> str:
    """``fmomr --help`` and ``fmomr COMMAND --help`` for every command, as Markdown sections."""
    from fmomr_jax.cli import build_parser

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_COLUMNS
    try:
        parser = build_parser()
        sections = [_section("fmomr", parser)]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                sections += [_section(f"fmomr {name}", sub) for name, sub in action.choices.items()]
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous
    return "\n".join(sections)


def _section(title: str, parser: argparse.ArgumentParser) -> str:
    help_text = parser.format_help().rstrip()
    return f'## `{title}`\n\n<div class="cli-help" markdown>\n\n```text\n{help_text}\n```\n\n</div>\n'

