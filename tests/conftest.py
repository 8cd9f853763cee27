"""Test-suite set-up: float64, strict dtype promotion (diffrax-style), small helpers."""

import os

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import fmomr_jax as fm  # noqa: E402


@pytest.fixture
def nominal():
    """The nominal preset over a short horizon (0.6 s: past T_y = 0.5 s)."""
    return fm.load_config("nominal", sets=["settings.t_final=0.6"])
