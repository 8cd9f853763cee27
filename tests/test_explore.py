"""The notebook explorer (issue 15), built headless and driven through its widgets."""

import html
import time

import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax import cli

pytest.importorskip("ipywidgets")
from fmomr_jax.experiments.explore import Explorer  # noqa: E402
from fmomr_jax.model.predefined_time import PREDEFINED_TIME_FUNCTIONS  # noqa: E402

SMALL = dict(batch=12, horizon=0.5, debounce_s=0)


@pytest.fixture(scope="module")
def explorer():
    return Explorer("nominal", **SMALL)


@pytest.mark.extended
def test_a_slider_shows_what_simulate_gives_for_its_value_without_compiling(explorer):
    before = explorer.compilations()
    explorer.controls["outer.T_y"].value = 0.4
    explorer.controls["initial.pose.x"].value = 0.3
    assert explorer.compilations() == before  # a value change never compiles
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.5", "outer.T_y=0.4",
                                          "initial.pose=[0.3, 0.0, 0.0]"])
    one = fm.simulate(cfg.params, cfg.settings.replace(record=True))
    np.testing.assert_array_equal(explorer.last["error"], np.asarray(one.series["error"]))
    line = explorer.view.artists["error"][1]  # what the figure draws for e_y
    np.testing.assert_array_equal(line.get_ydata(), np.asarray(one.series["error"])[:, 1])
    assert explorer.view.artists["T"][1].get_xdata()[0] == pytest.approx(0.4)
    starts = explorer.starts(cfg.data)
    batch = fm.simulate_batch(fm.replace(cfg.params, **{"initial.pose": starts}), cfg.settings)
    np.testing.assert_array_equal(explorer.last["settling_time"], np.asarray(batch.metrics["settling_time"]))
    offsets = explorer.view.artists["settling"][1].get_offsets()
    ok = np.asarray(batch.metrics["status"]) == 0
    np.testing.assert_array_equal(np.asarray(offsets)[:, 1], np.asarray(batch.metrics["settling_time"])[ok, 1])
    assert explorer.image.value[:4] == b"\x89PNG"


@pytest.mark.extended
def test_a_static_choice_compiles_once_and_switching_back_hits_the_session_cache(explorer):
    explorer.static["discretization"].value = "exact"
    base = explorer.compilations()
    explorer.static["discretization"].value = "explicit"
    after_switch = explorer.compilations()
    assert after_switch > base
    explorer.static["discretization"].value = "exact"
    explorer.static["discretization"].value = "explicit"
    assert explorer.compilations() == after_switch
    explorer.static["discretization"].value = "exact"
    # The predefined-time function: its fields appear as sliders, and go again.
    explorer.static["predefined_time"].value = "arctan"
    assert "predefined_time.rho2" in explorer.controls
    explorer.controls["predefined_time.rho2"].value = 0.4
    np.testing.assert_array_equal(np.asarray(explorer.values()["predefined_time"]["rho2"]), [0.4] * 4)
    # No slider that changes nothing: beside the arctangent g the paper's m and sigma are unread,
    # and so is the noise, which the nominal preset keeps off; the text field refuses them.
    assert not any(p.startswith(("predefined_time.m_", "predefined_time.sigma_", "noise.")) for p in explorer.controls)
    assert "outer.T_y" in explorer.controls and "inner.k_d" in explorer.controls
    assert not explorer.apply_text("controller.m_y=0.3")
    assert explorer.error == ("set controller.m_y is predefined_time.m_y: the predefined_time component is arctan, "
                              "which has no m_y; its fields are rho2")
    assert not explorer.apply_text("noise.seed=3")
    assert explorer.error.startswith("set noise.seed changes nothing: the loop as configured does not read ")
    explorer.static["predefined_time"].value = "paper"
    assert "predefined_time.rho2" not in explorer.controls
    assert "predefined_time.m_y" in explorer.controls and "predefined_time.sigma_w" in explorer.controls
    # every law of the library is offered, with its own fields
    assert set(PREDEFINED_TIME_FUNCTIONS) <= set(explorer.static["predefined_time"].options)
    explorer.static["predefined_time"].value = "kappa_rational"
    assert {"predefined_time.a", "predefined_time.rho2"} <= set(explorer.controls)
    explorer.static["predefined_time"].value = "paper"


def test_a_bad_free_text_value_shows_the_clis_line_in_the_widget(explorer, capsys):
    assert cli.main(["simulate", "--preset", "nominal", "--set", "outer.T_y=-1"]) == 2
    line = capsys.readouterr().err.strip().removeprefix("fmomr simulate: error: ")
    assert not explorer.apply_text("outer.T_y=-1")
    assert explorer.error == line  # the same one line as the CLI, shown in the widget
    assert html.unescape(explorer.message.value).count(line) == 1 and "Traceback" not in explorer.message.value
    assert not explorer.apply_text("settings.dt=0.5")
    assert explorer.error.startswith("settings.dt = 0.5 is out of range")
    assert explorer.apply_text("inner.k_d=3.0") and explorer.error == explorer.message.value == ""
    assert explorer.controls["inner.k_d"].value == pytest.approx(3.0)


@pytest.mark.extended  # about 11 s on 2 cores
def test_a_dragged_slider_runs_only_its_last_value():
    ex = Explorer("nominal", batch=4, horizon=0.5, debounce_s=0.2)
    updates = ex.updates
    for v in (0.30, 0.35, 0.40, 0.45):  # a drag: four values inside the debounce window
        ex.controls["outer.T_y"].value = v
    time.sleep(0.6)
    ex.flush()
    assert ex.updates == updates + 1
    assert ex.last["bound"][1] == pytest.approx(0.45)


def _pixels(png: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def test_an_update_redraws_only_what_changed_and_shows_what_a_full_draw_shows():
    ex = Explorer("nominal", **SMALL)
    ex.controls["outer.T_y"].value = 0.45
    redraws, before = ex.redraws, _pixels(ex.image.value)
    ex.controls["outer.T_y"].value = 0.44  # the data stay inside the axes: no full redraw
    assert ex.redraws == redraws
    shown = _pixels(ex.image.value)
    assert (shown != before).any(axis=2).sum() > 0  # the new values are drawn
    figure = ex.figure  # a plain draw of the same figure, every artist included
    figure.canvas.draw()
    full = np.asarray(figure.canvas.buffer_rgba())
    # Only the legends differ: a full draw puts them over the points, the update under them.
    assert (shown != full).any(axis=2).mean() < 0.005
    # Data outside the limits: the axes follow them, and the background is drawn again.
    ex.controls["outer.T_y"].value = 0.05
    ex.controls["outer.T_y"].value = 0.45
    assert ex.redraws > redraws
    ax = ex.view.artists["axes"][1, 1]
    assert ax.get_ylim()[1] >= 0.45 and ex.view.artists["bound"][1].get_ydata()[0] == pytest.approx(0.45)


def test_a_limit_slider_at_its_top_is_no_limit_and_the_text_field_moves_it(explorer):
    slider = explorer.controls["limits.torque"]
    top = 10.0 ** slider.max  # a log slider: its max is the exponent
    assert slider.value == top  # the nominal preset has no torque limit: the slider's top
    assert explorer.values()["limits"]["torque"] == [float("inf")] * 4
    slider.value = 10.0 ** 2
    assert explorer.values()["limits"]["torque"] == pytest.approx([100.0] * 4)
    assert explorer.apply_text("limits.torque=50") and slider.value == pytest.approx(50.0)
    assert explorer.values()["limits"]["torque"] == pytest.approx([50.0] * 4)
    assert explorer.apply_text("limits.torque=none") and slider.value == top
    assert explorer.values()["limits"]["torque"] == [float("inf")] * 4
