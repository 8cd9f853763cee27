"""A run's results as tables, JSON, plain Python values, DataFrames and plots: the helpers
behind :meth:`SimulationResult.to_dataframe` and :meth:`SimulationResult.plot`, and the
``fmomr simulate`` output. It imports the engine's leaves (axes, devices, metrics) only, so the
closed loop can call it without an import cycle."""

from __future__ import annotations

import math

import numpy as np

from ..params import POSE_COLUMNS, Params, config_path, leaf_path
from .metrics import AXES, STATUS_NAMES, metric_columns


def _float(x):
    x = float(x)
    return None if math.isnan(x) else x


def metrics_to_dict(metrics: dict) -> dict:
    """The ``metrics.json`` layout of one (unbatched) run: plain Python values, NaN as None.

    Args:
      metrics: an unbatched run's metrics (``SimulationResult.metrics``).

    Returns:
      ``{"status": name, "axes": {axis: {"e0", "settling_time", "bound", "predicted",
      "within_bound", "overshoot", "iae", "ise", "itae", "floor_rms", "floor_peak"}},
      "peak_torque", "peak_wheel_speed", "mean_torque", "torque_variation"}``.
    """
    m = {k: np.asarray(v) for k, v in metrics.items()}
    axes = {}
    for i, axis in enumerate(AXES):
        axes[axis] = {
            "e0": _float(m["e0"][i]),
            "settling_time": _float(m["settling_time"][i]),
            "bound": _float(m["bound"][i]),
            "predicted": _float(m["predicted"][i]),
            "within_bound": bool(m["within_bound"][i]),
            "overshoot": _float(m["overshoot"][i]),
            "iae": _float(m["iae"][i]),
            "ise": _float(m["ise"][i]),
            "itae": _float(m["itae"][i]),
            "floor_rms": _float(m["floor_rms"][i]),
            "floor_peak": _float(m["floor_peak"][i]),
        }
    return {
        "status": STATUS_NAMES[int(m["status"])],
        "axes": axes,
        "peak_torque": _float(m["peak_torque"]),
        "peak_wheel_speed": _float(m["peak_wheel_speed"]),
        "mean_torque": _float(m["mean_torque"]),
        "torque_variation": _float(m["torque_variation"]),
    }


def format_table(summary: dict) -> str:
    """A fixed-width table of :func:`metrics_to_dict`'s output, as ``fmomr simulate`` prints it.

    Args:
      summary: :func:`metrics_to_dict`'s output.

    Returns:
      The table's lines, one per axis and one for the status and peaks, as one string.
    """

    def num(x, fmt="{:.4g}"):
        return "never" if x is None else fmt.format(x)

    head = f"{'axis':<6}{'e0':>10}{'settle [s]':>12}{'T [s]':>8}{'t_b [s]':>10}{'by T':>6}" \
           f"{'overshoot':>11}{'IAE':>11}{'ISE':>11}{'ITAE':>11}"
    lines = [head, "-" * len(head)]
    for axis, a in summary["axes"].items():
        lines.append(
            f"{axis:<6}{num(a['e0']):>10}{num(a['settling_time']):>12}{num(a['bound']):>8}"
            f"{('-' if a['predicted'] is None else num(a['predicted'])):>10}"  # None: the law predicts nothing
            f"{('yes' if a['within_bound'] else 'no'):>6}{num(a['overshoot']):>11}"
            f"{num(a['iae']):>11}{num(a['ise']):>11}{num(a['itae']):>11}"
        )
    lines.append(f"status: {summary['status']}    peak torque: {num(summary['peak_torque'])} N m    "
                 f"peak wheel speed: {num(summary['peak_wheel_speed'])} rad/s")
    return "\n".join(lines)


def input_columns(params: Params) -> dict:
    """The batched fields of ``params`` as flat columns: a ``(B,)`` field keeps its path, a
    ``(B, n)`` one becomes ``path[0]`` ... ``path[n-1]`` (the start pose: ``initial.pose.x``,
    ``initial.pose.y``, ``initial.pose.theta``, as in the sweep tables).

    Args:
      params: a batched :class:`~fmomr_jax.Params`.

    Returns:
      ``{column: array of B}`` for its batched fields only.
    """
    import jax

    from .axes import batch_axes
    from .devices import axes_of_leaves

    cols = {}
    axes = batch_axes(params)
    for (path, leaf), axis in zip(jax.tree_util.tree_leaves_with_path(params), axes_of_leaves(params, axes)):
        if axis is None:
            continue
        name = config_path(params, leaf_path(path))
        values = np.asarray(leaf)
        if values.ndim == 1:
            cols[name] = values
        elif name == "initial.pose":
            cols.update({column: values[:, i] for i, column in enumerate(POSE_COLUMNS)})
        else:
            flat = values.reshape(values.shape[0], -1)
            cols.update({f"{name}[{i}]": flat[:, i] for i in range(flat.shape[1])})
    return cols


def to_dataframe(result, params: Params | None = None):
    """One row per run of a :class:`~fmomr_jax.SimulationResult` (an unbatched result is one
    row): the batched inputs of ``params`` (when given), then the metrics and the status.
    Needs pandas, the package's ``pandas`` extra (``pip install 'fmomr_jax[pandas]'``).

    Args:
      result: a :class:`~fmomr_jax.SimulationResult`, batched or not.
      params: the batched :class:`~fmomr_jax.Params` it came from (its batched fields become
        columns); None: the metrics only.

    Returns:
      A ``pandas.DataFrame``: ``run``, the inputs, each metric per axis (``settling_time.x``
      ...), ``status``, ``status_name``, ``within_bound.all``.

    Raises:
      ImportError: pandas is not installed.
    """
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("SimulationResult.to_dataframe needs pandas: pip install 'fmomr_jax[pandas]' "
                          "(or pip install pandas)") from None
    import jax

    metrics = {k: np.asarray(v) for k, v in result.metrics.items()}
    if metrics["status"].ndim == 0:  # one run: a batch of one
        metrics = jax.tree_util.tree_map(lambda x: x[None], metrics)
    cols = {"run": np.arange(metrics["status"].shape[0])}
    if params is not None:
        cols.update(input_columns(params))
    cols.update(metric_columns(metrics))
    return pd.DataFrame(cols)


def plot_result(result, ax=None):
    """Settling time against |e0| per axis for a batch (bound T dashed, the first run's when T
    varies; failed runs left out), or the three errors over time of one recorded run.

    Args:
      result: a :class:`~fmomr_jax.SimulationResult`: a batch, or one run recorded with
        ``settings.record``.
      ax: the matplotlib axes to draw on; None: a new figure.

    Returns:
      The matplotlib axes.

    Raises:
      ValueError: one run without its time series.
    """
    import matplotlib.pyplot as plt

    metrics = {k: np.asarray(v) for k, v in result.metrics.items()}
    one_run = metrics["status"].ndim == 0
    if one_run and result.series is None:
        raise ValueError("SimulationResult.plot of one run needs its time series: simulate with "
                         "settings.record = True")
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4))
    if one_run:
        t, e = np.asarray(result.series["t"]), np.asarray(result.series["error"])
        for i, axis in enumerate(AXES):
            ax.plot(t, e[:, i], lw=1.2, label=f"e_{axis}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("tracking error [m, m, rad]")
        ax.legend()
        return ax
    ok = metrics["status"] == 0
    for i, axis in enumerate(AXES):
        line, = ax.plot(np.abs(metrics["e0"][ok, i]), metrics["settling_time"][ok, i], ".", ms=3,
                        label=f"{axis} ({int(ok.sum())} ok runs)")
        ax.axhline(float(metrics["bound"].reshape(-1, 3)[0, i]), color=line.get_color(), ls="--", lw=1)
    ax.set_xlabel("|e0| [m, m, rad]")
    ax.set_ylabel("settling time [s] (dashed: T)")
    ax.legend()
    return ax
