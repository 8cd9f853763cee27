"""Long checks, run on demand: ``python -m pytest -m slow`` (minutes on 2 cores)."""

import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm

pytestmark = pytest.mark.slow


def test_full_horizon_paper_and_nominal_runs():
    for preset in ("paper", "nominal"):
        cfg = fm.load_config(preset)
        m = fm.simulate(cfg.params, cfg.settings).metrics
        assert int(m["status"]) == 0
        assert bool(np.all(np.asarray(m["within_bound"]))), preset


def test_main_job_sweep_holds_the_bound_everywhere(tmp_path):
    """The README's main job, 10,000 runs over 10 s: the measured verdict is 10,000 of 10,000."""
    from pathlib import Path

    from fmomr_jax.experiments.sweep import sweep

    root = Path(__file__).parent.parent
    result = sweep(root / "sweeps" / "settling_bound.toml", out=tmp_path / "run", progress=False)
    assert result.summary["runs"] == 10_000
    assert result.summary["bound_held"] == 10_000, result.verdict


def test_float32_full_horizon_is_finite_in_batch():
    cfg = fm.load_config("nominal", sets=["settings.dtype=float32"])
    rng = np.random.default_rng(3)
    poses = jnp.asarray(np.column_stack([rng.uniform(-1, 1, 256), rng.uniform(0, 2, 256), rng.uniform(-1, 1, 256)]))
    m = fm.simulate_initial_conditions(cfg.params, cfg.settings, poses).metrics
    assert np.all(np.asarray(m["status"]) == 0)
    assert np.all(np.isfinite(np.asarray(m["iae"])))
