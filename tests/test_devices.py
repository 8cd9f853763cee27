"""A batch split over the local devices (fmomr_jax/engine/devices.py): one CPU device per core, the
same results as one device (to rounding), gradients through the split, the user's choice kept."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tree_allclose, unchecked_replace

import fmomr_jax as fm
from fmomr_jax.engine import devices
from fmomr_jax.engine.batch import axes_key, simulate_batch_keyed
from fmomr_jax.engine.metrics import STATUS_NONFINITE, STATUS_OK

USER_CHOSE = "JAX_NUM_CPU_DEVICES" in os.environ or "xla_force_host_platform_device_count" in os.environ.get(
    "XLA_FLAGS", "")
needs_two = pytest.mark.skipif(len(jax.local_devices()) < 2, reason="one local device: nothing to split over")


def _batch(n, t_final=0.05, torque_limit=2000.0):
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={t_final}", f"limits.torque={torque_limit}"])
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 2, n), rng.uniform(-0.5, 0.5, n)])
    poses[-1] = np.nan  # a failed run, last: the padding copies it
    T_y = np.linspace(0.3, 0.9, n)
    # Set past the checks (the door refuses a concrete NaN): the loop's per-run failure path.
    return cfg, unchecked_replace(fm.replace(cfg.params, **{"outer.T_y": jnp.asarray(T_y)}), **{"initial.pose": poses})


@pytest.mark.skipif(USER_CHOSE or jax.default_backend() != "cpu", reason="the device count was chosen by the user")
def test_import_made_one_cpu_device_per_core():
    assert len(jax.devices("cpu")) == devices.available_cores()


@needs_two
@pytest.mark.parametrize("n", [4, 5])  # 5: padded to a multiple of the device count
@pytest.mark.extended
def test_a_split_batch_equals_one_device(n):
    cfg, params = _batch(n)
    key = axes_key(params)
    split = simulate_batch_keyed(params, cfg.settings, key, devices.local_devices())
    one = simulate_batch_keyed(params, cfg.settings, key, None)
    assert split.metrics["iae"].shape == (n, 3)
    assert tree_allclose(split, one, rtol=1e-12, atol=1e-15)
    status = np.asarray(split.metrics["status"])
    assert status[-1] == STATUS_NONFINITE and np.all(status[:-1] == STATUS_OK)
    if n % len(jax.local_devices()) == 0:  # laid out over every device, not gathered onto one
        assert split.metrics["iae"].sharding.device_set == set(jax.local_devices())
    # simulate_batch is the split path (traced here, as in a user's jit: the NaN passes its door)
    assert tree_allclose(jax.jit(fm.simulate_batch, static_argnums=1)(params, cfg.settings), split, rtol=0, atol=0)


@needs_two
@pytest.mark.extended
def test_gradient_through_the_split_equals_one_device():
    cfg, params = _batch(3, t_final=0.02, torque_limit=float("inf"))  # a saturated torque has no gradient
    params = fm.replace(params, **{"initial.pose": params.initial.pose.at[-1].set(0.2)})
    key = axes_key(params)

    def loss(T_x, where):
        p = fm.replace(params, **{"outer.T_x": T_x})
        return jnp.sum(simulate_batch_keyed(p, cfg.settings, key, where).metrics["ise"])

    split = jax.grad(loss)(jnp.asarray(0.5), devices.local_devices())
    one = jax.grad(loss)(jnp.asarray(0.5), None)
    assert float(one) != 0.0
    np.testing.assert_allclose(float(split), float(one), rtol=1e-10)


def _devices_in_fresh_process(code, **env):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_NUM_CPU_DEVICES", "XLA_FLAGS")} | env
    out = subprocess.run([sys.executable, "-W", "always", "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    return out.stdout.strip(), out.stderr


@pytest.mark.extended
def test_the_users_device_count_is_kept():
    code = "import fmomr_jax, jax; print(len(jax.devices('cpu')))"
    assert _devices_in_fresh_process(code, JAX_NUM_CPU_DEVICES="1")[0] == "1"
    assert _devices_in_fresh_process(code, JAX_NUM_CPU_DEVICES="3")[0] == "3"
    xla = _devices_in_fresh_process(code, XLA_FLAGS="--xla_force_host_platform_device_count=3")
    assert xla[0] == "3"


@pytest.mark.skipif(devices.available_cores() < 2, reason="one core: one device either way")
def test_a_backend_started_before_the_import_is_named_in_a_warning():
    code = "import jax, jax.numpy as jnp; jnp.ones(1); import fmomr_jax; print(len(jax.devices('cpu')))"
    count, stderr = _devices_in_fresh_process(code)
    assert count == "1"
    assert "JAX_NUM_CPU_DEVICES" in stderr and "before creating any JAX array" in stderr
