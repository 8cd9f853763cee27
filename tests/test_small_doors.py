"""The small doors of the command line and the docs: a mistyped option is named first with the
closest known one, a component module in the current directory is found (and the error names
every place looked in), and the package's docstrings build the API reference without a warning
in the docs extra alone (no section documents a parameter that griffe cannot see)."""

import argparse
import logging
import os
import sys
import textwrap
from pathlib import Path

import pytest

import fmomr_jax as fm
from fmomr_jax.cli.main import build_parser, main

REPO = Path(__file__).resolve().parents[1]


# --- a mistyped option ---------------------------------------------------------------------------


def commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def error_line(capsys, argv) -> str:
    """The one line ``fmomr ARGV`` writes to stderr, after checking it exits with status 2."""
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    return err[0]


def test_verify_names_the_mistyped_option_first_and_argparse_is_kept_otherwise(capsys):
    line = error_line(capsys, ["verify", "sweeps/settling_bound.toml", "--epsilonn", "0.01"])
    assert line == "fmomr verify: error: unrecognized option --epsilonn (did you mean --epsilon?)"
    # also with the file left out, and with a leftover option after a complete command line
    line = error_line(capsys, ["verify", "--epsilonn", "0.01"])
    assert line == "fmomr verify: error: unrecognized option --epsilonn (did you mean --epsilon?)"
    line = error_line(capsys, ["verify", "f.toml", "--epsilon", "0.01", "--no-progresss"])
    assert line == "fmomr verify: error: unrecognized option --no-progresss (did you mean --no-progress?)"
    # argparse otherwise: unique abbreviations, --opt=value, negative numbers, --version, --help
    parser = build_parser()
    args = parser.parse_args(["--no-c", "verify", "f.toml", "--eps", "0.01", "--conf=0.9", "--seed", "-3",
                              "--set", "a.b=-1"])
    assert (args.no_cache, args.epsilon, args.confidence, args.seed, args.sets) == (True, 0.01, 0.9, -3, ["a.b=-1"])
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.startswith("fmomr_jax ")
    with pytest.raises(SystemExit) as done:
        main(["verify", "--epsilonn", "0.01", "--help"])  # --help wins, as in argparse
    assert done.value.code == 0 and "--epsilon E" in capsys.readouterr().out
    # argparse's own messages, after its usage, for what is not an unknown option
    with pytest.raises(SystemExit) as done:
        main(["verify", "f.toml", "--e", "0.01"])
    assert done.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == \
        "fmomr verify: error: ambiguous option: --e could match --epsilon, --executor"
    with pytest.raises(SystemExit) as done:
        main(["verfy", "f.toml", "--epsilon", "0.01"])
    assert done.value.code == 2
    assert "argument command: invalid choice: 'verfy'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        main(["simulate", "extra"])
    assert done.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == "fmomr: error: unrecognized arguments: extra"


@pytest.mark.parametrize("command", list(commands()))
def test_every_command_names_a_mistyped_option_with_the_closest_one(command, capsys):
    options = [s for a in commands()[command]._actions for s in a.option_strings
               if s.startswith("--") and s != "--help"]
    option = max(options, key=len)
    typo = option + "x"  # no option's abbreviation
    line = error_line(capsys, [command, typo])
    assert line == f"fmomr {command}: error: unrecognized option {typo} (did you mean {option}?)"


def test_the_top_level_options_and_an_option_that_is_close_to_none(capsys):
    assert error_line(capsys, ["--no-cahce", "simulate"]) == \
        "fmomr: error: unrecognized option --no-cahce (did you mean --no-cache?)"
    assert error_line(capsys, ["--no-cahce"]) == "fmomr: error: unrecognized option --no-cahce (did you mean --no-cache?)"
    assert error_line(capsys, ["simulate", "--zzzzzz"]) == \
        "fmomr simulate: error: unrecognized option --zzzzzz (run 'fmomr simulate --help' for the options)"


# --- a component module in the current directory -----------------------------------------------------


LAW = textwrap.dedent('''
    from typing import Any

    import jax.numpy as jnp

    import fmomr_jax as fm


    @fm.component
    class Law(fm.PredefinedTimeFunction):
        """tanh(r/a), a user's g, here from {where}."""

        a: Any = fm.param(0.5, low=0.0)

        def g(self, r):
            return jnp.tanh(r / self.a)
''')


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """A current directory of its own, off sys.path (pytest's, and python -m's ''), and the test's
    modules forgotten afterwards."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", ".", str(work))])
    before = set(sys.modules)
    yield work
    for name in set(sys.modules) - before:
        if name.startswith("small_doors_"):
            del sys.modules[name]


def test_a_module_in_the_current_directory_is_found_after_the_search_path(elsewhere, tmp_path):
    (elsewhere / "small_doors_here.py").write_text(LAW.format(where="the current directory"))
    path = list(sys.path)
    cfg = fm.load_config("nominal", sets=["components.predefined_time=small_doors_here:Law"])
    assert type(cfg.params.predefined_time).__name__ == "Law"
    assert type(cfg.params.predefined_time).__module__ == "small_doors_here"
    assert sys.path == path  # for the import alone
    # a module of the same name in the configured search path (or on sys.path) comes first
    (elsewhere / "small_doors_both.py").write_text(LAW.format(where="the current directory"))
    configured = tmp_path / "configured"
    configured.mkdir()
    (configured / "small_doors_both.py").write_text(LAW.format(where="the search path"))
    cfg = fm.load_config("nominal", {"components": {"predefined_time": "small_doors_both:Law",
                                                    "search_path": [str(configured)]}})
    assert "the search path" in type(cfg.params.predefined_time).__doc__


def test_a_module_found_nowhere_names_every_place_looked_in(elsewhere):
    with pytest.raises(fm.ConfigError) as err:
        fm.load_config("nominal", sets=["components.predefined_time=small_doors_nowhere:Law"])
    assert str(err.value) == (
        "components.predefined_time = 'small_doors_nowhere:Law': no module named 'small_doors_nowhere' in the "
        f"config's directories (none), on sys.path or in the current directory ({os.getcwd()})")


def test_the_command_line_finds_it_too(elsewhere, capsys):
    (elsewhere / "small_doors_cli.py").write_text(LAW.format(where="the current directory"))
    # found, then refused for a value out of its range: the lookup ran, nothing compiled
    assert main(["simulate", "--set", "components.predefined_time=small_doors_cli:Law",
                 "--set", "predefined_time.a=-1"]) == 2
    err = capsys.readouterr().err
    assert "predefined_time.a = -1 is out of range" in err and "no module named" not in err


# --- the docs extra alone builds the API reference strictly -----------------------------------------


def test_no_docstring_documents_a_parameter_griffe_cannot_see(caplog):
    """mkdocstrings reads the package statically with griffe, which knows no ``@component``
    (``dataclass_transform``): a component's fields listed under ``Args:`` are parameters of no
    signature it sees, one warning each, and ``mkdocs build --strict`` fails on them. The options
    are mkdocs.yml's."""
    griffe = pytest.importorskip("griffe")  # the docs extra's
    package = griffe.load("fmomr_jax", search_paths=[str(REPO)], docstring_parser="google")

    def objects(obj):
        yield obj
        for member in obj.members.values():
            if not member.is_alias:
                yield from objects(member)

    with caplog.at_level(logging.WARNING, logger="griffe"):
        for obj in objects(package):
            if obj.docstring is not None:
                obj.docstring.parse("google", warn_missing_types=False, returns_multiple_items=False,
                                    returns_named_value=False)
    unknown = [r.getMessage() for r in caplog.records if "does not appear in the function signature" in r.getMessage()]
    assert not unknown, unknown
