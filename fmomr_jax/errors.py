"""The error a user's bad input raises, and the hint it may carry.

Its own module so that every layer that checks input (config, presets, sweep and tuning
files) can raise it without importing the others.
"""

from __future__ import annotations

import difflib


class ConfigError(ValueError):
    """A config value is invalid; the message is one line naming field, value and allowed range."""


def did_you_mean(name, choices) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or nothing."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


class ComponentError(ConfigError, TypeError):
    """A component (a user's, by import path or from Python) breaks the loop's contract: a
    method missing, failing, or returning the wrong shape or dtype. One line naming the
    component, the method, what it returned and what was expected; raised while the loop is
    traced, before anything compiles. A :class:`ConfigError` (the command line's exit status 2)
    and a ``TypeError`` (what a wrong type is in Python)."""
