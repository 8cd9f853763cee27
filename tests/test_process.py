"""What ``import fmomr_jax`` does to the process (fmomr_jax/process.py), each in a fresh
interpreter: the three defaults where the user chose nothing, the user's own values kept where
they did, the one opt-out, and float64 refused in words when x64 is off."""

import json
import os
import subprocess
import sys

import pytest

from fmomr_jax.engine import devices

# Every variable the import reads, cleared so that each case starts from "the user chose nothing".
READ = ("JAX_ENABLE_X64", "JAX_NUM_CPU_DEVICES", "XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR", "FMOMR_JAX_CACHE_DIR",
        "FMOMR_JAX_DEFAULTS")

STATE = ("import json, jax; print(json.dumps({'x64': jax.config.jax_enable_x64, "
         "'cores': jax.config.jax_num_cpu_devices, 'cache': jax.config.jax_compilation_cache_dir}))")


def _fresh(code, tmp_path, **env):
    base = {k: v for k, v in os.environ.items() if k not in READ}
    base["XDG_CACHE_HOME"] = str(tmp_path / "xdg")  # the default cache lands in the test's directory
    out = subprocess.run([sys.executable, "-c", code], env=base | env, capture_output=True, text=True, timeout=120)
    return out


def _state(before, tmp_path, **env):
    out = _fresh(f"{before}\nimport fmomr_jax\n{STATE}", tmp_path, **env)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_with_nothing_chosen_the_import_sets_the_three_defaults(tmp_path):
    state = _state("", tmp_path)
    assert state["x64"] is True
    assert state["cache"] == str(tmp_path / "xdg" / "fmomr_jax" / "jax")
    if devices.available_cores() >= 2:
        assert state["cores"] == devices.available_cores()


@pytest.mark.extended
def test_the_users_jax_options_set_before_the_import_stay_as_they_set_them(tmp_path):
    chosen = str(tmp_path / "mine")
    before = ("import jax; jax.config.update('jax_num_cpu_devices', 1); "
              f"jax.config.update('jax_compilation_cache_dir', {chosen!r})")
    state = _state(before, tmp_path)
    assert state["cores"] == 1 and state["cache"] == chosen
    assert _state("", tmp_path, JAX_ENABLE_X64="0")["x64"] is False
    assert _state("", tmp_path, JAX_NUM_CPU_DEVICES="1")["cores"] == 1
    assert _state("", tmp_path, JAX_COMPILATION_CACHE_DIR=chosen)["cache"] == chosen


def test_the_one_opt_out_applies_none_of_them_and_apply_defaults_does_later(tmp_path):
    out = _fresh(f"import fmomr_jax\n{STATE}\nprint(fmomr_jax.process.applied)\n"
                 "fmomr_jax.process.apply_defaults()\nprint(fmomr_jax.process.applied)", tmp_path,
                 FMOMR_JAX_DEFAULTS="off")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    state = json.loads(lines[0])
    assert state == {"x64": False, "cores": -1, "cache": None}  # JAX's own defaults
    assert lines[1] == "None"
    assert lines[2] == "x64: set (jax_enable_x64 = True)"


def test_float64_with_x64_off_is_a_one_line_error_and_float32_runs(tmp_path):
    code = ("import fmomr_jax as fm\n"
            "try:\n"
            "    fm.load_config('nominal', sets=['settings.t_final=0.01']).settings\n"
            "except fm.ConfigError as err:\n"
            "    print('error:', err)\n"
            "cfg = fm.load_config('nominal', sets=['settings.t_final=0.01', 'settings.dtype=float32'])\n"
            "out = fm.simulate(cfg.params, cfg.settings)\n"
            "print(out.metrics['iae'].dtype, bool((out.metrics['iae'] == out.metrics['iae']).all()))")
    out = _fresh(code, tmp_path, JAX_ENABLE_X64="0", FMOMR_JAX_CACHE_DIR="off")
    assert out.returncode == 0, out.stderr
    error, result = out.stdout.strip().splitlines()
    assert error.startswith("error: settings.dtype = 'float64' needs JAX's x64 mode, which is off")
    assert "settings.dtype = 'float32'" in error
    assert result == "float32 True"


@pytest.mark.parametrize("chosen", ["FMOMR_JAX_DEFAULTS", "JAX_ENABLE_X64"])
def test_make_system_refuses_float64_without_x64(tmp_path, chosen):
    code = ("import fmomr_jax as fm, jax\n"
            "cfg = fm.load_config('nominal', sets=['settings.dtype=float32'])\n"
            "try:\n"
            "    fm.make_system(cfg.params, cfg.settings.replace(dtype='float64'))\n"
            "except fm.ConfigError as err:\n"
            "    print('error:', err)")
    out = _fresh(code, tmp_path, **{chosen: "off" if chosen == "FMOMR_JAX_DEFAULTS" else "0"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("error: settings.dtype = 'float64' needs JAX's x64 mode")
