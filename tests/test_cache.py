"""JAX's persistent compilation cache, on by default: a second process reuses the first's
compilation; off, unwritable or the user's own cache all still run (fmomr_jax/engine/cache.py)."""

import json
import os
import subprocess
import sys

import pytest

# One closed loop, compiled ahead of time: tracing (never cached: it is Python) timed apart from
# XLA's compilation, which is what the persistent cache saves.
SNIPPET = """
import json, time
import fmomr_jax as fm
from fmomr_jax.engine.cache import directory_in_use
cfg = fm.load_config("nominal", sets=["settings.t_final=0.05"])
t0 = time.perf_counter()
lowered = fm.simulate.lower(cfg.params, cfg.settings)
t1 = time.perf_counter()
compiled = lowered.compile()
t2 = time.perf_counter()
status = int(compiled(cfg.params).metrics["status"])
print(json.dumps({"trace": t1 - t0, "compile": t2 - t1, "status": status, "dir": str(directory_in_use())}))
"""


# Which directory an import chose, without compiling anything.
WHERE = """
import json
import fmomr_jax
from fmomr_jax.engine.cache import directory_in_use
print(json.dumps({"dir": str(directory_in_use())}))
"""


def _run(tmp_path, snippet=SNIPPET, **env):
    clean = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "FMOMR_JAX_CACHE_DIR")}
    clean["XDG_CACHE_HOME"] = str(tmp_path / "xdg")  # the platform default, inside the test's directory
    proc = subprocess.run([sys.executable, "-c", snippet], env={**clean, **env}, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def _entries(directory):
    return [p for p in directory.rglob("*") if p.is_file()] if directory.exists() else []


@pytest.mark.extended
def test_a_second_process_reuses_the_first_compilation_from_the_default_directory(tmp_path):
    default = tmp_path / "xdg" / "fmomr_jax" / "jax"
    first, _ = _run(tmp_path)
    assert first["dir"] == str(default) and first["status"] == 0
    assert _entries(default)  # written
    second, _ = _run(tmp_path)
    assert second["status"] == 0
    assert second["compile"] <= first["compile"] / 5, (first, second)


@pytest.mark.extended
def test_off_unwritable_and_the_users_own_cache(tmp_path):
    off, _ = _run(tmp_path, WHERE, FMOMR_JAX_CACHE_DIR="off")
    assert off["dir"] == "None"
    assert not _entries(tmp_path / "xdg")

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    unwritable, stderr = _run(tmp_path, FMOMR_JAX_CACHE_DIR=str(blocker / "cache"))
    assert unwritable["status"] == 0 and unwritable["dir"] == "None"
    assert "not writable" in stderr and "running without it" in stderr

    mine = tmp_path / "mine"
    own, _ = _run(tmp_path, WHERE, JAX_COMPILATION_CACHE_DIR=str(mine))
    assert own["dir"] == str(mine)


def test_cli_flags_move_or_disable_the_cache(tmp_path):
    from fmomr_jax.cli import build_parser

    args = build_parser().parse_args(["--cache-dir", str(tmp_path), "simulate"])
    assert args.cache_dir == str(tmp_path) and not args.no_cache
    args = build_parser().parse_args(["--no-cache", "simulate"])
    assert args.no_cache
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "FMOMR_JAX_CACHE_DIR")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    moved = tmp_path / "moved"
    proc = subprocess.run([sys.executable, "-m", "fmomr_jax.cli", "--cache-dir", str(moved), "simulate", "--preset",
                           "nominal", "--set", "settings.t_final=0.05"], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert _entries(moved)
