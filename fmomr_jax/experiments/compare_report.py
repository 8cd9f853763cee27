"""A comparison's numbers, tables, figures and verdict (:mod:`fmomr_jax.experiments.compare`).

Per cell (law x scenario), from its sweep's table and its falsifier report (docs/compare.md):

- ``within_bound_share``: the share of the ok runs (not diverged, not non-finite) settled by T on
  all three axes; ``failed``: the runs that diverged or became non-finite;
- ``violations``: the runs that did not hold the bound (failed runs included), and
  ``violation_upper``: the exact one-sided upper bound on the violation probability at
  ``[compare] confidence`` (Clopper-Pearson, the cell's sweep summary's ``confidence``; None
  where the runs are not i.i.d. draws, e.g. a grid in ``[compare.vary]``);
- ``settling_over_T_median``, ``settling_over_T_worst``: median and largest over the ok runs of
  max over the axes of settling_time_i / T_i (a run that never settles counts as infinite);
- ``falsify_worst_margin``: the falsifier's lowest margin rho (< 0: a violation found), and
  ``falsify_violation``;
- ``peak_torque``: the largest ``peak_torque`` of the ok runs (N m); ``mean_torque``: the median
  over the ok runs of each run's ``mean_torque`` (N m);
- ``chattering``: the median over the ok runs of ``torque_variation`` (N m/s);
- ``noise_floor_x``, ``_y``, ``_theta``: the median over the ok runs of ``floor_rms`` (m, m, rad);
- ``holds``: every run ok and within the bound, and the falsifier found no violation.
"""

from __future__ import annotations

import csv
import io
import json
import math
import platform
import sys
from pathlib import Path

import numpy as np

from ..engine.metrics import AXES
from .confidence import format_probability

COLUMNS = ("law", "scenario", "runs", "ok", "failed", "within_bound_share", "violations", "violation_upper",
           "never_settled",
           "settling_over_T_median", "settling_over_T_worst", "falsify_worst_margin", "falsify_violation",
           "peak_torque", "mean_torque", "chattering", "noise_floor_x", "noise_floor_y", "noise_floor_theta", "holds")
"""The columns of ``table.csv``, one row per cell."""

_HEADS = {"within_bound_share": "within bound", "violation_upper": "P(violation) <", "failed": "failed", "settling_over_T_median": "settle/T median",
          "settling_over_T_worst": "settle/T worst", "falsify_worst_margin": "falsifier margin",
          "peak_torque": "peak torque [N m]", "mean_torque": "mean torque [N m]", "chattering": "TV/s [N m/s]",
          "noise_floor_x": "floor x [m]", "noise_floor_y": "floor y [m]", "noise_floor_theta": "floor theta [rad]",
          "holds": "holds"}


def needed_columns() -> list[str]:
    """The columns of a cell's sweep table the metrics and plots read."""
    per_axis = [f"{name}.{axis}" for name in ("settling_time", "bound", "floor_rms", "e0") for axis in AXES]
    return ["run_id", "status", "within_bound.all", "peak_torque", "mean_torque", "torque_variation", *per_axis]


def _col(table, name):
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


def settling_over_T(table) -> np.ndarray:
    """Per run, max over the axes of settling_time / T (inf where an axis never settled)."""
    ratios = []
    for axis in AXES:
        s, T = _col(table, f"settling_time.{axis}").astype(float), _col(table, f"bound.{axis}").astype(float)
        ratios.append(np.where(np.isnan(s), np.inf, s / T))
    return np.max(np.stack(ratios), axis=0)


def _median(x) -> float | None:
    return float(np.median(x)) if len(x) else None


def cell_metrics(table, report: dict | None, budget: int, methods, confidence: dict | None = None) -> dict:
    """One cell's metrics (the module docstring defines each) from its sweep table and search report.

    Args:
      table: the cell's sweep table (a ``pyarrow.Table`` with :func:`needed_columns`).
      report: the falsifier's ``report.json`` content, or None when the cell was not searched.
      budget: the falsifier's budget per method.
      methods: the falsifier's methods.
      confidence: the cell's sweep summary's ``confidence`` entry (None: no bound).

    Returns:
      ``{name: value}``, plain Python numbers (None where no ok run defines it), with ``holds``.
    """
    status = _col(table, "status")
    ok = status == 0
    n_ok = int(ok.sum())
    within = _col(table, "within_bound.all").astype(bool)[ok]
    ratio = settling_over_T(table)[ok]
    floor = {axis: _median(_col(table, f"floor_rms.{axis}")[ok]) for axis in AXES}
    margin = None if report is None else float(report["worst"]["margin"])
    violation = None if margin is None else bool(margin < 0)
    metrics = {
        "runs": int(status.size), "ok": n_ok, "failed": int(status.size - n_ok),
        "diverged": int(np.sum(status == 1)), "non_finite": int(np.sum(status == 2)),
        "within_bound_share": float(within.mean()) if n_ok else None,
        "violations": int(status.size - within.sum()),
        "violation_upper": (confidence or {}).get("violation_upper"),
        "confidence_level": (confidence or {}).get("level"),
        "never_settled": int(np.sum(np.isinf(ratio))),
        "settling_over_T_median": _median(ratio), "settling_over_T_worst": float(ratio.max()) if n_ok else None,
        "falsify_worst_margin": margin, "falsify_violation": violation,
        "falsify_method": None if report is None else report["worst"]["method"],
        "falsify_budget": budget * len(methods) if report is not None else 0,
        "peak_torque": float(_col(table, "peak_torque")[ok].max()) if n_ok else None,
        "mean_torque": _median(_col(table, "mean_torque")[ok]),
        "chattering": _median(_col(table, "torque_variation")[ok]),
        **{f"noise_floor_{axis}": floor[axis] for axis in AXES},
    }
    metrics["holds"] = bool(n_ok == status.size and within.all() and not violation)
    return metrics


def jsonable(x):
    """``x`` with numpy scalars as Python numbers, inf as the string ``"inf"`` and NaN as None
    (JSON has neither).

    Args:
      x: nested dicts, lists and numbers.

    Returns:
      The same structure, JSON-serialisable.
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return None if math.isnan(x) else ("inf" if x == math.inf else ("-inf" if x == -math.inf else x))
    return x


def from_json(metrics: dict) -> dict:
    """A cell's metrics read back from ``cell.json``: :func:`jsonable`'s ``"inf"`` as a float again.

    Args:
      metrics: ``{name: value}`` as ``cell.json`` holds them.

    Returns:
      The same, as :func:`cell_metrics` returned them.
    """
    return {k: float(v) if v in ("inf", "-inf") else v for k, v in metrics.items()}


def holds_by_law(spec, cells: dict) -> dict:
    """``{law: [scenarios where it holds its bound]}``."""
    return {law: [s for s in spec.scenarios if cells[law][s]["holds"]] for law in spec.laws}


def verdict(spec, cells: dict) -> str:
    """The last line: the law (all of them, on a tie) that holds its bound in the most scenarios.

    Args:
      spec: the :class:`~fmomr_jax.experiments.compare.CompareSpec`.
      cells: ``{law: {scenario: metrics}}``.

    Returns:
      One line of text.
    """
    held = holds_by_law(spec, cells)
    most = max(len(v) for v in held.values())
    n = len(spec.scenarios)
    if most == 0:
        return f"no law holds its bound in any of the {n} scenarios"
    best = [law for law, v in held.items() if len(v) == most]
    where = "; ".join(f"{law}: {', '.join(held[law])}" for law in best)
    each = " each" if len(best) > 1 else ""
    return f"holds its bound in the most scenarios ({most} of {n}{each}): {', '.join(best)} ({where})"


def _cell(value) -> str:
    """A number as table.csv writes it: the shortest repr that round-trips; empty for None."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    return str(value)


def table_csv(spec, cells: dict) -> str:
    """``table.csv``: one row per cell, :data:`COLUMNS`."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    for law, scenario in spec.cells():
        m = cells[law][scenario]
        writer.writerow([law, scenario] + [_cell(m.get(c)) for c in COLUMNS[2:]])
    return buf.getvalue()


def _short(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "inf"
    return str(value)


def _bound(value) -> str:
    return "-" if value is None else format_probability(value)


def table_md(spec, cells: dict, tuned: dict, line: str) -> str:
    """``table.md``: per scenario, a table of laws x metrics; the tuned values; the verdict last."""
    lines = ["# Comparison of laws", ""]
    if spec.source:
        lines += [f"From `{spec.source}`: {spec.runs} runs per cell, seed {spec.seed} in every cell, falsifier "
                  f"{' + '.join(spec.falsify_methods)} at {spec.falsify_budget} simulations each per cell.", ""]
    lines += [f"P(violation) <: the exact one-sided upper bound on the probability that a start drawn from the "
              f"set misses the bound, at {100 * spec.confidence:g} % confidence (Clopper-Pearson, failed runs "
              f"counted as violations; - where the runs are not i.i.d. draws).", ""]
    heads = list(_HEADS)
    for scenario in spec.scenarios:
        overrides = ", ".join(f"`{k} = {v!r}`" for k, v in spec.scenarios[scenario].items()) or "the base config"
        lines += [f"## {scenario}", "", overrides, "",
                  "| law | " + " | ".join(_HEADS[h] for h in heads) + " |",
                  "|---|" + "---|" * len(heads)]
        for law in spec.laws:
            m = cells[law][scenario]
            lines.append(f"| {law} | " + " | ".join(_bound(m.get(h)) if h == "violation_upper" else _short(m.get(h))
                                                    for h in heads) + " |")
        lines.append("")
    if tuned:
        lines += ["## Tuned values", "", f"Tuned in `{spec.tune_scenario}` with the gradient tuner "
                  f"({', '.join(f'{k} = {v}' for k, v in sorted(spec.tune.items()))}).", "",
                  "| law | field | tuned |", "|---|---|---|"]
        for law, values in tuned.items():
            for path, value in values.items():
                lines.append(f"| {law} | `{path}` | {value} |")
        lines.append("")
    lines += [line, ""]
    return "\n".join(lines)


def heatmap(spec, cells: dict) -> bytes:
    """``heatmap.png``: laws x scenarios, the share within the bound, annotated (a check mark
    where the law holds, ``F`` where the falsifier found a violation)."""
    from matplotlib.figure import Figure  # no pyplot: no backend, no global figure state

    from .sweep_plots import figure_png

    laws, scenarios = list(spec.laws), list(spec.scenarios)
    share = np.array([[np.nan if cells[law][s]["within_bound_share"] is None else cells[law][s]["within_bound_share"]
                       for s in scenarios] for law in laws])
    fig = Figure(figsize=(1.3 * len(scenarios) + 2.5, 0.5 * len(laws) + 1.5))
    ax = fig.subplots()
    image = ax.imshow(share, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    for i, law in enumerate(laws):
        for j, s in enumerate(scenarios):
            m = cells[law][s]
            mark = " ok" if m["holds"] else (" F" if m["falsify_violation"] else "")
            text = "-" if np.isnan(share[i, j]) else f"{share[i, j]:.3f}{mark}"
            ax.text(j, i, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(scenarios)), scenarios, rotation=30, ha="right")
    ax.set_yticks(range(len(laws)), laws)
    ax.set_title("share of runs within the bound (ok: holds; F: falsifier found a violation)", fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.04)
    fig.tight_layout()
    return figure_png(fig)


def settling_plot(spec, law: str, tables: dict) -> bytes:
    """``settling_vs_e0/LAW.png``: max over the axes of settling / T against the initial position
    error |(e0_x, e0_y)|, one colour per scenario; a run that never settled is drawn at the top."""
    from matplotlib.figure import Figure  # no pyplot: no backend, no global figure state

    from .sweep_plots import figure_png

    fig = Figure(figsize=(6.5, 4.0))
    ax = fig.subplots()
    finite_top = 1.0
    data = {}
    for scenario in spec.scenarios:
        table = tables[law, scenario]
        ok = _col(table, "status") == 0
        e0 = np.hypot(_col(table, "e0.x"), _col(table, "e0.y"))[ok]
        ratio = settling_over_T(table)[ok]
        data[scenario] = (e0, ratio)
        if np.isfinite(ratio).any():
            finite_top = max(finite_top, float(ratio[np.isfinite(ratio)].max()))
    top = 1.1 * finite_top
    for scenario, (e0, ratio) in data.items():
        never = ~np.isfinite(ratio)
        points = ax.scatter(e0[~never], ratio[~never], s=6, alpha=0.6, label=scenario)
        if never.any():
            ax.scatter(e0[never], np.full(never.sum(), top), s=10, marker="^", color=points.get_facecolor()[0])
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("initial position error |e0| [m]")
    ax.set_ylabel("max over axes of settling time / T")
    ax.set_title(f"{law}: settling / T (triangles at the top: never settled)", fontsize=9)
    ax.legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    return figure_png(fig)


def provenance(spec) -> dict:
    """Versions, machine and command line, as the sweep's summary records them."""
    import os

    import jax
    import pyarrow

    from .. import __version__

    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"source": spec.source, "fmomr_jax": __version__, "jax": jax.__version__,
            "jaxlib": __import__("jaxlib").__version__, "numpy": np.__version__, "pyarrow": pyarrow.__version__,
            "python": platform.python_version(), "platform": platform.platform(),
            "devices": [str(d) for d in jax.local_devices()], "loadavg": load,
            "command": " ".join(sys.argv) if sys.argv and sys.argv[0] else ""}


def finish(spec, cells: dict, tables: dict, tuned: dict, timing: dict, out: Path | None, plots: bool = True):
    """Every cell is done: the verdict, the tables, compare.json and (with ``out``) the files.

    Args:
      spec: the :class:`~fmomr_jax.experiments.compare.CompareSpec`.
      cells: ``{law: {scenario: metrics}}``.
      tables: ``{(law, scenario): sweep table}``, for the plots.
      tuned: ``{law: {path: value}}`` in tuned mode, else empty.
      timing: wall time, compile time, compilations, cells computed and reused.
      out: the output directory, or None.
      plots: write the PNG figures.

    Returns:
      ``(summary, verdict, table_md)``: ``compare.json``'s content, the last line, ``table.md``'s text.
    """
    from .sweep_store import atomic_write

    line = verdict(spec, cells)
    md = table_md(spec, cells, tuned, line)
    held = holds_by_law(spec, cells)
    summary = {"laws": list(spec.laws), "scenarios": {s: spec.scenarios[s] for s in spec.scenarios},
               "law_overrides": spec.laws, "cells": cells, "holds": held,
               "best": [law for law, v in held.items() if len(v) == max(len(x) for x in held.values())],
               "verdict": line, "tuned": tuned, "tune": {"scenario": spec.tune_scenario, **spec.tune} if tuned else None,
               "sizes": {"runs": spec.runs, "seed": spec.seed, "chunk": spec.chunk, "block": spec.block,
                         "falsify_budget": spec.falsify_budget, "falsify_methods": list(spec.falsify_methods)},
               "vary": spec.vary, "base": spec.base, "sets": list(spec.sets), "timing": timing,
               "reproduce": provenance(spec)}
    if out is not None:
        atomic_write(out / "table.md", md.encode())
        atomic_write(out / "table.csv", table_csv(spec, cells).encode())
        if plots:
            atomic_write(out / "heatmap.png", heatmap(spec, cells))
            (out / "settling_vs_e0").mkdir(exist_ok=True)
            for law in spec.laws:
                atomic_write(out / "settling_vs_e0" / f"{law}.png", settling_plot(spec, law, tables))
        atomic_write(out / "compare.json", (json.dumps(jsonable(summary), indent=1) + "\n").encode())
    return summary, line, md


__all__ = ["COLUMNS", "cell_metrics", "finish", "from_json", "heatmap", "holds_by_law", "jsonable", "needed_columns",
           "provenance", "settling_over_T", "settling_plot", "table_csv", "table_md", "verdict"]
