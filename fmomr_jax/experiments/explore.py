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
labels (``explore_view.py``).

How fast an update is: ``benchmarks/explore_latency.py``, figures in docs/performance.md.
"""

from __future__ import annotations

import copy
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
    parse_set,
    schema_for,
    validate,
    with_component_defaults,
)
from ..engine.batch import simulate_batch, simulate_batch_keyed
from ..engine.closed_loop import band_entry_curve, simulate
from ..engine.programs import ensure_headroom
from ..engine.reads import check_read
from ..model.controllers import CONTROLLERS
from ..params import replace
from ..registry import registered
from . import distributions
from .explore_view import ExplorerFigure

# Scalar fields shown as sliders, by section (vector fields: one slider sets every entry).
_SLIDERS = {
    "limits": ("twist", "wheel_speed", "torque"),
    "noise": ("position_std", "velocity_std"),
}
_HORIZONS = (0.5, 1.0, 2.0, 5.0, 10.0)
_NO_LIMIT = 1e6  # a limit slider at its top means no limit (inf)


DEFAULT_HORIZON = 2.0
"""The explorer's t_final, s, where neither ``horizon`` nor the config gives one."""


def _given_t_final(preset, config, sets):
    """The ``settings.t_final`` a caller's config file (``preset`` or ``config``, as
    :func:`~fmomr_jax.load_config` reads them) or ``sets`` give, the last one winning; None if none."""
    from ..config import is_config_file, read_toml

    given = None
    for source in (preset, config):
        data = source if isinstance(source, dict) else read_toml(source) if is_config_file(source) else None
        settings = data.get("settings") if isinstance(data, dict) else None
        if isinstance(settings, dict) and "t_final" in settings:
            given = settings["t_final"]
    for item in sets:
        section, key, value = parse_set(item, None) if isinstance(item, str) else tuple(item)
        if (section, key) == ("settings", "t_final"):
            given = value
    return given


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


def _label_and_width(w, widget):
    """One label width and one control width for every control (``w`` is ipywidgets), so that
    no label is cut ("predefined_time.sigma_theta") and the column lines up."""
    widget.style = {"description_width": "200px"}
    widget.layout = w.Layout(width="470px")


class Explorer:
    """The explorer of a config (``preset`` -> ``config`` -> ``sets``, as :func:`fmomr_jax.load_config`).

    Shown by Jupyter when it is a cell's value; docs/exploration.md is the guide.

    Args:
      preset: the base preset, ``"paper"`` or ``"nominal"``.
      config: a TOML file or dict of overrides, as for :func:`fmomr_jax.load_config`.
      sets: ``SECTION.KEY=VALUE`` overrides.
      batch: starts in the batch (a disk of radius ``disk`` m around the reference start, heading
        within +-0.5 rad, fixed by ``seed``).
      horizon: the initial horizon t_final, s (a dropdown changes it: one compilation per value);
        None: the ``settings.t_final`` that ``config`` or ``sets`` give, else 2 s. Refused when
        they give another one (one of the two would be ignored).
      disk: the radius of the batch's disk of start positions, m.
      seed: the seed of the batch's starts.
      debounce_s: seconds of quiet before an update runs; 0 runs each change at once (tests).
      dpi: of the figure.

    Attributes:
      base: the :class:`~fmomr_jax.Config` it started from.
      data: the current config as a nested dict (the dropdowns' and the text field's changes).
      controls: config path -> its slider (``"outer.T_y"``, ``"initial.pose.x"`` ...).
      static: setting -> its dropdown (``"controller"``, ``"predefined_time"``,
        ``"discretization"``, ``"plant"``, ``"filter"``, ``"t_final"``).
      text: the free-text field (``SECTION.KEY=VALUE``).
      message: the widget that shows its one-line message.
      image: the figure, an ``ipywidgets.Image``.
      status: the line under the figure: how many runs held the bound, the update's time.
      view: the figure's :class:`~fmomr_jax.experiments.explore_view.ExplorerFigure`.
      error: the message shown, as plain text ("" when none).
      last: the arrays the figure shows.
      latency: seconds of the last update: ``simulate_s``, ``draw_s``, ``total_s``.
      updates: updates so far.
      widget: the whole explorer, an ``ipywidgets.HBox`` (to place it in a layout of your own).
    """

    def __init__(self, preset: str | None = "paper", config=None, sets=(), *, batch: int = 1000,
                 horizon: float | None = None, disk: float = 1.0, seed: int = 0, debounce_s: float = 0.15,
                 dpi: int = 72):
        self._w = _widgets()
        given = _given_t_final(preset, config, sets)
        if horizon is not None and given is not None and given != horizon:
            raise ConfigError(f"horizon = {horizon!r} and settings.t_final = {given!r} (in config or sets) disagree: "
                              f"the explorer's horizon is its t_final, and one of them would be ignored: allowed "
                              f"one of the two, or the same value")
        horizon_set = [] if horizon is None and given is not None else [
            f"settings.t_final={DEFAULT_HORIZON if horizon is None else horizon}"]
        self.base = load_config(preset, config, [*sets, *horizon_set, "settings.record=false"])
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
        self.view = ExplorerFigure(dpi)
        self._build()
        self.update()

    # -- controls --------------------------------------------------------------------------

    def _value_controls(self):
        """path -> widget for every value the current config has a slider for."""
        w = self._w
        schema = schema_for(self.data)
        controls = {}
        sections = dict(_SLIDERS)
        for kind in ("outer", "inner", "compensator", "predefined_time", "disturbance", "actuator"):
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
            _label_and_width(w, widget)
            widget.observe(self._changed, names="value")
        return controls

    def _build(self):
        w = self._w
        s, chosen = self.data["settings"], self.data["components"]
        function = chosen.get("predefined_time", "paper")
        self.static = {
            "controller": w.Dropdown(options=list(CONTROLLERS), value=chosen["controller"], description="controller"),
            # every registered law (the shipped ones of docs/laws.md and a user's), and the
            # config's own when it names one by import path
            "predefined_time": w.Dropdown(options=list(dict.fromkeys([*registered("predefined_time"), function])),
                                          value=function, description="g (both laws)"),
            "discretization": w.Dropdown(options=["exact", "explicit"], value=s["discretization"],
                                         description="discretization"),
            "plant": w.Dropdown(options=["dynamic", "kinematic"], value=chosen["plant"], description="plant"),
            "filter": w.Dropdown(options=[True, False], value=chosen["estimator"] == "kalman",
                                 description="Kalman filter"),
            "t_final": w.Dropdown(options=sorted({*_HORIZONS, float(s["t_final"])}), value=float(s["t_final"]),
                                  description="horizon [s]"),
        }
        for name, dropdown in self.static.items():
            _label_and_width(w, dropdown)
            dropdown.observe(lambda change, name=name: self._static_changed(name, change["new"]), names="value")
        self.text = w.Text(placeholder="SECTION.KEY=VALUE, e.g. outer.T_y=0.4", description="set",
                           continuous_update=False)
        _label_and_width(w, self.text)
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
        elif name in ("controller", "plant"):
            data["components"][name] = value
        elif name == "filter":  # the paper's Kalman filter, or none
            data["components"]["estimator"] = "kalman" if value else "none"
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
        """Apply ``SECTION.KEY=VALUE`` (the free-text field); a bad one shows its message.

        Args:
          text: one ``SECTION.KEY=VALUE``, VALUE in TOML syntax, checked as ``fmomr --set`` is.

        Returns:
          Whether it was applied (an update follows, after the debounce).
        """
        text = text.strip()
        if not text:
            return False
        try:
            section, key, _ = parse_set(text, None)  # its one name: controller.T_y is outer.T_y
            # The CLI's checks, as for --set: known path, type, range, cross-field, and read by the loop.
            checked = load_config(None, self.data, sets=[text])
        except ConfigError as err:
            self._show_error(str(err).removeprefix("--"))
            return False
        self.data = copy.deepcopy(checked.data)  # validated, with its components' defaults
        self._show_error("")
        path = f"{section}.{key}"
        widget = self.controls.get(path)
        if widget is not None:  # keep the slider in step, without a second update
            widget.unobserve(self._changed, names="value")
            try:
                value = _first(self.data[section][key])
                widget.value = _NO_LIMIT if math.isinf(value) else value  # a limit slider's top is "no limit"
            finally:
                widget.observe(self._changed, names="value")
        self._schedule()
        return True

    def values(self) -> dict:
        """The config the controls show now: the sliders' values applied to :attr:`data`.

        Returns:
          The config as a nested dict, section -> key -> value.
        """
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
        +-0.5 rad of the reference's (``initial.pose = { disk = R, heading = [-0.5, 0.5] }``).

        Args:
          data: a config dict (its reference's start is the disk's centre).

        Returns:
          ``Float[ndarray, "batch 3"]``, m and rad.
        """
        # Kept per reference: the disk's centre is the reference's pose at t = 0, which takes a
        # JAX call that would wait behind a running loop.
        key = repr((data.get("components"), data.get("reference")))
        if key not in self._starts:
            disk = distributions.parse_vary({"initial.pose": {"disk": self.disk, "heading": [-0.5, 0.5]}}, data)
            self._starts[key] = distributions.sample(disk, self.batch, self.seed)["initial.pose"]
        return self._starts[key]

    def simulate(self, data=None):
        """Simulate what the explorer shows.

        Args:
          data: a config dict; None: :meth:`values`, what the controls show.

        Returns:
          ``(one, batch, cfg)``: the recorded run from the start-pose sliders, the batch's
          :class:`~fmomr_jax.SimulationResult`, and the :class:`~fmomr_jax.Config`.
        """
        cfg = Config(validate(data if data is not None else self.values()))
        params, settings = cfg.params, cfg.settings
        starts = jnp.asarray(self.starts(cfg.data))
        # The batch is dispatched first, so that both devices start at once; JAX runs both calls
        # asynchronously and the recorded run follows on the first device.
        batch = simulate_batch(replace(params, **{"initial.pose": starts}), settings)
        one = simulate(params, settings.replace(record=True))
        return one, batch, cfg

    @property
    def redraws(self) -> int:
        """Full draws of the figure's background so far (:class:`ExplorerFigure`)."""
        return self.view.redraws

    @property
    def figure(self):
        """The matplotlib figure of the last update (its artists hold the plotted data), ready to
        draw or ``savefig`` like any figure."""
        return self.view.figure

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
        self.last, self.image.value = self.view.draw(one, batch, cfg)
        t2 = time.perf_counter()
        self.latency = {"simulate_s": t1 - t0, "draw_s": t2 - t1, "total_s": t2 - t0}
        self.updates += 1
        held = self.last["held"]
        self.status.value = (f"{held} of {self.batch} runs held the bound on every axis; update "
                             f"{self.latency['total_s'] * 1e3:.0f} ms (simulate {self.latency['simulate_s'] * 1e3:.0f}, "
                             f"draw {self.latency['draw_s'] * 1e3:.0f})")


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


__all__ = ["Explorer"]
