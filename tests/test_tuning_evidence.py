"""Tuning's evidence: the training, held-out and every round's fresh runs are different runs,
with the noise on as well as off, and early stopping stops after exactly ``patience`` steps
without improvement (experiments/tuning.py). No closed loop is run here."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.experiments import tuning
from fmomr_jax.experiments.reparam import Constraint, Reparam
from fmomr_jax.experiments.tune_spec import parse_spec

VARY = {"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]}, "outer.T_x": {"uniform": [0.5, 2.0]}}


def _rows(batch):
    """Each run of a batch as one hashable row of its drawn values."""
    columns = [np.asarray(batch[k]).reshape(len(batch[k]), -1) for k in sorted(batch)]
    return [tuple(row) for row in np.concatenate(columns, axis=1)]


@pytest.mark.parametrize("noise", [False, True])
def test_training_held_out_and_fresh_runs_are_pairwise_disjoint(noise):
    cfg = fm.load_config("nominal", sets=[f"noise.enabled={str(noise).lower()}"])
    spec = parse_spec({"fields": ["outer.T_y"], "train_runs": 40, "held_out_runs": 30, "rounds": 4,
                       "round_runs": 20, "vary": VARY})
    train, held_out = tuning.draw_batches(cfg, spec)
    sets = {"train": _rows(train), "held_out": _rows(held_out)}
    for r in (1, 2, 3):
        sets[f"fresh {r}"] = _rows(tuning.fresh_runs(cfg, spec, r))
    assert [len(v) for v in sets.values()] == [40, 30, 20, 20, 20]
    assert all(len(set(rows)) == len(rows) for rows in sets.values())  # no run twice within one
    names = list(sets)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not set(sets[a]) & set(sets[b]), (a, b)
    if noise:  # each run its own noise seed, none shared across the batches either
        seeds = np.concatenate([train["noise.seed"], held_out["noise.seed"]] +
                               [tuning.fresh_runs(cfg, spec, r)["noise.seed"] for r in (1, 2, 3)])
        assert len(np.unique(seeds)) == len(seeds)


def _plateau_path(spec, best_step):
    """run_path on a loss that falls until ``best_step`` and is flat after it (no step improves)."""
    reparam = Reparam([Constraint("inner.k_d", -math.inf, math.inf)])
    calls = []

    def value_and_grad(u):
        step = len(calls)
        calls.append(step)
        loss = 10.0 - min(step, best_step)  # improves at steps 1 .. best_step, then flat
        return (jnp.asarray(float(loss)), {"status": jnp.zeros(1)}), {"inner.k_d": jnp.asarray(1.0)}

    path = tuning.run_path(value_and_grad, tuning.make_optimizer(spec), reparam, {"inner.k_d": jnp.asarray(0.0)},
                           spec, lambda line: None)
    return path, calls


@pytest.mark.parametrize("patience, best_step", [(1, 0), (3, 2), (5, 4)])
def test_early_stopping_comes_after_exactly_patience_steps_without_improvement(patience, best_step):
    spec = parse_spec({"fields": ["inner.k_d"], "steps": 50, "patience": patience, "min_improvement": 0.0})
    path, calls = _plateau_path(spec, best_step)
    assert path.stopped == f"no improvement for {patience} steps"
    # Steps 0 .. best_step improve; then patience steps without: the last evaluated is best_step + patience.
    assert [row["step"] for row in path.history] == list(range(best_step + patience + 1))
    assert path.best == 10.0 - best_step and len(calls) == best_step + patience + 1


def test_without_a_plateau_the_path_runs_every_step():
    spec = parse_spec({"fields": ["inner.k_d"], "steps": 6, "patience": 2, "min_improvement": 0.0})
    path, calls = _plateau_path(spec, best_step=100)
    assert path.stopped == "steps" and len(path.history) == 7 and len(calls) == 7
