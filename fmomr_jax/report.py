"""Turning a run's metrics into tables, JSON and plain Python values."""

from __future__ import annotations

import math

import numpy as np

from .metrics import AXES, STATUS_NAMES


def _float(x):
    x = float(x)
    return None if math.isnan(x) else x


def metrics_to_dict(metrics: dict) -> dict:
    """The ``metrics.json`` layout of one (unbatched) run."""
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
    }


def format_table(summary: dict) -> str:
    """A fixed-width table of :func:`metrics_to_dict`'s output."""

    def num(x, fmt="{:.4g}"):
        return "never" if x is None else fmt.format(x)

    head = f"{'axis':<6}{'e0':>10}{'settle [s]':>12}{'T [s]':>8}{'t_b [s]':>10}{'by T':>6}" \
           f"{'overshoot':>11}{'IAE':>11}{'ISE':>11}{'ITAE':>11}"
    lines = [head, "-" * len(head)]
    for axis, a in summary["axes"].items():
        lines.append(
            f"{axis:<6}{num(a['e0']):>10}{num(a['settling_time']):>12}{num(a['bound']):>8}"
            f"{num(a['predicted']):>10}{('yes' if a['within_bound'] else 'no'):>6}{num(a['overshoot']):>11}"
            f"{num(a['iae']):>11}{num(a['ise']):>11}{num(a['itae']):>11}"
        )
    lines.append(f"status: {summary['status']}    peak torque: {num(summary['peak_torque'])} N m    "
                 f"peak wheel speed: {num(summary['peak_wheel_speed'])} rad/s")
    return "\n".join(lines)
