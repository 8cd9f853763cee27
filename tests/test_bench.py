"""The benchmark's baselines compute the same closed loop, and ``fmomr bench`` runs (no timings here)."""

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close_to_scale

import fmomr_jax as fm
from fmomr_jax.cli import main
from fmomr_jax.engine import numpy_loop as nl
from fmomr_jax.engine.bench import initial_poses

STATE = ("pose", "wheel_speed", "compensator", "estimate", "estimator", "status")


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
        assert_close_to_scale(metrics[key], value, key)
    for key in STATE:
        assert_close_to_scale(state[key], getattr(result.final_state, key), key)
    assert np.all(np.asarray(result.metrics["status"]) == 0)
    assert np.all(np.asarray(result.metrics["settling_time"])[:, 1] > 0)  # a real transient was compared


def test_scalar_loop_equals_the_jax_loop(jax_run):
    cfg, poses, result = jax_run
    metrics, state = nl.simulate_scalar(nl.constants(cfg.params, cfg.settings), poses[:2])
    for key, value in result.metrics.items():
        assert_close_to_scale(metrics[key], np.asarray(value)[:2], key)
    for key in STATE:
        assert_close_to_scale(state[key], np.asarray(getattr(result.final_state, key))[:2], key)


def test_numpy_loop_equals_jax_under_limits_and_a_frozen_run():
    """Finite limits take the clip branches; a NaN start is frozen and flagged in both."""
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.1", "limits.twist=5.0", "limits.torque=1e4"])
    poses = initial_poses(3, seed=4)
    poses[2, 0] = np.nan
    # Traced, so that the NaN passes the door's check (a concrete NaN is refused there).
    result = jax.jit(lambda p: fm.simulate_initial_conditions(cfg.params, cfg.settings, p))(jnp.asarray(poses))
    metrics, state = nl.simulate_batched(nl.constants(cfg.params, cfg.settings), poses)
    assert list(np.asarray(result.metrics["status"])) == [0, 0, 2] == list(metrics["status"])
    for key, value in result.metrics.items():
        assert_close_to_scale(metrics[key], value, key)
    for key in STATE:
        assert_close_to_scale(state[key], getattr(result.final_state, key), key)


def test_numpy_loop_rejects_what_it_does_not_implement():
    cfg = fm.load_config("paper")  # noise on: the batched loop takes the draws, the scalar loop has no noise
    with pytest.raises(ValueError, match="noise.enabled = True"):
        nl.simulate_scalar(nl.constants(cfg.params, cfg.settings), np.zeros((1, 3)), 2)
    with pytest.raises(ValueError, match="pass the noise draws"):
        nl.simulate_batched(nl.constants(cfg.params, cfg.settings), np.zeros((1, 3)), 2)
    with pytest.raises(ValueError, match="settings.dtype = 'float32'"):
        nl.constants(cfg.params, cfg.settings.replace(dtype="float32"))


@pytest.mark.extended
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
    # The JAX batch is split over every local device, as simulate_batch splits it.
    assert report["machine"]["split_over_devices"] == jax.local_device_count() == jax64["devices"]
    assert "JAX / NumPy" in capsys.readouterr().out


@pytest.mark.extended
def test_bench_of_a_noisy_preset_skips_the_numpy_rows_and_says_why(capsys):
    code = main(["bench", "--preset", "paper", "--batch", "2", "--steps", "4", "--repeats", "1", "--dtype",
                 "float64", "--grad-batch", "0"])
    out = capsys.readouterr().out
    assert code == 0
    assert "NumPy loops skipped: noise.enabled = True is not benchmarked" in out
    assert "jax    float64  batch      2" in out and "numpy  float64" not in out and "scalar float64" not in out


def test_bench_bad_input_is_one_line(capsys):
    assert main(["bench", "--grad-batch", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--grad-batch = -1" in err[0]
    too_many = jax.local_device_count() + 1
    assert main(["bench", "--devices", str(too_many)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--devices = {too_many} is out of range: allowed 1 to" in err[0]


# The vectorised float64 kernels the fast loop uses, against NumPy's libm (independent code).


def _ulps(ours, reference):
    return np.abs(np.asarray(ours) - reference) / np.spacing(np.abs(reference))


@pytest.mark.parametrize("kernel", ["_log64", "_sincos64"])
def test_a_kernel_traced_once_inlines_as_its_own_operations(kernel):
    """The float64 kernels are jit(inline=True) functions under their custom JVPs (traced once
    per shape, not at each of the loop's calls): what a call leaves in the program is the
    kernel's own operations, in order, with no call around them."""
    from fmomr_jax.engine import fastmath

    custom = getattr(fastmath, kernel)
    x = jnp.linspace(0.5, 3.0, 5)
    (call,) = jax.make_jaxpr(custom)(x).jaxpr.eqns
    assert call.primitive.name == "custom_jvp_call"
    inlined = [e.primitive.name for e in call.params["call_jaxpr"].jaxpr.eqns]
    body = [e.primitive.name for e in jax.make_jaxpr(custom.fun.__wrapped__)(x).jaxpr.eqns]
    assert inlined == body and len(body) > 20


def test_vectorised_log_within_one_ulp_of_libm():
    from fmomr_jax.engine.fastmath import fast_log

    rng = np.random.default_rng(0)
    x = np.concatenate([np.exp(rng.uniform(-700, 700, 200_000)), rng.uniform(0.5, 2.0, 200_000),
                        1.0 + rng.uniform(-1e-6, 1e-6, 1000), [2.2250738585072014e-308, 0.5, 2.0, 1.7976931348623157e308]])
    reference = np.log(x)
    ours = np.asarray(jax.jit(fast_log)(jnp.asarray(x)))
    nonzero = reference != 0
    assert _ulps(ours, reference)[nonzero].max() <= 1.0
    assert np.all(ours[~nonzero] == 0.0)
    special = np.asarray(jax.jit(fast_log)(jnp.array([0.0, -1.0, np.inf, np.nan])))
    assert special[0] == -np.inf and np.isnan(special[1]) and special[2] == np.inf and np.isnan(special[3])
    np.testing.assert_allclose(jax.grad(fast_log)(3.0), 1 / 3.0, rtol=1e-15)
    assert fast_log(jnp.float32(2.0)).dtype == jnp.float32


def test_vectorised_sincos_within_one_ulp_of_libm_and_wrap_equals_atan2():
    from fmomr_jax.engine.fastmath import sincos
    from fmomr_jax.model.kinematics import wrap_angle

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-4, 4, 200_000), rng.uniform(-1e5, 1e5, 200_000),
                        rng.uniform(-1e-8, 1e-8, 1000), np.arange(-40, 41) * np.pi / 4, [0.0, -0.0]])
    s, c = jax.jit(sincos)(jnp.asarray(x))
    for ours, reference in ((s, np.sin(x)), (c, np.cos(x))):
        ours = np.asarray(ours)
        assert np.max(np.abs(ours - reference)) <= 1.2e-16  # at most half an ulp of 1 in absolute terms
        big = np.abs(reference) > 1e-3
        assert _ulps(ours, reference)[big].max() <= 1.0
    assert np.all(np.isnan(np.asarray(sincos(jnp.array([np.inf, np.nan]))[0])))
    # Up to 2^30 rad within 1e-6 of libm (the reduction's error grows like ulp(x)); beyond, (0, 1):
    # bounded, where the polynomials gave 1.4e29 at 1e20 and NaN at 1e100.
    mid = np.concatenate([rng.uniform(1e5, 2.0**30, 10_000), [2.0**30, -(2.0**30)]])
    s, c = jax.jit(sincos)(jnp.asarray(mid))
    np.testing.assert_allclose(np.asarray(s), np.sin(mid), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(c), np.cos(mid), rtol=0, atol=1e-6)
    s, c = jax.jit(sincos)(jnp.array([1.1e9, 1e20, -1e100, 1.7e308]))
    assert np.array_equal(np.asarray(s), np.zeros(4)) and np.array_equal(np.asarray(c), np.ones(4))
    ds, dc = jax.jacfwd(lambda t: jnp.stack(sincos(t)))(0.7)
    np.testing.assert_allclose([ds, dc], [np.cos(0.7), -np.sin(0.7)], rtol=1e-15)
    angles = jnp.asarray(np.concatenate([rng.uniform(-50, 50, 10_000), np.linspace(-3.14, 3.14, 101)]))
    np.testing.assert_allclose(wrap_angle(angles), np.arctan2(np.sin(angles), np.cos(angles)), rtol=0, atol=4e-15)


def test_written_out_max_abs_equals_jnp_max_and_propagates_nan():
    from fmomr_jax.engine.fastmath import max_abs

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4):
        x = rng.normal(size=(100, n)) * 10.0 ** rng.integers(-3, 5, size=(100, 1))
        np.testing.assert_array_equal(jax.vmap(max_abs)(jnp.asarray(x)), np.max(np.abs(x), axis=1))
    assert np.isnan(float(max_abs(jnp.array([1.0, np.nan, 3.0]))))
    assert float(max_abs(jnp.array([-np.inf, 2.0]))) == np.inf


def test_uncertainty_models_with_the_vectorised_sincos_equal_libm():
    from fmomr_jax.model.dynamics import UNCERTAINTY_MODELS

    omega = np.random.default_rng(2).uniform(-2e4, 2e4, (1000, 4))
    t = 0.7
    references = {
        "paper": np.stack([15 * np.sin(omega[:, 0]), 20 * np.cos(omega[:, 1]) + 0.6 * t, 3 * omega[:, 2],
                           2 * omega[:, 3]], axis=1),
        "paper_alt": np.stack([15 * np.sin(omega[:, 0]), 20 * np.cos(omega[:, 1]) + 0.6 * t**3, omega[:, 2] ** 2,
                               omega[:, 3]], axis=1),
    }
    for name, reference in references.items():
        ours = jax.vmap(lambda w, f=UNCERTAINTY_MODELS[name]: f(w, t))(jnp.asarray(omega))
        np.testing.assert_allclose(ours, reference, rtol=1e-15, atol=1e-13, err_msg=name)


def test_every_mutant_of_the_mutation_check_still_applies():
    """benchmarks/mutation_check.py replaces one exact line per mutant: a refactor that rewrites
    that line leaves the mutant testing nothing (three had drifted so), so each original text
    must occur exactly once in its file."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("mutation_check", root / "benchmarks" / "mutation_check.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    drifted = [(m.id, (root / m.file).read_text().count(m.original)) for m in module.MUTANTS
               if (root / m.file).read_text().count(m.original) != 1]
    assert not drifted, drifted
