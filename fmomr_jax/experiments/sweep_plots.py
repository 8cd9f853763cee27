"""Figures of a sweep, from the results table: settling against initial error, a histogram of
settling time / T, and a map of where the bound holds over the first two varied fields.

The analytic curves are the laws' nominal band-entry time t_b(e0) = T (g(|e0|) - g(b)), (29)-(31)
with the paper's h (:meth:`~fmomr_jax.model.controllers.PaperOuter.band_entry_time`), and the bound T itself.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..engine.metrics import AXES  # noqa: E402

_UNITS = {"x": "m", "y": "m", "theta": "rad"}


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def analytic_curves(spec, e0_max: dict, points: int = 200) -> dict:
    """``{axis: (e0 grid, t_b(e0), T)}`` of the laws' own prediction at the base config's values
    (the paper's t_b (29)-(31) for its laws); None for an axis whose curve the sweep varies."""
    import jax.numpy as jnp

    from ..engine.closed_loop import band_entry_curve, settling_bound

    varied = {d.path for d in spec.distributions}
    params, settings = spec.config.params, spec.config.settings
    band = settings.band
    per_axis = {axis: {f"outer.T_{axis}", f"predefined_time.m_{axis}", f"predefined_time.sigma_{axis}"}
                for axis in AXES}
    # A varied field of the outer law or the function that is not one axis's own moves every curve.
    moving = any(p.split(".")[0] in ("outer", "predefined_time") and not any(p in names for names in per_axis.values())
                 for p in varied)
    top = max(max(float(v) for v in e0_max.values()), 2 * band)
    grid = np.linspace(0.0, top, points)
    t_b = np.asarray(band_entry_curve(params, settings, jnp.asarray(grid)))
    T = np.asarray(settling_bound(params))
    out: dict[str, tuple | None] = {}
    for i, axis in enumerate(AXES):
        if moving or varied & per_axis[axis] or not np.all(np.isfinite(t_b[:, i])):
            out[axis] = None
            continue
        keep = grid <= max(float(e0_max[axis]), 2 * band)
        out[axis] = (grid[keep], t_b[keep, i], float(T[i]))
    return out


def figure_png(fig) -> bytes:
    """A matplotlib figure as PNG bytes (110 dpi), the figure closed (the sweep's and the
    comparison's figures are written through it).

    Args:
      fig: a ``matplotlib.figure.Figure``.

    Returns:
      The PNG file's bytes.
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def settling_vs_e0(table, spec) -> bytes:
    ok = _col(table, "status") == 0
    e0 = {a: np.abs(_col(table, f"e0.{a}")) for a in AXES}
    curves = analytic_curves(spec, {a: (e0[a][ok].max() if ok.any() else 1.0) for a in AXES})
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, axis in zip(axes, AXES):
        ts = _col(table, f"settling_time.{axis}")
        within = _col(table, f"within_bound.{axis}").astype(bool)
        never = ok & np.isnan(ts)
        ax.scatter(e0[axis][ok & within], ts[ok & within], s=3, alpha=0.4, label="settled by T")
        late = ok & ~within & ~never
        if late.any():
            ax.scatter(e0[axis][late], ts[late], s=5, color="r", label=f"after T ({late.sum()})")
        top = np.nanmax(ts[ok]) if np.isfinite(ts[ok]).any() else 1.0
        if never.any():
            ax.scatter(e0[axis][never], np.full(never.sum(), 1.05 * top), marker="^", s=8, color="k",
                       label=f"never ({never.sum()})")
        if curves[axis] is not None:
            grid, t_b, T = curves[axis]
            ax.plot(grid, t_b, "g-", lw=1.5, label="t_b(e0) nominal")
            ax.axhline(T, color="k", ls="--", lw=1, label=f"T = {T:g} s")
        ax.set_xlabel(f"|e0_{axis}| [{_UNITS[axis]}]")
        ax.set_ylabel("settling time [s]")
        ax.set_title(f"{axis} (band {spec.config.data['settings']['band']:g})")
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return figure_png(fig)


def settling_hist(table, spec) -> bytes:
    ok = _col(table, "status") == 0
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, axis in zip(axes, AXES):
        ratio = (_col(table, f"settling_time.{axis}") / _col(table, f"bound.{axis}"))[ok]
        finite = ratio[np.isfinite(ratio)]
        if finite.size:
            ax.hist(finite, bins=50, color="tab:blue")
        ax.axvline(1.0, color="r", ls="--", lw=1, label="settling = T")
        ax.set_xlabel(f"settling time / T ({axis})")
        ax.set_ylabel("runs")
        never = int(np.isnan(ratio).sum())
        ax.set_title(f"{axis}: {never} never settled" if never else axis)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return figure_png(fig)


def map_coordinate(table, dist) -> tuple[np.ndarray, str, str]:
    """(values, label, scale) of a varied field for the violation map; the disk maps to |position error|."""
    if dist.path == "initial.pose":
        x, y = _col(table, "initial.pose.x"), _col(table, "initial.pose.y")
        return np.hypot(x - dist.centre[0], y - dist.centre[1]), "initial position error [m]", "linear"
    scale = "log" if dist.kind == "log_uniform" else ("category" if dist.kind in ("grid", "choice") else "linear")
    return _col(table, dist.path), dist.path, scale


def _bins(values, scale, count=12):
    if scale == "category":
        cats = sorted(set(values.tolist()), key=lambda v: (str(type(v)), v))
        return np.array([cats.index(v) for v in values.tolist()]), [f"{c:g}" if isinstance(c, float) else str(c)
                                                                      for c in cats]
    lo, hi = float(np.min(values)), float(np.max(values))
    edges = np.geomspace(lo, hi, count + 1) if scale == "log" and lo > 0 else np.linspace(lo, hi if hi > lo else lo + 1,
                                                                                          count + 1)
    return np.clip(np.searchsorted(edges, values, side="right") - 1, 0, count - 1), edges


def violation_map_data(table, spec):
    """(fraction settled by T on every axis, counts, x ticks, y ticks, labels) over two varied fields."""
    d1, d2 = spec.distributions[0], spec.distributions[1]
    (v1, l1, s1), (v2, l2, s2) = map_coordinate(table, d1), map_coordinate(table, d2)
    i1, t1 = _bins(v1, s1)
    i2, t2 = _bins(v2, s2)
    n1, n2 = len(t1) - (0 if s1 == "category" else 1), len(t2) - (0 if s2 == "category" else 1)
    held = (_col(table, "within_bound.all").astype(bool) & (_col(table, "status") == 0)).astype(float)
    counts = np.zeros((n2, n1))
    sums = np.zeros((n2, n1))
    np.add.at(counts, (i2, i1), 1.0)
    np.add.at(sums, (i2, i1), held)
    with np.errstate(invalid="ignore"):
        fraction = sums / counts
    return fraction, counts, (t1, s1, l1), (t2, s2, l2)


def violation_map(table, spec) -> bytes:
    fraction, counts, (t1, s1, l1), (t2, s2, l2) = violation_map_data(table, spec)
    fig, ax = plt.subplots(figsize=(6.5, 5))
    x = np.arange(len(t1) + 1) - 0.5 if s1 == "category" else t1
    y = np.arange(len(t2) + 1) - 0.5 if s2 == "category" else t2
    mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(fraction), vmin=0, vmax=1, cmap="RdYlGn", shading="flat")
    fig.colorbar(mesh, ax=ax, label="fraction settled by T (all axes)")
    axes = ((s1, ax.set_xscale, ax.set_xticks, t1), (s2, ax.set_yscale, ax.set_yticks, t2))
    for s, set_scale, set_ticks, ticks in axes:
        if s == "log":
            set_scale("log")
        elif s == "category":
            set_ticks(np.arange(len(ticks)), ticks)
    ax.set_xlabel(l1)
    ax.set_ylabel(l2)
    ax.set_title(f"where the bound holds ({int(counts.sum()):,} runs)")
    fig.tight_layout()
    return figure_png(fig)


def all_plots(table, spec) -> dict[str, bytes]:
    """``{file name: PNG bytes}``: the two settling plots, and the map when two fields vary."""
    plots = {"settling_vs_e0.png": settling_vs_e0(table, spec), "settling_hist.png": settling_hist(table, spec)}
    if len(spec.distributions) >= 2:
        plots["violation_map.png"] = violation_map(table, spec)
    return plots


__all__ = ["all_plots", "analytic_curves", "settling_hist", "settling_vs_e0", "violation_map", "violation_map_data"]
