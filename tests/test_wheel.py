"""The package as a user installs it: a built wheel, imported from outside the source tree.

``fmomr simulate``, ``fmomr sweep`` and ``fmomr bench`` must find everything they need (presets,
the NumPy loops) inside the installed package, never in the checkout. A packaging check of
about 25 s (a wheel build and three cold compilations): behind ``-m slow`` to keep the default
suite short.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

TINY_SWEEP = """preset = "nominal"
[settings]
t_final = 0.02
[sweep]
runs = 4
seed = 1
chunk = 4
[sweep.vary]
initial.pose = { disk = 1.0, heading = [-0.5, 0.5] }
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The wheel built from this tree, unpacked into a directory of its own (its dependencies
    come from the test environment)."""
    wheels = tmp_path_factory.mktemp("wheel")
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheels), str(ROOT)], check=True)
    (wheel,) = wheels.glob("fmomr_jax-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True)
    return target


def _fmomr(site, cwd, *args):
    code = "import sys; from fmomr_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # CI's persistent cache, as the suite uses it
        env["JAX_COMPILATION_CACHE_DIR"] = os.environ["JAX_COMPILATION_CACHE_DIR"]
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


def test_the_wheel_runs_simulate_sweep_and_bench_outside_the_tree(installed, tmp_path):
    where = _fmomr(installed, tmp_path, "--version")
    assert where.returncode == 0 and where.stdout.startswith("fmomr_jax "), where.stderr
    probe = subprocess.run([sys.executable, "-c", "import fmomr_jax; print(fmomr_jax.__file__)"], cwd=tmp_path,
                           env={"PYTHONPATH": str(installed)}, capture_output=True, text=True)
    assert probe.stdout.startswith(str(installed)), probe  # the wheel's copy, not the checkout

    run = _fmomr(installed, tmp_path, "simulate", "--preset", "nominal", "--set", "settings.t_final=0.02")
    assert run.returncode == 0, run.stderr
    assert "status: ok" in run.stdout

    (tmp_path / "tiny.toml").write_text(TINY_SWEEP)
    run = _fmomr(installed, tmp_path, "sweep", "tiny.toml", "--out", "out", "--no-progress", "--no-plots")
    assert run.returncode == 0, run.stderr
    assert "bound held in" in run.stdout and (tmp_path / "out" / "results.parquet").exists()

    run = _fmomr(installed, tmp_path, "bench", "--steps", "100", "--batch", "2", "--repeats", "1",
                 "--dtype", "float64", "--grad-batch", "0")
    assert run.returncode == 0, run.stderr
    assert "numpy  float64  batch      2" in run.stdout and "scalar float64" in run.stdout, run.stdout
