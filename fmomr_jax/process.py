"""What ``import fmomr_jax`` does to the process, in one place.

Three defaults, each applied only where the user has not chosen a value already:

1. **float64** (``jax_enable_x64`` on): the controller's exponentials lose the settling
   behaviour in single precision (docs/model.md §4). Kept as it is when x64 is already on, or when
   ``JAX_ENABLE_X64`` is set in the environment (``JAX_ENABLE_X64=0`` keeps single precision;
   then ``settings.dtype = "float32"`` runs the loop, and a float64 request is an error that
   says so, not a silent float32).
2. **One CPU device per core** (``jax_num_cpu_devices``), so that a batch runs on every core:
   :func:`fmomr_jax.engine.devices.use_cpu_cores`. Kept when the user chose a count
   (``JAX_NUM_CPU_DEVICES``, ``jax.config.update("jax_num_cpu_devices", N)``, or
   ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``).
3. **JAX's persistent compilation cache** in the user's cache directory:
   :func:`fmomr_jax.engine.cache.use_default_cache`. Kept when the user chose a cache for JAX
   (``JAX_COMPILATION_CACHE_DIR`` or ``jax_compilation_cache_dir``); ``FMOMR_JAX_CACHE_DIR``
   moves it or (``off``) leaves it off.

**The one opt-out**: ``FMOMR_JAX_DEFAULTS=off`` in the environment before the import applies
none of the three; :func:`apply_defaults` applies them later, on demand. :data:`applied` says
what the import did (``print(fmomr_jax.process.applied)`` in a notebook).

Why at import and not in an explicit call: the device count can only be set before JAX's
backend starts (before the first array exists), and float64 must be on before
``load_config`` builds the parameters' arrays, or they are float32. A notebook that runs
``import fmomr_jax as fm`` first gets both right without knowing either rule; an explicit call
would have to be the very first JAX statement of every notebook, and forgetting it gives
results that are quietly different (one core, float32 parameters).

One case cannot be told from the default: ``jax.config.update("jax_enable_x64", False)``
before the import leaves x64 off, which is JAX's own default, so the import turns it on. To
keep single precision, set ``JAX_ENABLE_X64=0`` or ``FMOMR_JAX_DEFAULTS=off``, or turn x64 off
after the import.
"""

from __future__ import annotations

import dataclasses
import os

import jax

from .errors import ConfigError

ENV = "FMOMR_JAX_DEFAULTS"
"""The environment variable of the one opt-out: ``FMOMR_JAX_DEFAULTS=off`` before the import."""
OFF = ("off", "0", "none", "false", "no")
"""The values of :data:`ENV` that mean off (any case)."""


@dataclasses.dataclass(frozen=True)
class Applied:
    """What :func:`apply_defaults` did, one line per default (``"set ..."`` or ``"kept ..."``)."""

    x64: str
    """Float64: set, or kept as the user chose."""
    cpu_devices: str
    """One JAX CPU device per core: set, or kept."""
    compilation_cache: str
    """JAX's persistent compilation cache: its directory, or off."""

    def __str__(self) -> str:
        return "\n".join(f"{f.name}: {getattr(self, f.name)}" for f in dataclasses.fields(self))


applied: Applied | None = None
"""What ``import fmomr_jax`` did (None when ``FMOMR_JAX_DEFAULTS=off`` and
:func:`apply_defaults` has not been called)."""


def opted_out() -> bool:
    """Whether ``FMOMR_JAX_DEFAULTS`` says off (one of :data:`OFF`).

    Returns:
      True when the import applies none of the defaults.
    """
    return ENV in os.environ and os.environ[ENV].strip().lower() in OFF


def use_float64() -> str:
    """x64 on, unless the user's environment chose (``JAX_ENABLE_X64``) or it is on already."""
    if jax.config.jax_enable_x64:  # type: ignore[attr-defined]
        return "kept (x64 already on)"
    if "JAX_ENABLE_X64" in os.environ:
        return f"kept off (JAX_ENABLE_X64={os.environ['JAX_ENABLE_X64']}); settings.dtype = 'float32' runs the loop"
    jax.config.update("jax_enable_x64", True)
    return "set (jax_enable_x64 = True)"


def apply_defaults() -> Applied:
    """Apply the module docstring's three defaults where the user has not chosen. Safe to call
    again; with ``FMOMR_JAX_DEFAULTS=off`` it is how to have them after all.

    Returns:
      What was done, an :class:`Applied` (also kept in :data:`applied`).
    """
    global applied
    from .engine.cache import use_default_cache
    from .engine.devices import use_cpu_cores

    x64 = use_float64()
    cores = use_cpu_cores()
    devices = f"set (jax_num_cpu_devices = {cores})" if cores else "kept (the user's count, one core, or a started backend)"
    cache = use_default_cache()
    applied = Applied(x64=x64, cpu_devices=devices,
                      compilation_cache=f"in use: {cache}" if cache else "off")
    return applied


def require_dtype(dtype: str) -> None:
    """A loop in ``dtype`` can run in this process: float64 needs JAX's x64 mode.

    Raises:
      ConfigError: ``settings.dtype = 'float64'`` with x64 off (JAX would give float32 arrays
        without a word), naming both ways out.
    """
    if dtype == "float64" and not jax.config.jax_enable_x64:  # type: ignore[attr-defined]
        raise ConfigError("settings.dtype = 'float64' needs JAX's x64 mode, which is off in this process "
                         "(JAX_ENABLE_X64, FMOMR_JAX_DEFAULTS=off, or jax_enable_x64 = False): turn it on with "
                         "jax.config.update('jax_enable_x64', True) before building the params, or set "
                         "settings.dtype = 'float32'")


__all__ = ["Applied", "ENV", "applied", "apply_defaults", "opted_out", "require_dtype", "use_float64"]
