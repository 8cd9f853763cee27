"""A griffe extension (mkdocs.yml, mkdocstrings' ``extensions``): the package's docstrings for the site.

Two things, done once the package is loaded:

- **Sphinx roles as links.** The docstrings cite other objects the way ``help()`` reads well,
  with Sphinx's roles (``:func:`~fmomr_jax.simulate```, ``:class:`Params```,
  ``:mod:`fmomr_jax.engine.programs```). Markdown has no such roles, so each one becomes a
  cross-reference for mkdocs-autorefs: a link where the object has a heading on the site, its
  name as code where it has none (an internal module). The name is resolved as Python would from
  where the docstring is (its class, its module, the module's imports). A name that resolves to
  nothing in ``fmomr_jax`` is a warning, which fails the strict build, so that a renamed object
  cannot leave a dead reference behind. A ``~`` before the name shows its last part only, as in
  Sphinx; a dotted name of another package (``distributed.Client``) is shown as code.
- **A component's fields.** A field declared with ``param(...)`` or ``static(...)``
  (:mod:`fmomr_jax.model.components`) carries its description, unit, range and default in the
  call; the field's docstring on the site is written from them, so that it cannot drift from
  what the config checks.
"""

from __future__ import annotations

import ast
import html
import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:func|meth|class|mod|attr|data|obj|exc):`(?P<tilde>~?)(?P<name>[\w.]+)(?:\(\))?`")
PACKAGE = "fmomr_jax"

logger = griffe.logger


class FmomrDocstrings(griffe.Extension):
    """Rewrite the roles of every docstring of the package and describe its components' fields."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.name != PACKAGE:
            return
        for obj in _objects(pkg):
            if obj.is_attribute and obj.docstring is None:
                text = _field_docstring(obj)  # type: ignore[arg-type]
                if text:
                    obj.docstring = griffe.Docstring(text, parent=obj)
            if obj.docstring is not None and ":" in obj.docstring.value:
                obj.docstring.value = ROLE.sub(lambda match, obj=obj: _reference(match, obj, loader),
                                               obj.docstring.value)


def _objects(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _objects(member)  # type: ignore[arg-type]


# -- roles ------------------------------------------------------------------------------------


def _reference(match: re.Match, obj: griffe.Object, loader: griffe.GriffeLoader) -> str:
    name = match["name"]
    shown = name.rsplit(".", 1)[-1] if match["tilde"] else name
    path = _resolve(name, obj, loader)
    if path is None:
        where = f"{obj.relative_filepath}:{obj.docstring.lineno if obj.docstring else '?'}"
        logger.warning("%s: %s names no object of %s", where, match[0], PACKAGE)
        return f"`{shown}`"
    if not path.startswith(f"{PACKAGE}.") and path != PACKAGE:
        return f"`{shown}`"  # another package's (numpy, jax): its name as code
    return f'<autoref identifier="{html.escape(path)}" optional><code>{html.escape(shown)}</code></autoref>'


def _resolve(name: str, obj: griffe.Object, loader: griffe.GriffeLoader) -> str | None:
    """The path of what ``name`` names from ``obj``'s scope (another package's path as it is
    imported), or None when it names nothing."""
    head, _, rest = name.partition(".")
    if head == PACKAGE:
        path = name
    else:
        try:
            first = obj.resolve(head)
        except griffe.NameResolutionError:
            return name if rest else None  # a dotted name of another package (distributed.Client)
        path = f"{first}.{rest}" if rest else first
    if not path.startswith(f"{PACKAGE}.") and path != PACKAGE:
        return path
    try:
        target = loader.modules_collection[path]
        return target.final_target.path if target.is_alias else target.path
    except (KeyError, ValueError, griffe.AliasResolutionError):
        return None


# -- component fields -------------------------------------------------------------------------


def _field_docstring(attribute: griffe.Attribute) -> str:
    """The docstring of a ``param(...)`` or ``static(...)`` field, from the call's arguments;
    "" for any other attribute."""
    call = attribute.value
    if not isinstance(call, griffe.ExprCall) or str(call.function).rsplit(".", 1)[-1] not in ("param", "static"):
        return ""
    positional = [a for a in call.arguments if not isinstance(a, griffe.ExprKeyword)]
    keywords = {a.name: a.value for a in call.arguments if isinstance(a, griffe.ExprKeyword)}
    default = keywords.get("default", positional[0] if positional else None)
    doc = _literal(keywords.get("doc")) or ""
    parts = [doc[:1].upper() + doc[1:]] if doc else []
    if str(call.function).endswith("static"):
        parts.append("Static: a change compiles the loop once more")
    else:
        unit = _literal(keywords.get("unit"))
        if unit:
            parts.append(f"Unit: {unit}")
        name = attribute.name
        low, high = keywords.get("low"), keywords.get("high")
        less = {False: "<=", True: "<"}
        bounds = []
        if low is not None:
            bounds.append(f"{low} {less[_literal(keywords.get('low_open'), True)]} ")
        bounds.append(name)
        if high is not None:
            bounds.append(f" {less[_literal(keywords.get('high_open'), True)]} {high}")
        if low is not None or high is not None:
            parts.append(f"Range: `{''.join(bounds)}`")
        if _literal(keywords.get("above_dt"), False):
            parts.append("Longer than the sample time `settings.dt`")
        size = _literal(keywords.get("size"), 0)
        if size:
            parts.append(f"A vector of {size} (a config may give one number for all)")
        if _literal(keywords.get("rules"), False):
            parts.append("A (K, 4) rule base: K numbers shared by the four inputs, or K rows of 4")
    parts.append(f"Default: `{default}`" if default is not None else "No default: the config gives it")
    return ". ".join(parts) + "."


def _literal(value, otherwise: Any = None):
    if value is None:
        return otherwise
    try:
        return ast.literal_eval(str(value))
    except (ValueError, SyntaxError):
        return otherwise
