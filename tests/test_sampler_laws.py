"""The samplers' laws, not only their ranges: every distribution of ``[sweep.vary]`` (and so of
``[tune.vary]``, which draws with the same code) and the sets of ``[falsify.vary]`` against
the law its docs state, by Kolmogorov-Smirnov and chi-square tests from scipy.stats.

Each test rejects at p < 1e-6, its false-alarm rate under the stated law. The draws are a
fixed function of (seed, path, run id) (experiments/distributions.py), so a test gives the same
p-value on every machine and cannot flake: each one's p-value here is far above the threshold,
and the one-line bugs they guard against (a disk uniform in radius, a heading drawn from the
disk's angle, a choice whose end values come up half as often, ...) give p-values below 1e-30.
"""

import math

import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.experiments import distributions as D
from fmomr_jax.experiments.search_space import parse_space
from fmomr_jax.experiments.tune_spec import parse_spec
from fmomr_jax.experiments.tuning import draw_batches

stats = pytest.importorskip("scipy.stats")

ALPHA = 1e-6  # the false-alarm rate of each test
N = 20_000  # draws per test


@pytest.fixture(scope="module")
def data():
    return fm.load_config("nominal").data


def _draw(table, data, n=N, seed=7):
    return D.sample(D.parse_vary(table, data), n, seed)


def _ks(values, cdf, *args):
    return stats.kstest(values, cdf, args=args).pvalue


def test_the_disk_is_uniform_by_area_its_heading_uniform_and_independent_of_the_position(data):
    radius, heading, centre = 2.0, (-1.0, 0.5), (0.3, -0.2)
    pose = _draw({"initial.pose": {"disk": radius, "heading": list(heading), "centre": list(centre)}},
                 data)["initial.pose"]
    dx, dy = pose[:, 0] - centre[0], pose[:, 1] - centre[1]
    r, angle = np.hypot(dx, dy), np.arctan2(dy, dx)
    assert r.max() <= radius
    # Uniform by area: P(r <= s) = s^2 / R^2, i.e. (r / R)^2 is uniform on [0, 1].
    assert _ks((r / radius) ** 2, "uniform") > ALPHA
    assert _ks(angle, "uniform", -math.pi, 2 * math.pi) > ALPHA
    offset = pose[:, 2] - D.reference_start(data)[2]  # the reference heading plus the draw
    assert _ks(offset, "uniform", heading[0], heading[1] - heading[0]) > ALPHA
    # Independence of the heading from the position: contingency tables of quartiles.
    quartiles = [0, 0.25, 0.5, 0.75, 1]
    for coordinate in (angle, r):
        table = np.histogram2d(coordinate, offset, bins=[np.quantile(coordinate, quartiles),
                                                         np.quantile(offset, quartiles)])[0]
        assert stats.chi2_contingency(table).pvalue > ALPHA


def test_every_choice_value_comes_up_in_its_share(data):
    values = [0.1, 0.2, 0.3, 0.4, 0.5]
    drawn = _draw({"outer.T_y": {"choice": values}}, data)["outer.T_y"]
    counts = np.array([np.sum(drawn == v) for v in values])
    assert counts.sum() == N
    assert stats.chisquare(counts).pvalue > ALPHA
    static = _draw({"settings.dt": {"choice": [1e-3, 2e-3, 5e-4]}}, data)["settings.dt"]
    assert stats.chisquare([np.sum(static == v) for v in (1e-3, 2e-3, 5e-4)]).pvalue > ALPHA


def test_uniform_and_log_uniform_are_uniform_in_the_value_and_in_its_log(data):
    drawn = _draw({"outer.T_y": {"uniform": [0.3, 1.2]}, "limits.torque": {"log_uniform": [1e2, 1e5]}}, data)
    assert _ks(drawn["outer.T_y"], "uniform", 0.3, 0.9) > ALPHA
    assert _ks(np.log(drawn["limits.torque"]), "uniform", math.log(1e2), math.log(1e5) - math.log(1e2)) > ALPHA
    assert _ks(np.log10(drawn["limits.torque"]), "uniform", 2.0, 3.0) > ALPHA


@pytest.mark.parametrize("within", [None, [0.8, 1.1], [1.05, 1.5]])
def test_a_normal_is_normal_and_truncated_by_within(data, within):
    mean, std = 1.0, 0.1
    spec = {"normal": [mean, std], **({"within": within} if within else {})}
    path = "compensator.gamma_r" if within else "initial.wheel_speed"  # the latter has no range to leave
    drawn = _draw({path: spec}, data)[path]
    if within is None:
        assert _ks(drawn, "norm", mean, std) > ALPHA
        return
    a, b = (within[0] - mean) / std, (within[1] - mean) / std
    assert within[0] <= drawn.min() and drawn.max() <= within[1]
    assert _ks(drawn, "truncnorm", a, b, mean, std) > ALPHA


def test_a_grid_gives_every_cell_of_the_product_the_same_number_of_times(data):
    a, b = [0.3, 0.5, 0.7], [1.0, 2.0]
    drawn = _draw({"outer.T_y": {"grid": a}, "outer.T_x": {"grid": b}}, data, n=6 * 50)
    cells = {}
    for y, x in zip(drawn["outer.T_y"], drawn["outer.T_x"]):
        cells[(y, x)] = cells.get((y, x), 0) + 1
    assert cells == {(y, x): 50 for y in a for x in b}
    # Run i is cell i mod 6, the first grid field slowest.
    assert list(drawn["outer.T_y"][:6]) == [0.3, 0.3, 0.5, 0.5, 0.7, 0.7]


def test_a_tunings_batches_follow_the_same_laws(data):
    spec = parse_spec({"fields": ["outer.T_y"], "train_runs": N, "held_out_runs": N // 4,
                       "vary": {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]},
                                "compensator.gamma_r": {"log_uniform": [10.0, 1000.0]}}})
    cfg = fm.load_config("nominal")
    train, held_out = draw_batches(cfg, spec)
    centre = D.reference_start(cfg.data)
    for batch in (train, held_out):
        pose = batch["initial.pose"]
        r = np.hypot(pose[:, 0] - centre[0], pose[:, 1] - centre[1])
        assert _ks(r**2, "uniform") > ALPHA
        assert _ks(np.log10(batch["compensator.gamma_r"]), "uniform", 1.0, 2.0) > ALPHA


def test_a_searchs_random_points_are_uniform_over_its_set(data):
    space = parse_space({"initial.pose": {"disk": 1.5, "heading": [-0.5, 0.5]},
                         "limits.torque": {"log_uniform": [1e2, 1e4]}, "outer.T_y": {"uniform": [0.3, 0.6]}}, data)
    rng = np.random.default_rng(3)
    values = space.values(space.from_unit(rng.random((N, space.dim))))
    pose = np.asarray(values["initial.pose"])
    centre = D.reference_start(data)
    dx, dy = pose[:, 0] - centre[0], pose[:, 1] - centre[1]
    assert _ks((np.hypot(dx, dy) / 1.5) ** 2, "uniform") > ALPHA
    assert _ks(np.arctan2(dy, dx), "uniform", -math.pi, 2 * math.pi) > ALPHA
    assert _ks(pose[:, 2] - centre[2], "uniform", -0.5, 1.0) > ALPHA
    assert _ks(np.log10(np.asarray(values["limits.torque"])[:, 0]), "uniform", 2.0, 2.0) > ALPHA
    assert _ks(np.asarray(values["outer.T_y"]), "uniform", 0.3, 0.3) > ALPHA


def test_the_tests_reject_the_bugs_they_guard_against():
    """The same statistics on draws with each guarded bug: each p-value is far below ALPHA."""
    u = np.random.default_rng(0).random((N, 2))
    assert _ks(u[:, 0] ** 2, "uniform") < 1e-30  # a disk uniform in radius: (r / R)^2 = u^2
    angle = 2 * math.pi * u[:, 1] - math.pi  # the heading drawn from the disk's own angle draw
    table = np.histogram2d(angle, -1.0 + 1.5 * u[:, 1], bins=4)[0]
    assert stats.chi2_contingency(table).pvalue < 1e-30
    rounded = np.rint(u[:, 0] * 4).astype(int)  # a choice of 5 by rounding: the end values half as often
    assert stats.chisquare(np.bincount(rounded, minlength=5)).pvalue < 1e-30
