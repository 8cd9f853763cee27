"""The falsifier's margins against a NumPy recomputation of their own formulas (docs of
fmomr_jax/engine/margin.py) over the samples of a recorded run: the robustness rho (the min
of b - |e_i| over each axis's late samples) and the smooth margin (-tau log-sum-exp of the same
samples), which a wrong streaming log-sum-exp would still keep between its bounds."""

import jax
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.engine import margin as M

SETS = ["settings.t_final=0.5", "outer.T_x=0.2", "outer.T_y=0.3", "outer.T_theta=0.25",
        "initial.pose=[0.3, -0.2, 0.4]"]


@pytest.fixture(scope="module")
def run():
    cfg = fm.load_config("nominal", sets=SETS)
    recorded = fm.simulate(cfg.params, cfg.settings.replace(record=True))
    return cfg, {k: np.asarray(v) for k, v in recorded.series.items()}, np.asarray(recorded.metrics["bound"])


def _numpy_margins(series, bound, settings, tau):
    error, alive = np.abs(series["error"]), series["alive"]
    n = error.shape[0]
    k = np.arange(n)
    band = settings.band
    used = [((k + 1) * settings.dt > bound[i]) | (k == n - 1) for i in range(3)]
    used = [u & alive for u in used]
    axes = np.array([np.min(band - error[used[i], i]) / band for i in range(3)])
    x = np.concatenate([-(1.0 - error[used[i], i] / band) / tau for i in range(3)])
    top = x.max()
    soft = -tau * (top + np.log(np.sum(np.exp(x - top))))
    return axes, soft, sum(int(u.sum()) for u in used)


@pytest.mark.parametrize("tau", [M.DEFAULT_TEMPERATURE, 0.5, 5.0])
def test_the_margins_equal_their_formulas_over_the_runs_samples(run, tau):
    cfg, series, bound = run
    assert series["alive"].all()
    _, margins = jax.jit(lambda p: M.run_margin(p, cfg.settings, tau))(cfg.params)
    axes, soft, used = _numpy_margins(series, bound, cfg.settings, tau)
    assert used > 3 * 100  # many late samples: every one of them weighs in at a large tau
    np.testing.assert_allclose(np.asarray(margins["margin_axes"]), axes, rtol=0, atol=1e-12)
    assert float(margins["margin"]) == pytest.approx(axes.min(), abs=1e-12)
    np.testing.assert_allclose(float(margins["smooth_margin"]), soft, rtol=1e-9, atol=1e-12)
    assert float(margins["smooth_margin"]) <= float(margins["margin"]) + 1e-12
