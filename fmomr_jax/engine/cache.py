"""JAX's persistent compilation cache, on by default.

Compiling the closed loop takes 3-5 s; without a cache every ``fmomr simulate``, ``sweep`` or
``tune`` and every new Python process pays it again. ``import fmomr_jax`` therefore points JAX's
persistent compilation cache at a directory of the user's (the platform's convention, through
platformdirs: ``~/.cache/fmomr_jax/jax`` on Linux, ``~/Library/Caches/fmomr_jax/jax`` on macOS,
``%LOCALAPPDATA%\\fmomr_jax\\Cache\\jax`` on Windows), unless:

- the user chose a cache for JAX already (``JAX_COMPILATION_CACHE_DIR``, or
  ``jax.config.update("jax_compilation_cache_dir", ...)`` before the import): kept as it is;
- ``FMOMR_JAX_CACHE_DIR`` names another directory, or is ``off`` (also ``0``, ``none``,
  ``false``, empty) to leave the cache off;
- the directory cannot be created or written: a warning, and no cache (everything still runs).

The command line has ``--cache-dir DIR`` and ``--no-cache`` for the same (:func:`configure`).
Entries are keyed by JAX on the compiled program, the JAX version and the backend, so a stale
entry is never used for another program; delete the directory to reclaim the space.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

ENV = "FMOMR_JAX_CACHE_DIR"
OFF = ("off", "0", "none", "false", "")
# The loop compiles in seconds; smaller programs (the tests' helpers, tiny jits) are not worth a file.
MIN_COMPILE_SECONDS = 1.0


def default_directory() -> Path:
    """The platform's user cache directory for fmomr_jax, ``jax`` inside it."""
    import platformdirs

    return Path(platformdirs.user_cache_dir("fmomr_jax", appauthor=False)) / "jax"


def _jax_cache_dir() -> str | None:
    return jax.config.jax_compilation_cache_dir  # type: ignore[attr-defined]


def _writable(directory: Path) -> str | None:
    """None if ``directory`` exists (or was made) and takes a file; else why not."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        return f"{type(err).__name__}: {err}"
    return None


def configure(directory: str | os.PathLike | None = None, *, enabled: bool = True) -> Path | None:
    """Turn the persistent cache on at ``directory`` (default: :func:`default_directory`), or off.

    An unwritable directory warns and leaves the cache off. Call before the first compilation
    (``import fmomr_jax`` does, the CLI's flags do).

    Args:
      directory: the cache directory; None: :func:`default_directory` (the user cache
        directory, or ``$FMOMR_JAX_CACHE_DIR``).
      enabled: False turns the cache off (``fmomr --no-cache``).

    Returns:
      The directory in use, or None when off.
    """
    from jax.experimental.compilation_cache import compilation_cache

    if not enabled:
        jax.config.update("jax_compilation_cache_dir", None)
        compilation_cache.reset_cache()
        return None
    path = Path(directory) if directory is not None else default_directory()
    why = _writable(path)
    if why:
        warnings.warn(f"fmomr_jax: compilation cache {path} is not writable ({why}); running without it "
                      f"(set {ENV}=off to silence this)", stacklevel=2)
        return configure(enabled=False)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    compilation_cache.reset_cache()  # take the new directory even if JAX looked at the old one
    return path


def use_default_cache() -> Path | None:
    """What ``import fmomr_jax`` does: the rules of the module docstring."""
    if directory_in_use() is not None:  # the user chose a cache for JAX: keep it
        return directory_in_use()
    chosen = os.environ.get(ENV)
    if chosen is not None and chosen.strip().lower() in OFF:
        return None
    return configure(chosen or None)


def directory_in_use() -> Path | None:
    """The persistent cache directory JAX will use, or None."""
    chosen = _jax_cache_dir() or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    return Path(chosen) if chosen else None
