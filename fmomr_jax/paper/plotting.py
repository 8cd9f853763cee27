"""Figures of one run: trajectory (paper Fig. 6 style) and errors (Figs. 7-9 style)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..engine.metrics import AXES  # noqa: E402

_UNITS = {"x": "m", "y": "m", "theta": "rad"}


def plot_trajectory(series: dict, path, title: str = "Trajectory"):
    pose, ref = np.asarray(series["pose"]), np.asarray(series["pose_d"])
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    ax.plot(pose[:, 0], pose[:, 1], lw=1.5, label="robot")
    ax.plot(pose[0, 0], pose[0, 1], "o", label="start")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_errors(series: dict, bounds, band: float, path):
    t, e = np.asarray(series["t"]), np.asarray(series["error"])
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, AXES)):
        ax.plot(t, e[:, i], lw=1.2)
        ax.axvline(float(bounds[i]), color="r", ls="--", lw=1, label=f"T = {float(bounds[i]):g} s")
        ax.axhspan(-band, band, color="g", alpha=0.15, label=f"band ±{band:g}")
        ax.set_ylabel(f"e_{name} [{_UNITS[name]}]")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title("Tracking errors")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
