"""Labels and verdicts from the components (issue 43, item 5): the sweep's verdict line names the
worst run's bound as its outer law does (``OuterLaw.bound_labels``), never from hard-coded
names; the paper's laws keep ``T_x``, ``T_y``, ``T_theta``; and a summary made from a results
table on disk (a resumed sweep) names it as one made in memory.

The user laws are this module's (named by import path, ``test_bound_labels:Tau``); 0.2 s
horizons and 6 runs keep it short.
"""

import json
from typing import Any

import jax.numpy as jnp
import pytest
from helpers import tiny_sweep

import fmomr_jax as fm
from fmomr_jax.experiments.sweep import load_sweep, run_bound_labels, sweep
from fmomr_jax.experiments.sweep_summary import summarize, verdict

QUIET = dict(progress=False, plots=False, log=lambda line: None)
AXES = ("x", "y", "theta")


@fm.component
class Tau(fm.OuterLaw):
    """v = k e + feedforward, with a bound of its own (one time for all three axes) and its name."""

    k: Any = fm.param(4.0, low=0.0, unit="1/s")
    tau: Any = fm.param(0.15, low=0.0, unit="s")

    def twist(self, error, feedforward, context):
        return self.k * error + feedforward

    def settling_bound(self):
        return jnp.stack([self.tau, self.tau, self.tau])

    def bound_labels(self):
        return ("tau_x", "tau_y", "tau_theta")


@fm.component
class Unnamed(Tau):
    """The same law, its bound not named: the labels say whose bound it is."""

    def bound_labels(self):
        return fm.OuterLaw.bound_labels(self)


@fm.component
class Shifted(fm.OuterLaw):
    """Fields named T_x, T_y, T_theta, but a settling_bound of its own (not those fields)."""

    k: Any = fm.param(4.0, low=0.0, unit="1/s")
    T_x: Any = fm.param(1.0, low=0.0, unit="s")
    T_y: Any = fm.param(0.5, low=0.0, unit="s")
    T_theta: Any = fm.param(1.0, low=0.0, unit="s")

    def twist(self, error, feedforward, context):
        return self.k * error + feedforward

    def settling_bound(self):
        return 0.5 * jnp.stack([self.T_x, self.T_y, self.T_theta])


@fm.component
class BadLabels(Tau):
    def bound_labels(self):
        return ("tau",)


def law_sweep(law: str | None, **sweep_changes) -> dict:
    """The tiny sweep (start disk and torque limit drawn), with the outer law ``law`` of this module."""
    data = tiny_sweep(**{"runs": 6, "chunk": 3, "block": 4, "seed": 3, **sweep_changes})
    if law is not None:
        data["components"] = {"outer": f"test_bound_labels:{law}"}
    return data


def test_the_outer_laws_name_their_bounds():
    paper = fm.load_config("nominal").params.outer
    assert paper.bound_labels() == ("T_x", "T_y", "T_theta")
    smc = fm.load_config("nominal", sets=["components.controller=smc"]).params.outer
    assert isinstance(smc, fm.ProportionalOuter) and smc.bound_labels() == ("T_x", "T_y", "T_theta")
    assert Tau().bound_labels() == ("tau_x", "tau_y", "tau_theta")
    assert Unnamed().bound_labels() == ("the law's bound on x", "the law's bound on y", "the law's bound on theta")
    # Fields named T_y are not its bound when the law computes another: no label claims they are.
    assert Shifted().bound_labels() == ("the law's bound on x", "the law's bound on y", "the law's bound on theta")


def test_a_user_law_names_its_bound_in_the_verdict_in_memory_and_from_disk(tmp_path):
    spec = load_sweep(law_sweep("Tau"))
    result = sweep(spec, **QUIET)
    worst = result.summary["worst"]
    label = dict(zip(AXES, ("tau_x", "tau_y", "tau_theta")))[worst["axis"]]
    assert worst["bound_label"] == label and worst["bound"] == 0.15
    assert f" {label} = 0.15 s" in result.verdict
    assert "T_" not in result.verdict
    # Written to disk: summary.json carries the label; a resumed sweep (its summary made from the
    # results table read back, as on a Dask cluster) gives the same verdict line.
    out = tmp_path / "out"
    written = sweep(spec, out=out, **QUIET)
    assert json.loads((out / "summary.json").read_text())["worst"]["bound_label"] == label
    resumed = sweep(load_sweep(law_sweep("Tau")), out=out, resume=True, **QUIET)
    assert resumed.verdict == written.verdict == result.verdict
    # The summary of the table alone, with the spec (what summary.json is made of).
    again_spec = load_sweep(law_sweep("Tau"))
    again = summarize(written.table, again_spec, {}, {}, lambda row: run_bound_labels(again_spec, written.table, row))
    assert verdict(again) == result.verdict


def test_a_law_with_its_own_bound_and_no_label_is_named_honestly():
    result = sweep(load_sweep(law_sweep("Unnamed")), **QUIET)
    axis = result.summary["worst"]["axis"]
    assert f"the law's bound on {axis} = 0.15 s" in result.verdict
    assert "T_" not in result.verdict


def test_the_label_of_a_static_group_is_its_own_law_s():
    """Static values split the runs into groups; the worst run's label comes from its group's
    law, found from the row's static columns (here the discretization, the law the same)."""
    data = law_sweep("Tau")
    data["sweep"]["vary"]["settings"] = {"discretization": {"choice": ["exact", "explicit"]}}
    result = sweep(load_sweep(data), **QUIET)
    assert result.summary["worst"]["bound_label"].startswith("tau_")
    assert " tau_" in result.verdict


def test_the_paper_law_keeps_T_y():
    # The README's verdict line (worst: y settled at 0.118 s <= T_y = 0.5 s) is made so.
    result = sweep(load_sweep(law_sweep(None)), **QUIET)
    worst = result.summary["worst"]
    assert worst["bound_label"] == {"x": "T_x", "y": "T_y", "theta": "T_theta"}[worst["axis"]]
    assert f"{worst['bound_label']} = {worst['bound']:g} s" in result.verdict
    summary = {"runs": 1, "bound_held": 1, "diverged": 0, "non_finite": 0, "confidence": None,
               "worst": {"axis": "y", "settling_time": 0.118, "bound": 0.5, "bound_label": "T_y", "violated": False,
                         "inputs": {"run_id": 9184, "e0": [1.63, 1.15, -1.52]}}}
    assert verdict(summary).endswith("worst: y settled at 0.118 s <= T_y = 0.5 s (run 9184, e0 = [1.63, 1.15, -1.52])")


def test_bad_labels_are_refused_before_anything_compiles():
    with pytest.raises(TypeError, match=r"^components.outer = test_bound_labels:BadLabels: bound_labels\(\) "
                                        r"returned \('tau',\): expected three non-empty strings"):
        load_sweep(law_sweep("BadLabels"))
