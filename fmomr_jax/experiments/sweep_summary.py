"""A sweep's summary (``summary.json``) and its one-line verdict, from the results table alone.

Failed runs (status diverged or non-finite, :data:`fmomr_jax.STATUS_NAMES`) are counted and
excluded from every fraction and quantile over settling, torque and noise floor; the verdict
counts them as runs where the bound did not hold. Axis fractions "settled by T" are over the
ok runs; "bound held" is over all runs (all three axes settled by their T, status ok).

Noise floor (docs/model.md §8.1): each run reports the rms of |e| over its last second
(``floor_rms.*``). Where the band is below three times that floor, whether the error "stays in
the band" is decided by the noise, not by the controller: the summary counts those runs
(``floor_limited``), gives the fraction without them, and warns. The count is made only with
injected noise on and when the last second lies past every bound T (``window_past_bounds``);
otherwise the "floor" measures an unsettled transient, and the count is left out (None).

The worst run's bound is named as its outer law names it (``worst.bound_label``,
:meth:`~fmomr_jax.OuterLaw.bound_labels`: ``T_y`` for the paper's laws), from the spec's config
and the row's static values alone, so a summary made from a results table on disk (a resumed
or a Dask sweep) names it as one made in memory does.

Confidence (:mod:`fmomr_jax.experiments.confidence`): the runs that did not hold the bound are
the violations; the summary's ``confidence`` gives the exact one-sided upper bound on the
violation probability at ``[sweep] confidence`` (95 % by default) and, with violations, the
two-sided interval. It is given only where the runs are independent draws from the sweep's
distribution; a grid gives it per grid cell, and a sweep that draws nothing gives none (the
reason is written instead).
"""

from __future__ import annotations

import math

import numpy as np

from ..engine.metrics import AXES, STATUS_DIVERGED, STATUS_NONFINITE, STATUS_OK
from . import confidence as C

QUANTILES = (0.0, 0.5, 0.9, 0.99, 1.0)
FLOOR_FACTOR = 3.0


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def _quantiles(values) -> dict | None:
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return None
    return {f"q{round(q * 100):g}": float(np.quantile(values, q)) for q in QUANTILES}


def _fraction(mask):
    mask = np.asarray(mask)
    return float(mask.mean()) if mask.size else None


def needed_columns(names) -> list[str]:
    """The columns the summary, the plots and :func:`fmomr_jax.experiments.sweep.run_config` read (to keep memory low)."""
    from ..config import INPUT_SECTIONS

    metrics = ("status", "run_id", "noise_seed", "peak_torque", "peak_wheel_speed", "within_bound.all")
    per_axis = ("within_bound", "settling_time", "bound", "floor_rms", "e0")
    keep = set(metrics) | {f"{m}.{a}" for m in per_axis for a in AXES}
    return [n for n in names if n in keep or n.split(".")[0] in INPUT_SECTIONS]


def input_columns(table) -> list[str]:
    """The sampled / static input columns of a results table (everything the sweep varied)."""
    from ..config import INPUT_SECTIONS

    return [n for n in table.column_names if n.split(".")[0] in INPUT_SECTIONS]


def _run_inputs(table, row: int) -> dict:
    out: dict = {"run_id": int(_col(table, "run_id")[row]), "noise_seed": int(_col(table, "noise_seed")[row])}
    for name in input_columns(table):
        value = _col(table, name)[row]
        out[name] = value.item() if hasattr(value, "item") else value
    out["e0"] = [float(_col(table, f"e0.{a}")[row]) for a in AXES]
    return out


def summarize(table, spec, timing: dict, reproduce: dict, labels=None) -> dict:
    """``summary.json``'s content. ``table``: the results (pyarrow), ``spec``: the SweepSpec;
    ``labels``: row -> the names its outer law gives its three bounds
    (:func:`~fmomr_jax.experiments.sweep.run_bound_labels`), for the worst run's ``bound_label``;
    None: those of the spec's own outer law, for every row."""
    if labels is None:
        own = bound_labels(spec.config.params.outer)
        labels = lambda row: own  # noqa: E731 - one law for every row
    status = _col(table, "status").astype(int)
    ok = status == STATUS_OK
    band = float(spec.config.data["settings"]["band"])
    within = {a: _col(table, f"within_bound.{a}").astype(bool) for a in AXES}
    within_all = _col(table, "within_bound.all").astype(bool)
    settling = {a: _col(table, f"settling_time.{a}").astype(float) for a in AXES}
    bound = {a: _col(table, f"bound.{a}").astype(float) for a in AXES}
    floor = {a: _col(table, f"floor_rms.{a}").astype(float) for a in AXES}

    # The floor window (the last second) must lie past every bound, or it measures the transient.
    t_final = float(spec.config.data["settings"]["t_final"])
    floor_window_clear = t_final - 1.0 >= max(float(np.max(bound[a])) if len(bound[a]) else 0.0 for a in AXES)
    # Without injected noise a large "floor" is an unsettled transient, not noise: no count.
    noisy = bool(spec.config.data["noise"]["enabled"])
    floor_judged = floor_window_clear and noisy
    limited = np.zeros(len(status), bool)
    if floor_judged:
        for a in AXES:
            limited |= band < FLOOR_FACTOR * floor[a]
    limited &= ok

    summary = {
        "runs": int(len(status)),
        "ok": int(ok.sum()),
        "diverged": int((status == STATUS_DIVERGED).sum()),
        "non_finite": int((status == STATUS_NONFINITE).sum()),
        "band": band,
        "bound_held": int((within_all & ok).sum()),
        "settled_by_T": {**{a: _fraction(within[a][ok]) for a in AXES}, "all": _fraction(within_all[ok])},
        "never_settled": {a: int((ok & np.isnan(settling[a])).sum()) for a in AXES},
        "settling_time_quantiles": {a: _quantiles(settling[a][ok]) for a in AXES},
        "settling_over_T_quantiles": {a: _quantiles(settling[a][ok] / bound[a][ok]) for a in AXES},
        "peak_torque_quantiles": _quantiles(_col(table, "peak_torque")[ok]),
        "peak_wheel_speed_quantiles": _quantiles(_col(table, "peak_wheel_speed")[ok]),
        "noise_floor": {
            "rms_median": {a: (float(np.median(floor[a][ok])) if ok.any() else None) for a in AXES},
            "rms_max": {a: (float(np.max(floor[a][ok])) if ok.any() else None) for a in AXES},
            "window_past_bounds": bool(floor_window_clear),
            "noise_enabled": noisy,
            "floor_limited": int(limited.sum()) if floor_judged else None,
            "settled_by_T_not_floor_limited": _fraction(within_all[ok & ~limited]),
        },
        "confidence": _confidence(table, spec, within_all & ok),
        "worst": _worst(table, ok, settling, bound, labels),
        "failed_examples": [_run_inputs(table, int(i)) | {"status": int(status[i])}
                            for i in np.flatnonzero(~ok)[:5]],
        "timing": timing,
        "reproduce": reproduce,
    }
    summary["warnings"] = _warnings(summary)
    return summary


def bound_entry(violations: int, runs: int, level: float) -> dict:
    """The bounds of ``violations`` in ``runs`` at ``level``: the one-sided upper bound on the
    violation probability, and with violations its two-sided interval and the share's."""
    out: dict = {"runs": runs, "violations": violations, "violation_upper": C.violation_upper_bound(violations, runs, level),
                 "violation_interval": None, "share_interval": None}
    if violations:
        low, high = C.violation_interval(violations, runs, level)
        out["violation_interval"], out["share_interval"] = [low, high], [1.0 - high, 1.0 - low]
    return out


def _confidence(table, spec, held) -> dict:
    """The ``confidence`` entry: the bound over all runs where they are i.i.d., per grid cell
    where a grid is the only thing that is not, else none and why."""
    level = float(spec.table.get("confidence", C.DEFAULT_CONFIDENCE))
    design = C.sampling_design(spec.distributions, bool(spec.config.data["noise"]["enabled"]))
    out: dict = {"level": level, "method": C.METHOD, "iid": design["iid"],
                 "assumption": C.ASSUMPTION if design["iid"] else design["reason"] + (
                     ": the bound holds per grid cell" if design["per_cell"] else ""), "cells": None}
    runs = len(held)
    if design["iid"] and runs:
        out.update(bound_entry(int(runs - held.sum()), runs, level))
    elif design["per_cell"] and runs:
        keys = np.stack([np.asarray(_col(table, path), np.float64).reshape(runs, -1)[:, 0]
                         for path in design["per_cell"]], axis=1)
        cells, index = np.unique(keys, axis=0, return_inverse=True)
        out["cells"] = [{"cell": dict(zip(design["per_cell"], map(float, cell))),
                         **bound_entry(int((~held[index == i]).sum()), int((index == i).sum()), level)}
                        for i, cell in enumerate(cells)]
    return out


def _worst(table, ok, settling, bound, labels) -> dict | None:
    """The ok run and axis with the largest settling time / T (never settled = infinite), with
    the name its outer law gives that bound (``bound_label``)."""
    if not ok.any():
        return None
    ratio = np.stack([np.where(np.isnan(settling[a]), np.inf, settling[a] / bound[a]) for a in AXES], axis=1)
    ratio = np.where(ok[:, None], ratio, -np.inf)
    row, axis = np.unravel_index(int(np.argmax(ratio)), ratio.shape)  # first maximum: lowest run id
    name = AXES[axis]
    value = settling[name][row]
    return {
        "axis": name,
        "settling_time": None if math.isnan(value) else float(value),
        "bound": float(bound[name][row]),
        "bound_label": labels(int(row))[int(axis)],
        "violated": bool(not (value <= bound[name][row])),
        "inputs": _run_inputs(table, int(row)),
    }


def bound_labels(outer) -> tuple[str, str, str]:
    """The names an outer law gives its bounds on x, y and theta
    (:meth:`~fmomr_jax.OuterLaw.bound_labels`: ``("T_x", "T_y", "T_theta")`` for the paper's laws).

    Args:
      outer: the outer law (a concrete instance).

    Returns:
      Three non-empty strings.

    Raises:
      TypeError: the law's ``bound_labels()`` does not return three non-empty strings.
    """
    from ..model.components import describe

    labels = outer.bound_labels()
    if not (isinstance(labels, (tuple, list)) and len(labels) == len(AXES)
            and all(isinstance(label, str) and label for label in labels)):
        raise TypeError(f"components.outer = {describe(type(outer))}: bound_labels() returned {labels!r}: "
                        f"expected three non-empty strings, the names of its bounds on x, y and theta")
    return tuple(labels)  # type: ignore[return-value]


def _warnings(summary) -> list[str]:
    out = []
    nf = summary["noise_floor"]
    if nf["floor_limited"]:
        worst_axis = max(AXES, key=lambda a: nf["rms_max"][a] or 0.0)
        out.append(
            f"band {summary['band']:g} is below {FLOOR_FACTOR:g} x the rms noise floor in {nf['floor_limited']:,} of "
            f"{summary['ok']:,} ok runs (largest floor {nf['rms_max'][worst_axis]:.3g} on {worst_axis}): there "
            f"settling is decided by noise; in the other runs the bound held in "
            f"{_pct(nf['settled_by_T_not_floor_limited'])}")
    failed = summary["diverged"] + summary["non_finite"]
    if failed:
        out.append(f"{failed:,} runs failed ({summary['diverged']:,} diverged, {summary['non_finite']:,} non-finite): "
                   f"excluded from fractions and quantiles, counted as bound not held")
    return out


def _pct(x):
    return "no run (none left)" if x is None else f"{100 * x:.1f} %"


def verdict(summary: dict) -> str:
    """``bound held in 9,871 of 10,000 runs (98.7 %); worst: y settled at 0.81 s > T_y = 0.5 s (e0 = ...)``."""
    runs, held = summary["runs"], summary["bound_held"]
    line = f"bound held in {held:,} of {runs:,} runs ({100 * held / runs:.1f} %)"
    failed = summary["diverged"] + summary["non_finite"]
    if failed:
        line += f"; {failed:,} failed ({summary['diverged']:,} diverged, {summary['non_finite']:,} non-finite)"
    line += _confidence_clause(summary.get("confidence"))
    w = summary["worst"]
    if w is not None:
        e0 = ", ".join(f"{v:.3g}" for v in w["inputs"]["e0"])
        # The law's own name for the bound (summarize's bound_label); a summary without one
        # (written before labels) names it plainly.
        T = f"{w.get('bound_label') or 'the bound on ' + w['axis']} = {w['bound']:g} s"
        if w["settling_time"] is None:
            what = f"{w['axis']} never settled (T: {T})"
        else:
            sign = ">" if w["violated"] else "<="
            what = f"{w['axis']} settled at {w['settling_time']:.3g} s {sign} {T}"
        line += f"; worst: {what} (run {w['inputs']['run_id']}, e0 = [{e0}])"
    return line


def _confidence_clause(conf: dict | None) -> str:
    """``; violation probability below 3.0e-4 at 95 % confidence (...)``, or why there is none."""
    if conf is None:
        return ""
    level = conf["level"]
    if conf["iid"] and conf.get("violation_upper") is not None:
        return "; " + C.statement(conf["violations"], conf["runs"], level)
    if conf["cells"]:
        uppers = [c["violation_upper"] for c in conf["cells"]]
        low, high = C.format_probability(min(uppers)), C.format_probability(max(uppers))
        span = f"below {low}" if low == high else f"from below {low} to below {high}"
        return (f"; per grid cell ({len(uppers)} cells, i.i.d. within a cell) violation probability {span} at "
                f"{100 * level:g} % confidence ({C.METHOD}; summary.json: confidence.cells)")
    return f"; no confidence bound: {conf['assumption']}"


__all__ = ["bound_entry", "bound_labels", "input_columns", "summarize",
           "verdict"]
