"""Every public name of ``fmomr_jax`` has a docstring, and every public function documents each
of its arguments in an ``Args:`` section (Google style, which the API reference renders)."""

import inspect
import re

import pytest

import fmomr_jax as fm

PUBLIC = [name for name in fm.__all__ if inspect.isfunction(getattr(fm, name)) or inspect.isclass(getattr(fm, name))]


def documented_args(doc: str) -> set[str]:
    """The names listed in a Google-style ``Args:`` section of ``doc``."""
    section = re.search(r"^Args:\n((?:[ \t]+.*\n?|\n)*)", doc, re.M)
    if not section:
        return set()
    return {name.lstrip("*") for name in re.findall(r"^[ \t]{2,}(\*{0,2}\w+)(?: \(.*?\))?:", section.group(1), re.M)}


def test_documented_args_reads_a_google_section():
    doc = "Run it.\n\nArgs:\n  params: the params.\n  settings (Settings): static.\n    More text.\n\nReturns:\n  x: y.\n"
    assert documented_args(doc) == {"params", "settings"}
    assert documented_args("No section.") == set()


@pytest.mark.parametrize("name", PUBLIC)
def test_a_public_name_is_documented(name):
    obj = getattr(fm, name)
    doc = inspect.getdoc(obj)
    assert doc and doc.strip(), f"fmomr_jax.{name} has no docstring"
    if inspect.isfunction(obj):
        parameters = inspect.signature(obj).parameters.values()
        named = [p.name for p in parameters if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
                 and not p.name.startswith("_")]
        missing = [p for p in named if p not in documented_args(doc)]
        assert not missing, f"fmomr_jax.{name}: its docstring's Args section lacks {missing}"
