"""The explorer's figure: one recorded run and a batch, drawn fast enough to follow a slider.

:class:`ExplorerFigure` draws a 2 x 3 grid with matplotlib's Agg backend and hands back PNG
bytes: the trajectory, the errors with T and t_b marked, the batch's peaks, and per axis the
settling times against |e0| beside the analytic t_b(e0). An update draws only what changed (the
lines, the points and the titles with numbers) over a saved background of axes, ticks and
labels; the background is drawn again when the data leave an axis's limits (``_render``).
"""

from __future__ import annotations

import io
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..engine.closed_loop import band_entry_curve
from ..engine.metrics import AXES


class ExplorerFigure:
    """The figure of an explorer, redrawn by :meth:`draw` on each update.

    Attributes: ``artists`` (name -> the matplotlib artists that change; None before the first
    draw), ``redraws`` (full draws of the background so far), ``figure`` (the figure, ready to
    ``savefig``).
    """

    def __init__(self, dpi: int = 72):
        self.dpi = dpi
        self._figure = None
        self.artists: dict | None = None
        self._background = None
        self._titles: dict = {}  # (title, text) -> its pixels on the current background
        self.redraws = 0  # full draws of the background (_render)

    def draw(self, one, batch, cfg) -> tuple[dict, bytes]:
        """The frame of one update.

        Args:
          one: the recorded run, a :class:`~fmomr_jax.SimulationResult` with its series.
          batch: the batch's :class:`~fmomr_jax.SimulationResult`.
          cfg: their :class:`~fmomr_jax.Config` (its band and its t_b(e0) curve).

        Returns:
          ``(the arrays it shows, the PNG bytes)``.
        """
        s = one.series
        m = {k: np.asarray(v) for k, v in batch.metrics.items()}
        ok = m["status"] == 0
        e0 = np.abs(m["e0"])
        within = m["within_bound"].all(axis=1) & ok
        bound = np.asarray(one.metrics["bound"])
        predicted = np.asarray(one.metrics["predicted"])
        band = cfg.settings.band
        top = max(float(e0[ok].max()) if ok.any() else 1.0, 2 * band)
        grid = np.linspace(0.0, top, 200)
        curve = np.asarray(band_entry_curve(cfg.params, cfg.settings, jnp.asarray(grid)))
        last = {"t": np.asarray(s["t"]), "pose": np.asarray(s["pose"]), "pose_d": np.asarray(s["pose_d"]),
                     "error": np.asarray(s["error"]), "bound": bound, "predicted": predicted, "e0": e0,
                     "settling_time": m["settling_time"], "status": m["status"], "held": int(within.sum()),
                     "peak_torque": m["peak_torque"], "peak_wheel_speed": m["peak_wheel_speed"],
                     "curve_e0": grid, "curve": curve}
        a = self.artists or self._make_figure()
        # Only the artists' data change: the layout is computed once (it costs more than the rest).
        axes = a["axes"]
        limits = {}  # axes -> (xlim, ylim) the data ask for
        a["reference"].set_data(last["pose_d"][:, 0], last["pose_d"][:, 1])
        a["robot"].set_data(last["pose"][:, 0], last["pose"][:, 1])
        xy = np.concatenate([last["pose_d"][:, :2], last["pose"][:, :2]])
        limits[axes[0, 0]] = _limits(xy[:, 0], xy[:, 1])
        for i in range(3):
            a["error"][i].set_data(last["t"], last["error"][:, i])
            a["T"][i].set_xdata([bound[i], bound[i]])
            a["t_b"][i].set_xdata([predicted[i], predicted[i]] if np.isfinite(predicted[i]) else [np.nan, np.nan])
        a["band"].set_ydata([band, band])
        a["band_low"].set_ydata([-band, -band])
        limits[axes[0, 1]] = _limits(last["t"], last["error"].ravel(), low_x=0.0)
        for i, axis in enumerate(AXES):
            ts = m["settling_time"][:, i]
            a["settling"][i].set_offsets(np.column_stack([e0[ok, i], ts[ok]]))
            a["curve"][i].set_data(grid, curve[:, i])
            a["bound"][i].set_ydata([bound[i], bound[i]])
            ax = axes[1, i]
            finite = ts[ok][np.isfinite(ts[ok])]
            limits[ax] = ((0.0, 1.05 * top), (0.0, 1.1 * max(float(bound[i]) if np.isfinite(bound[i]) else 0.0,
                                                             float(finite.max()) if finite.size else 0.0, 1e-3)))
            ax.title.set_text(f"{axis}: settling vs |e0|, {np.mean(m['within_bound'][:, i] & ok):.1%} held")
        distance = np.linalg.norm(e0[:, :2], axis=1)[ok]
        peaks = m["peak_torque"][ok]
        a["peaks"].set_offsets(np.column_stack([distance, peaks]))
        positive = peaks[peaks > 0]
        limits[axes[0, 2]] = _limits(distance, positive if positive.size else np.ones(1), low_x=0.0, log_y=True)
        axes[0, 2].title.set_text(f"peaks: torque <= {np.nanmax(m['peak_torque']):.3g} N m, "
                                  f"wheel <= {np.nanmax(m['peak_wheel_speed']):.3g} rad/s")
        return last, self._render(limits)

    def _render(self, limits) -> bytes:
        """The frame as PNG bytes. The axes, ticks, labels and legends (the background) are drawn
        only when an axis's limits change; otherwise the saved background is restored and only
        the artists that change (lines, points, the titles with numbers) are drawn over it
        (matplotlib's blitting). An axis keeps its limits while the data fit and fill at least
        :data:`_FILL` of them, so a dragged slider rarely moves the ticks: the background costs
        several times what the changing artists do (docs/performance.md)."""
        fig, a = self._figure, self.artists
        assert fig is not None and a is not None  # draw made them
        canvas = fig.canvas
        for artist in a["changing"]:
            artist.set_animated(True)  # left out of a full draw: they are drawn over the background
        changed = self._background is None
        for ax, (xlim, ylim) in limits.items():
            if xlim is None:
                continue
            if self._background is None:  # the first frame: the data's own limits
                new_x, new_y = (float(xlim[0]), float(xlim[1])), (float(ylim[0]), float(ylim[1]))
            else:
                new_x, new_y = _keep(ax.get_xlim(), xlim), _keep(ax.get_ylim(), ylim, log=ax.get_yscale() == "log")
            if new_x != ax.get_xlim() or new_y != ax.get_ylim():
                ax.set_xlim(*new_x)
                ax.set_ylim(*new_y)
                changed = True
        if changed:
            canvas.draw()
            self._background = canvas.copy_from_bbox(fig.bbox)
            self._titles = {}
            self.redraws += 1
        else:
            canvas.restore_region(self._background)
        for artist in a["changing"]:
            if artist not in a["titles"]:
                artist.axes.draw_artist(artist)
                continue
            # A title's text is laid out and rendered once per text and background, then pasted:
            # text is the dearest artist to draw (about 2.5 ms each here).
            key = (id(artist), artist.get_text())
            if key not in self._titles:
                if len(self._titles) >= 256:  # a long drag with new numbers each time: start over
                    self._titles.clear()
                artist.axes.draw_artist(artist)
                box = artist.get_window_extent(canvas.get_renderer()).padded(2)
                self._titles[key] = canvas.copy_from_bbox(box)
            else:
                canvas.restore_region(self._titles[key])
        return _encode(canvas)

    def _make_figure(self):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(11, 7.5), dpi=self.dpi)
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, 3)
        a: dict[str, Any] = {"axes": axes}
        ax = axes[0, 0]
        a["reference"], = ax.plot([], [], "k--", lw=1, label="reference")
        a["robot"], = ax.plot([], [], lw=1.5, label="robot")
        ax.set_title("one run: trajectory", fontsize=9)
        ax.set_aspect("equal", adjustable="box")
        ax.legend(fontsize=7)
        ax = axes[0, 1]
        a["error"], a["T"], a["t_b"] = [], [], []
        for axis in AXES:
            line, = ax.plot([], [], lw=1.2, label=f"e_{axis}")
            a["error"].append(line)
            a["T"].append(ax.axvline(np.nan, color=line.get_color(), ls="--", lw=0.8))
            a["t_b"].append(ax.axvline(np.nan, color=line.get_color(), ls=":", lw=0.8))
        a["band"] = ax.axhline(np.nan, color="g", lw=0.6)
        a["band_low"] = ax.axhline(np.nan, color="g", lw=0.6)
        ax.set_title("errors; T dashed, predicted t_b dotted, band green", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.legend(fontsize=7, loc="upper right")
        a["settling"], a["curve"], a["bound"] = [], [], []
        for i, axis in enumerate(AXES):
            ax = axes[1, i]
            a["settling"].append(ax.scatter([], [], s=3, alpha=0.4, label="runs"))
            a["curve"].append(ax.plot([], [], "g-", lw=1.2, label="t_b(e0)")[0])
            a["bound"].append(ax.axhline(np.nan, color="k", ls="--", lw=0.8, label="T"))
            ax.set_xlabel(f"|e0_{axis}|")
            ax.set_ylabel("settling time [s]")
            ax.legend(fontsize=7, loc="upper left")
        ax = axes[0, 2]
        a["peaks"] = ax.scatter([], [], s=3, alpha=0.4)
        ax.set_yscale("log")
        ax.set_xlabel("|e0| position [m]")
        ax.set_ylabel("peak torque [N m]")
        fig.tight_layout()
        # What changes from one update to the next; the rest is the background (_render).
        a["titles"] = [*(axes[1, i].title for i in range(3)), axes[0, 2].title]
        a["changing"] = [a["reference"], a["robot"], *a["error"], *a["T"], *a["t_b"], a["band"], a["band_low"],
                         *a["settling"], *a["curve"], *a["bound"], a["peaks"], *a["titles"]]
        for i in range(3):
            axes[1, i].title.set_fontsize(9)
        axes[0, 2].title.set_fontsize(9)
        self._figure, self.artists, self._background = fig, a, None
        return a

    @property
    def figure(self):
        """The matplotlib figure of the last update (its artists hold the plotted data), ready to
        draw or ``savefig`` like any figure."""
        if self.artists is not None:
            for artist in self.artists["changing"]:
                artist.set_animated(False)  # a plain draw includes them again (_render marks them)
        return self._figure


# An axis keeps its limits while the data fit inside them and span at least this share of them.
_FILL = 0.6


def _limits(x, y, *, low_x=None, log_y=False):
    """(xlim, ylim) from the data (``relim`` ignores scatter collections), with a margin;
    (None, None) when nothing is finite."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if not x.size or not y.size:
        return None, None
    x0, x1 = (low_x if low_x is not None else x.min()), x.max()
    y0, y1 = y.min(), y.max()
    if log_y:
        ylim = (y0 / 1.5, y1 * 1.5)
    else:
        pad = 0.05 * max(y1 - y0, 1e-9)
        ylim = (y0 - pad, y1 + pad)
    pad = 0.05 * max(x1 - x0, 1e-9)
    return (x0 - (0 if low_x is not None else pad), x1 + pad), ylim


# New limits leave this share of the data's span free beyond each end that is not at zero.
_SLACK = 0.1


def _keep(current, wanted, *, log=False):
    """``current`` limits where ``wanted`` fits inside them and spans at least :data:`_FILL` of
    them (on a log axis, of their decades); else ``wanted`` with :data:`_SLACK` room for the next
    update's data (as floats, like ``get_xlim``)."""
    c0, c1 = (math.log10(v) if log else v for v in current)
    w0, w1 = (math.log10(v) if log else v for v in wanted)
    if c0 <= w0 and w1 <= c1 and (w1 - w0) >= _FILL * (c1 - c0):
        return tuple(current)
    room = _SLACK * (w1 - w0)
    w0, w1 = (w0 if (w0 == 0.0 and not log) else w0 - room), w1 + room
    return (10.0**w0, 10.0**w1) if log else (float(w0), float(w1))


def _encode(canvas) -> bytes:
    """The canvas's pixels as PNG bytes, encoded by PIL at zlib level 1 (``savefig`` lays the
    text out again and encodes at level 6, slower than a full draw and this together)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.asarray(canvas.buffer_rgba())).save(buffer, format="png", compress_level=1)
    return buffer.getvalue()


__all__ = ["ExplorerFigure"]
