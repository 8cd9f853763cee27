"""An interactive explorer for notebooks: sliders on the loop's fields, plots updated on every change.

    from fmomr_jax.experiments.explore import Explorer
    Explorer("paper")            # in a notebook cell: the controls and the plots

The controls come from the config's schema (``config.schema_for``), with each field's range and
unit: the T, m and sigma of each axis and of the wheel loop, k_d, Gamma_r, the limits, the noise,
the start pose, and the fields of any component the config names (an arctangent rho2, a user
law's gains), each shown only where the loop as configured reads it
(:func:`~fmomr_jax.engine.reads.check_read`: no m and sigma beside another predefined-time
function, no noise sliders with the noise off). Dropdowns choose the static parts: controller, predefined-time function,
discretization, plant, filter, horizon. A free-text field takes any ``SECTION.KEY=VALUE``, checked
with the same one-line message as ``fmomr --set``, shown in the widget.

Every update shows:
- one run, the one started from the start-pose sliders: its trajectory against the reference, and
  its errors with T and the predicted band-entry time t_b marked;
- a batch of starts (default 1,000, a disk around the reference start): settling time against
  |e0| per axis, beside the analytic t_b(e0), with the share that held the bound;
- the peak torque and wheel speed of the batch.

What compiles when (tested in tests/test_explore.py):
- A value change re-runs the compiled loops. It never compiles.
- A static choice compiles once. JAX's jit cache keeps each compiled loop for the session, so
  switching back costs nothing.
- Updates are debounced (``debounce_s``). A dragged slider restarts the timer, and only the
  last value is run. While an update runs, further changes collapse into one more update
  after it.

Needs ``ipywidgets`` (``pip install 'fmomr_jax[explore]'``). The figure is drawn with
matplotlib's Agg backend and shown as a PNG in an ``Image`` widget. That works headless and in
any Jupyter front end, with no extension to install. An update draws only what changed (the
lines, the points and the titles with numbers) over a saved background of axes, ticks and
labels; the background is drawn again when the data leave an axis's limits (``_render``).

How fast an update is: ``benchmarks/explore_latency.py``, figures in docs/performance.md.
"""

from __future__ import annotations

import copy
import io
import math
import threading
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..config import (
    Config,
    ConfigError,
    load_config,
    merge,
    parse_set,
    schema_for,
    validate,
    with_component_defaults,
)
from ..engine.batch import simulate_batch, simulate_batch_keyed
from ..engine.closed_loop import band_entry_curve, simulate
from ..engine.metrics import AXES
from ..engine.programs import ensure_headroom
from ..engine.reads import check_read
from ..model.controllers import CONTROLLERS
from ..params import replace
from . import distributions

# Scalar fields shown as sliders, by section (vector fields: one slider sets every entry).
_SLIDERS = {
    "limits": ("twist", "wheel_speed", "torque"),
    "noise": ("position_std", "velocity_std"),
}
_HORIZONS = (0.5, 1.0, 2.0, 5.0, 10.0)
_NO_LIMIT = 1e6  # a limit slider at its top means no limit (inf)


def _widgets():
    try:
        import ipywidgets
    except ImportError:  # pragma: no cover - the message is the point
        raise ImportError("fmomr_jax.experiments.explore needs ipywidgets: pip install 'fmomr_jax[explore]'") from None
    return ipywidgets


def _first(value):
    return float(value[0]) if isinstance(value, (list, tuple)) else float(value)


def _slider_range(field, value: float):
    """(low, high, log) for a field's slider: its own range where finite, else a decade or two
    around the preset's value; positive open-ended fields on a log scale."""
    low = field.low if field.low is not None else None
    high = field.high if field.high is not None else None
    if low is not None and high is not None:
        pad = 1e-3 * (high - low)
        return low + (pad if field.low_open else 0.0), high - (pad if field.high_open else 0.0), False
    if low is not None and low >= 0.0 and value > 0:
        return max(value / 30.0, low + 1e-12), value * 30.0, True
    span = max(abs(value), 1.0) * 3.0
    return value - span, value + span, False


class Explorer:
    """The explorer of a config (``preset`` -> ``config`` -> ``sets``, as :func:`fmomr_jax.load_config`).

    Args:
      batch: starts in the batch (a disk of radius ``disk`` m around the reference start, heading
        within +-0.5 rad, fixed by ``seed``).
      horizon: the initial horizon t_final, s (a dropdown changes it: one compilation per value).
      debounce_s: seconds of quiet before an update runs; 0 runs each change at once (tests).
      dpi: of the figure.

    Attributes (read by tests and users): ``controls`` (path -> widget), ``static`` (setting ->
    dropdown), ``text`` and ``message`` (the free-text field and its message), ``image`` (the
    figure), ``error`` (the message shown, as plain text), ``last`` (the arrays the figure shows), ``latency`` (seconds of the last update:
    simulate, redraw, total).
    """

    def __init__(self, preset: str | None = "paper", config=None, sets=(), *, batch: int = 1000,
                 horizon: float = 2.0, disk: float = 1.0, seed: int = 0, debounce_s: float = 0.15, dpi: int = 72):
        self._w = _widgets()
        self.base = load_config(preset, config, [*sets, f"settings.t_final={horizon}", "settings.record=false"])
        self.data = copy.deepcopy(self.base.data)
        self.batch, self.disk, self.seed, self.debounce_s, self.dpi = batch, disk, seed, debounce_s, dpi
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._pending = False
        self._busy = False
        self.last: dict[str, Any] = {}
        self.error = ""
        self.latency: dict[str, float] = {}
        self.updates = 0
        self._starts: dict[str, np.ndarray] = {}
        self._figure = None
        self._artists: dict | None = None
        self._background = None
        self._titles: dict = {}  # (title, text) -> its pixels on the current background
        self.redraws = 0  # full draws of the background (_render)
        self._build()
        self.update()

    # -- controls --------------------------------------------------------------------------

    def _value_controls(self):
        """path -> widget for every value the current config has a slider for."""
        w = self._w
        schema = schema_for(self.data)
        controls = {}
        sections = dict(_SLIDERS)
        for kind in ("outer", "inner", "compensator", "predefined_time", "disturbance"):
            if kind in self.data:
                sections[kind] = tuple(self.data[kind])
        cfg = Config(self.data)
        params, settings = cfg.params, cfg.settings
        for section, keys in sections.items():
            for key in keys:
                field = schema[section].get(key)
                if field is None or field.kind not in ("float", "vector"):
                    continue
                try:  # no slider that changes nothing (a gain of a law the config replaced, noise off)
                    check_read(params, settings, f"{section}.{key}")
                except ConfigError:
                    continue
                value = _first(self.data[section][key])
                path = f"{section}.{key}"
                unit = f" [{field.unit}]" if field.unit else ""
                if field.allow_inf:  # limits: log slider, its top is "no limit"
                    v = _NO_LIMIT if math.isinf(value) else value
                    controls[path] = w.FloatLogSlider(value=v, base=10, min=0, max=math.log10(_NO_LIMIT),
                                                      step=0.05, description=f"{path}{unit}",
                                                      readout_format=".3g", continuous_update=True)
                    continue
                low, high, log = _slider_range(field, value)
                if log:
                    controls[path] = w.FloatLogSlider(value=value, base=10, min=math.log10(low), max=math.log10(high),
                                                      step=0.01, description=f"{path}{unit}", readout_format=".4g")
                else:
                    controls[path] = w.FloatSlider(value=min(max(value, low), high), min=low, max=high,
                                                   step=(high - low) / 500, description=f"{path}{unit}",
                                                   readout_format=".4g")
        pose = self.data["initial"]["pose"]
        for i, name in enumerate(("x", "y", "theta")):
            controls[f"initial.pose.{name}"] = w.FloatSlider(value=float(pose[i]), min=-2.0, max=2.0 if i < 2 else 3.14,
                                                             step=0.01, description=f"start {name}",
                                                             readout_format=".3g")
        for widget in controls.values():
            widget.style = {"description_width": "150px"}
            widget.layout = w.Layout(width="420px")
            widget.observe(self._changed, names="value")
        return controls

    def _build(self):
        w = self._w
        s = self.data["settings"]
        function = (self.data.get("components") or {}).get("predefined_time", "paper")
        self.static = {
            "controller": w.Dropdown(options=list(CONTROLLERS), value=s["controller"], description="controller"),
            "predefined_time": w.Dropdown(options=["paper", "arctan"], value=function, description="g (both laws)"),
            "discretization": w.Dropdown(options=["exact", "explicit"], value=s["discretization"],
                                         description="discretization"),
            "plant": w.Dropdown(options=["dynamic", "kinematic"], value=s["plant"], description="plant"),
            "filter": w.Dropdown(options=[True, False], value=s["filter"], description="Kalman filter"),
            "t_final": w.Dropdown(options=sorted({*_HORIZONS, float(s["t_final"])}), value=float(s["t_final"]),
                                  description="horizon [s]"),
        }
        for name, dropdown in self.static.items():
            dropdown.observe(lambda change, name=name: self._static_changed(name, change["new"]), names="value")
        self.text = w.Text(placeholder="SECTION.KEY=VALUE, e.g. outer.T_y=0.4", description="set",
                           layout=w.Layout(width="420px"), continuous_update=False)
        self.text.observe(lambda change: self.apply_text(change["new"]), names="value")
        self.message = w.HTML(value="")
        self.image = w.Image(format="png")
        self.status = w.HTML(value="")
        self.controls = self._value_controls()
        self._sliders = w.VBox(list(self.controls.values()))
        left = w.VBox([*self.static.values(), self.text, self.message, self._sliders])
        self.widget = w.HBox([left, w.VBox([self.image, self.status])])

    def _ipython_display_(self):  # pragma: no cover - shown by Jupyter
        from IPython.display import display

        display(self.widget)

    # -- changes ---------------------------------------------------------------------------

    def _changed(self, change):
        self._schedule()

    def _schedule(self):
        if self.debounce_s <= 0:
            self.update()
            return
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()  # a newer value: the stale one is never run
            self._timer = threading.Timer(self.debounce_s, self._fire)
            self._timer.daemon = True
            self._timer.start()

    def _fire(self):
        with self._lock:
            self._timer = None
            if self._busy:  # collapse into one update after the one running
                self._pending = True
                return
            self._busy = True
        try:
            while True:
                self.update()
                with self._lock:
                    if not self._pending:
                        self._busy = False
                        return
                    self._pending = False
        except Exception:
            with self._lock:
                self._busy = False
            raise

    def flush(self):
        """Run a pending debounced update now (and wait for a running one)."""
        with self._lock:
            timer, self._timer = self._timer, None
        if timer is not None:
            timer.cancel()
            self.update()
        while self._busy:
            time.sleep(0.01)

    def _static_changed(self, name, value):
        data = copy.deepcopy(self.data)
        if name == "predefined_time":
            components = dict(data.get("components") or {})
            data.pop("predefined_time", None)
            if value == "paper":
                components.pop("predefined_time", None)
            else:
                components["predefined_time"] = value
            if components:
                data["components"] = components
            else:
                data.pop("components", None)
        else:
            data["settings"][name] = value
        if not self._accept(data):
            return
        self._refresh_controls()
        self._schedule()

    def _refresh_controls(self):
        """The sliders of what the loop now reads: a static choice can add fields (a predefined-
        time function's) or leave some unread (the noise's with the noise off). A slider that
        stays keeps its widget and value."""
        fresh = self._value_controls()
        if list(fresh) != list(self.controls):
            self.controls = {path: self.controls.get(path, widget) for path, widget in fresh.items()}
            self._sliders.children = list(self.controls.values())

    def _show_error(self, text: str):
        """The one-line message in the widget (``error`` keeps its plain text; "" when none)."""
        self.error = text
        self.message.value = f"<span style='color:#b00'>{_escape(text)}</span>" if text else ""

    def _accept(self, data) -> bool:
        """Validate a new config; keep it, or show the one-line error and keep the old one."""
        try:
            self.data = validate(with_component_defaults(copy.deepcopy(data)))
        except ConfigError as err:
            self._show_error(str(err))
            return False
        self._show_error("")
        return True

    def apply_text(self, text: str) -> bool:
        """Apply ``SECTION.KEY=VALUE`` (the free-text field); a bad one shows its message."""
        text = text.strip()
        if not text:
            return False
        try:
            section, key, value = parse_set(text, None)  # its one name: controller.T_y is outer.T_y
            data = merge(self.data, {section: {key: value}})
            # The CLI's checks, as for --set: known path, type, range, cross-field, and read by the loop.
            load_config(None, self.data, sets=[text])
        except ConfigError as err:
            self._show_error(str(err).removeprefix("--"))
            return False
        if not self._accept(data):
            return False
        path = f"{section}.{key}"
        widget = self.controls.get(path)
        if widget is not None:  # keep the slider in step, without a second update
            widget.unobserve(self._changed, names="value")
            try:
                widget.value = _first(self.data[section][key]) if not math.isinf(_first(self.data[section][key])) \
                    else widget.max
            finally:
                widget.observe(self._changed, names="value")
        self._schedule()
        return True

    def values(self) -> dict:
        """The config the controls show now (validated): sliders applied to :attr:`data`."""
        data = copy.deepcopy(self.data)
        pose = list(data["initial"]["pose"])
        for path, widget in self.controls.items():
            if path.startswith("initial.pose."):
                pose[("x", "y", "theta").index(path.rsplit(".", 1)[1])] = float(widget.value)
                continue
            section, key = path.split(".")
            value = float(widget.value)
            if section == "limits" and value >= _NO_LIMIT * 0.999:
                value = math.inf
            old = data[section][key]
            data[section][key] = [value] * len(old) if isinstance(old, list) else value
        data["initial"]["pose"] = pose
        return data

    # -- simulation and drawing ------------------------------------------------------------

    def starts(self, data) -> np.ndarray:
        """The batch's start poses: the sweep's disk around the reference start, heading within
        +-0.5 rad of the reference's (``initial.pose = { disk = R, heading = [-0.5, 0.5] }``)."""
        # Kept per reference: the disk's centre is the reference's pose at t = 0, which takes a
        # JAX call that would wait behind a running loop.
        key = repr((data["settings"].get("reference"), data.get("components"), data.get("reference")))
        if key not in self._starts:
            disk = distributions.parse_vary({"initial.pose": {"disk": self.disk, "heading": [-0.5, 0.5]}}, data)
            self._starts[key] = distributions.sample(disk, self.batch, self.seed)["initial.pose"]
        return self._starts[key]

    def simulate(self, data=None):
        """(one recorded run, the batch result, config) for ``data`` (default: the controls)."""
        cfg = Config(validate(data if data is not None else self.values()))
        params, settings = cfg.params, cfg.settings
        starts = jnp.asarray(self.starts(cfg.data))
        # The batch is dispatched first, so that both devices start at once; JAX runs both calls
        # asynchronously and the recorded run follows on the first device.
        batch = simulate_batch(replace(params, **{"initial.pose": starts}), settings)
        one = simulate(params, settings.replace(record=True))
        return one, batch, cfg

    def compilations(self) -> int:
        """Compiled loops held in this session (one run and the batch): what a value change must not grow."""
        return simulate._cache_size() + simulate_batch_keyed._cache_size() + band_entry_curve._cache_size()  # type: ignore[attr-defined]

    def update(self):
        """Simulate the controls' values and redraw (what a change runs, after the debounce)."""
        t0 = time.perf_counter()
        ensure_headroom()  # a long session of static changes compiles program after program
        try:
            one, batch, cfg = self.simulate()
        except ConfigError as err:
            self._show_error(str(err))
            return
        jax.block_until_ready(batch.metrics)
        t1 = time.perf_counter()
        self._draw(one, batch, cfg)
        t2 = time.perf_counter()
        self.latency = {"simulate_s": t1 - t0, "draw_s": t2 - t1, "total_s": t2 - t0}
        self.updates += 1
        held = self.last["held"]
        self.status.value = (f"{held} of {self.batch} runs held the bound on every axis; update "
                             f"{self.latency['total_s'] * 1e3:.0f} ms (simulate {self.latency['simulate_s'] * 1e3:.0f}, "
                             f"draw {self.latency['draw_s'] * 1e3:.0f})")

    def _draw(self, one, batch, cfg):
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
        self.last = {"t": np.asarray(s["t"]), "pose": np.asarray(s["pose"]), "pose_d": np.asarray(s["pose_d"]),
                     "error": np.asarray(s["error"]), "bound": bound, "predicted": predicted, "e0": e0,
                     "settling_time": m["settling_time"], "status": m["status"], "held": int(within.sum()),
                     "peak_torque": m["peak_torque"], "peak_wheel_speed": m["peak_wheel_speed"],
                     "curve_e0": grid, "curve": curve}
        a = self._artists or self._make_figure()
        # Only the artists' data change: the layout is computed once (it costs more than the rest).
        last = self.last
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
        self.image.value = self._render(limits)

    def _render(self, limits) -> bytes:
        """The frame as PNG bytes. The axes, ticks, labels and legends (the background) are drawn
        only when an axis's limits change; otherwise the saved background is restored and only
        the artists that change (lines, points, the titles with numbers) are drawn over it
        (matplotlib's blitting). An axis keeps its limits while the data fit and fill at least
        :data:`_FILL` of them, so a dragged slider rarely moves the ticks: the background took
        140 ms to draw here, the changing artists 20 ms (docs/performance.md)."""
        fig, a = self._figure, self._artists
        assert fig is not None and a is not None  # _draw made them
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
        self._figure, self._artists, self._background = fig, a, None
        return a

    @property
    def figure(self):
        """The matplotlib figure of the last update (its artists hold the plotted data), ready to
        draw or ``savefig`` like any figure."""
        if self._artists is not None:
            for artist in self._artists["changing"]:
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
    text out again and encodes at level 6: 300 ms here against 185 for a full draw and this)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.asarray(canvas.buffer_rgba())).save(buffer, format="png", compress_level=1)
    return buffer.getvalue()


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


__all__ = ["Explorer"]
