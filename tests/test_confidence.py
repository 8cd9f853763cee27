"""Confidence bounds on a verdict (fmomr_jax.experiments.confidence) against SciPy's beta and
binomial distributions and the closed forms (the rule of three, the fixed sample size), and the
sweep summary's use of them: a bound where the runs are i.i.d. draws, per cell for a grid, none
where nothing is drawn."""

import math

import numpy as np
import pytest
from scipy.stats import beta, binom

import fmomr_jax as fm
from fmomr_jax.experiments import confidence as C
from fmomr_jax.experiments.sweep import load_sweep, sweep
from fmomr_jax.experiments.sweep_summary import verdict

GRID = [(k, n) for n in (1, 2, 7, 50, 1000, 10000) for k in sorted({0, 1, n // 3, n - 1, n}) if 0 <= k <= n]


@pytest.mark.parametrize("level", [0.5, 0.9, 0.95, 0.999])
def test_the_clopper_pearson_bounds_are_the_beta_quantiles(level):
    for k, n in GRID:
        upper = C.violation_upper_bound(k, n, level)
        expected = 1.0 if k == n else beta.ppf(level, k + 1, n - k)
        np.testing.assert_allclose(upper, expected, rtol=1e-10, err_msg=f"k = {k}, n = {n}")
        if k < n:  # its definition: P(X <= k | p_u) = 1 - C
            np.testing.assert_allclose(binom.cdf(k, n, upper), 1 - level, rtol=1e-8)
        low, high = C.violation_interval(k, n, level)
        tail = (1 - level) / 2
        np.testing.assert_allclose(low, 0.0 if k == 0 else beta.ppf(tail, k, n - k + 1), rtol=1e-10)
        np.testing.assert_allclose(high, 1.0 if k == n else beta.ppf(1 - tail, k + 1, n - k), rtol=1e-10)
        assert low <= k / n <= high and high >= upper
        lower_one = C.violation_lower_bound(k, n, level)
        np.testing.assert_allclose(lower_one, 0.0 if k == 0 else beta.ppf(1 - level, k, n - k + 1), rtol=1e-10)
        if k > 0:  # P(X >= k | p_l) = 1 - C
            np.testing.assert_allclose(binom.sf(k - 1, n, lower_one), 1 - level, rtol=1e-8)


def test_no_violation_gives_the_closed_form_and_the_rule_of_three():
    for n in (1, 10, 3000, 10000, 10**7):
        np.testing.assert_allclose(C.violation_upper_bound(0, n), 1 - 0.05 ** (1 / n), rtol=1e-9)  # naive: cancels
        np.testing.assert_allclose(C.violation_upper_bound(0, n), beta.ppf(0.95, 1, n), rtol=1e-12)
    # n p_u -> ln(20) = 2.996: "3/n at 95 %"
    np.testing.assert_allclose(10**7 * C.violation_upper_bound(0, 10**7), math.log(20), rtol=1e-6)
    assert C.format_probability(C.violation_upper_bound(0, 10000)) == "3.0e-4"
    assert C.statement(0, 10000) == ("violation probability below 3.0e-4 at 95 % confidence (Clopper-Pearson, "
                                     "i.i.d. starts from the sweep's distribution)")


@pytest.mark.parametrize(("epsilon", "level"), [(1e-3, 0.95), (1e-2, 0.99), (0.3, 0.5), (1e-4, 0.999)])
def test_the_fixed_sample_size_is_the_least_n_that_certifies(epsilon, level):
    n = C.runs_for(epsilon, level)
    assert C.violation_upper_bound(0, n, level) <= epsilon < C.violation_upper_bound(0, n - 1, level) or n == 1
    assert abs(n - math.log(1 / (1 - level)) / epsilon) <= 1 + math.log(1 / (1 - level))  # ~ ln(1/(1-C)) / eps


@pytest.mark.parametrize(("call", "message"), [
    (lambda: C.violation_upper_bound(3, 2), "violations = 3: allowed an integer in [0, runs = 2]"),
    (lambda: C.violation_upper_bound(0, 0), "runs = 0: allowed an integer >= 1"),
    (lambda: C.violation_interval(0, 5, 1.0), "confidence = 1.0: allowed 0 < confidence < 1"),
    (lambda: C.runs_for(0.0), "epsilon = 0.0: allowed 0 < epsilon < 1"),
])
def test_bad_arguments_are_one_line(call, message):
    with pytest.raises(ValueError) as err:
        call()
    assert str(err.value) == message


def tiny(vary, runs=6, t_final=0.05, noise=False):
    return {"preset": "nominal", "settings": {"t_final": t_final}, "noise": {"enabled": noise},
            "sweep": {"runs": runs, "seed": 0, "chunk": runs, "block": runs, "vary": vary}}


@pytest.mark.extended  # 19 s on 2 cores: two sweeps compiled
def test_a_sweep_of_random_draws_states_the_bound_and_a_grid_only_per_cell():
    drawn = sweep(tiny({"initial.pose": {"disk": 0.5}}), progress=False, plots=False)
    conf = drawn.summary["confidence"]
    k = conf["runs"] - drawn.summary["bound_held"]
    assert conf["iid"] and conf["runs"] == 6 and conf["violations"] == k
    assert conf["violation_upper"] == C.violation_upper_bound(k, 6)
    assert C.statement(k, 6) in verdict(drawn.summary)

    grid = sweep(tiny({"outer.T_y": {"grid": [0.3, 0.6]}, "initial.pose": {"disk": 0.5}}), progress=False, plots=False)
    conf = grid.summary["confidence"]
    assert not conf["iid"] and "outer.T_y is a grid, not random draws" in conf["assumption"]
    assert conf.get("violation_upper") is None and [c["cell"] for c in conf["cells"]] == [{"outer.T_y": 0.3},
                                                                                         {"outer.T_y": 0.6}]
    assert sum(c["runs"] for c in conf["cells"]) == 6
    line = verdict(grid.summary)
    uppers = sorted(C.format_probability(c["violation_upper"]) for c in conf["cells"])
    span = f"below {uppers[0]}" if uppers[0] == uppers[1] else f"from below {uppers[0]} to below {uppers[1]}"
    assert f"; per grid cell (2 cells, i.i.d. within a cell) violation probability {span} at 95 % confidence" in line
    assert "i.i.d. starts" not in line

    same = sweep(tiny({}), progress=False, plots=False)  # nothing drawn: six copies of one loop
    assert "no confidence bound: nothing is drawn at random (every run is the same closed loop)" in verdict(
        same.summary)


def test_the_confidence_is_a_sweep_key_with_a_range():
    data = tiny({"initial.pose": {"disk": 0.5}})
    data["sweep"]["confidence"] = 0.99
    assert load_sweep(data).table["confidence"] == 0.99
    data["sweep"]["confidence"] = 1.5
    with pytest.raises(fm.ConfigError, match=r"^sweep.confidence = 1.5 is out of range: allowed .*0.0 < confidence < 1.0"):
        load_sweep(data)
