"""The benchmark's baselines compute the same closed loop, and ``fmomr bench`` runs (no timings here)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.bench import initial_poses, load_numpy_loop
from fmomr_jax.cli import main

nl = load_numpy_loop()
STATE = ("pose", "wheel_speed", "fnn_weights", "estimate", "estimate_cov", "status")


def _assert_close(ours, reference, what):
    ours, reference = np.asarray(ours, float), np.asarray(reference, float)
    # 1e-9 relative to each quantity's scale (a component that passes through 0 has no own scale)
    scale = np.nanmax(np.abs(reference)) if np.any(np.isfinite(reference)) else 1.0
    np.testing.assert_allclose(ours, reference, rtol=1e-9, atol=1e-9 * scale, equal_nan=True, err_msg=what)


@pytest.fixture(scope="module")
def jax_run():
    # 0.3 s: through the whole exact-flow transient (e_y settles at about 0.04 s); random starts
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.3"])
    poses = initial_poses(6, seed=3)
    result = fm.simulate_initial_conditions(cfg.params, cfg.settings, jnp.asarray(poses))
    return cfg, poses, result


def test_batched_numpy_loop_equals_the_jax_loop(jax_run):
    cfg, poses, result = jax_run
    metrics, state = nl.simulate_batched(nl.constants(cfg.params, cfg.settings), poses)
    assert set(metrics) == set(result.metrics)
    for key, value in result.metrics.items():
        _assert_close(metrics[key], value, key)
    for key in STATE:
        _assert_close(state[key], getattr(result.final_state, key), key)
    assert np.all(np.asarray(result.metrics["status"]) == 0)
    assert np.all(np.asarray(result.metrics["settling_time"])[:, 1] > 0)  # a real transient was compared


def test_scalar_loop_equals_the_jax_loop(jax_run):
    cfg, poses, result = jax_run
    metrics, state = nl.simulate_scalar(nl.constants(cfg.params, cfg.settings), poses[:2])
    for key, value in result.metrics.items():
        _assert_close(metrics[key], np.asarray(value)[:2], key)
    for key in STATE:
        _assert_close(state[key], np.asarray(getattr(result.final_state, key))[:2], key)


def test_numpy_loop_equals_jax_under_limits_and_a_frozen_run():
    """Finite limits take the clip branches; a NaN start is frozen and flagged in both."""
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "limits.twist=5.0", "limits.torque=1e4"])
    poses = initial_poses(3, seed=4)
    poses[2, 0] = np.nan
    result = fm.simulate_initial_conditions(cfg.params, cfg.settings, jnp.asarray(poses))
    metrics, state = nl.simulate_batched(nl.constants(cfg.params, cfg.settings), poses)
    assert list(np.asarray(result.metrics["status"])) == [0, 0, 2] == list(metrics["status"])
    for key, value in result.metrics.items():
        _assert_close(metrics[key], value, key)
    for key in STATE:
        _assert_close(state[key], getattr(result.final_state, key), key)


def test_numpy_loop_rejects_what_it_does_not_implement():
    cfg = fm.load_config("paper")  # noise on: drawn from JAX's PRNG
    with pytest.raises(ValueError, match="settings.noise = True"):
        nl.constants(cfg.params, cfg.settings)


def test_bench_command_runs_on_a_tiny_size(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["bench", "--batch", "2", "--steps", "4", "--repeats", "1", "--dtype", "float64", "float32",
                 "--grad-batch", "2", "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert set(report) == {"results", "machine", "versions"}
    kinds = {(r["impl"], r["batch"], r["dtype"]) for r in report["results"]}
    assert kinds == {("jax", 2, "float64"), ("jax", 2, "float32"), ("numpy", 2, "float64"), ("scalar", 1, "float64")}
    for r in report["results"]:
        assert r["run_steps_per_s"] > 0 and r["steps"] == 4
    jax64 = next(r for r in report["results"] if r["impl"] == "jax" and r["dtype"] == "float64")
    assert jax64["compile_s"] > 0 and jax64["grad_over_forward"] > 0 and "speedup_vs_numpy" in jax64
    assert report["machine"]["device_kind"] and report["versions"]["jax"]
    assert "JAX / NumPy" in capsys.readouterr().out


def test_bench_bad_input_is_one_line(capsys):
    assert main(["bench", "--grad-batch", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--grad-batch = -1" in err[0]
