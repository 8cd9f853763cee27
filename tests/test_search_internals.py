"""Internals of the falsifier and of the exact step that no end-to-end test looks at: CMA-ES's
fitness (the margin at the projection plus the squared distance to the set), and the exact
step's guard |u| <= |e| when a predefined-time function's inverse rounds up."""

import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.experiments.falsification import cmaes_fitness
from fmomr_jax.experiments.search_space import parse_space
from fmomr_jax.model.predefined_time import exact_step


def test_cmaes_fitness_is_the_margin_plus_the_squared_distance_never_below_it():
    data = fm.load_config("nominal").data
    space = parse_space({"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]},
                         "outer.T_y": {"uniform": [0.3, 0.6]}}, data)
    rng = np.random.default_rng(5)
    z = rng.normal(0.5, 1.0, (400, space.dim))  # inside and outside the set
    projected = space.project(z)
    margin = rng.normal(0.0, 1.0, 400)
    fitness = cmaes_fitness(margin, z, projected)
    np.testing.assert_allclose(fitness, margin + np.sum((z - projected) ** 2, axis=1), rtol=0, atol=0)
    assert np.all(fitness >= margin)
    inside = space.contains(z)
    assert inside.any() and (~inside).any()
    np.testing.assert_array_equal(fitness[inside], margin[inside])
    assert np.all(fitness[~inside] > margin[~inside])


def _g(r):
    return r / (1.0 + r)  # increasing, g(0) = 0, below 1


def _g_inverse_rounding_up(y):
    return y / (1.0 - y) * (1.0 + 1e-6) + 1e-9  # the true inverse, a little too large


@pytest.mark.parametrize("dt_over_T", [1e-12, 1e-9, 1e-3, 0.5])
def test_the_exact_step_never_goes_beyond_the_error_under_an_inverse_that_rounds_up(dt_over_T):
    e = jnp.asarray(np.concatenate([-np.logspace(-12, 1, 200), np.logspace(-12, 1, 200), [0.0]]))
    step = np.asarray(exact_step(_g, _g_inverse_rounding_up, e, 1.0, dt_over_T))
    assert np.all(np.abs(step) <= np.abs(np.asarray(e)))
    assert np.all(np.sign(step) * np.sign(np.asarray(e)) >= 0)  # never across zero
    if dt_over_T <= 1e-9:  # a tiny step: the rounded-up inverse exceeds |e|, the guard holds it at |e|
        clamped = np.abs(step) == np.abs(np.asarray(e))
        assert clamped[np.abs(np.asarray(e)) > 1e-3].all()
