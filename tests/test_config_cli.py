import copy
import json
import subprocess
import sys

import numpy as np
import pytest

import fmomr_jax as fm
from fmomr_jax.cli import main
from fmomr_jax.config import ConfigError, parse_set


def test_presets_differ_only_where_documented():
    paper, nominal = copy.deepcopy(fm.load_config("paper").data), fm.load_config("nominal").data
    assert paper["noise"]["enabled"] and not nominal["noise"]["enabled"]
    assert paper["settings"]["band"] == 0.05 and nominal["settings"]["band"] == 0.02
    paper["noise"]["enabled"], paper["settings"]["band"] = False, 0.02
    assert paper == nominal
    cfg = fm.load_config("paper")
    s = cfg.settings
    assert s.dt == 1e-3 and s.t_final == 10.0 and s.discretization == "exact" and cfg.params.sensor.enabled


def test_set_values_parse_as_toml():
    assert parse_set("initial.pose=[0.5,0.3,0.4]") == ("initial", "pose", [0.5, 0.3, 0.4])
    assert parse_set("settings.controller=smc") == ("components", "controller", "smc")  # its one name
    assert parse_set("settings.filter=false") == ("components", "estimator", "none")
    assert parse_set("settings.uncertainty=none") == ("plant", "uncertainty", "none")
    assert parse_set('components.controller="smc"') == ("components", "controller", "smc")
    assert parse_set("limits.torque=none") == ("limits", "torque", "none")
    cfg = fm.load_config("nominal", sets=["limits.torque=none", "limits.twist=[1, 2, 3]", "compensator.fnn_width=7"])
    assert cfg.data["limits"]["torque"] == [float("inf")] * 4
    np.testing.assert_array_equal(np.asarray(cfg.params.limits.twist), [1, 2, 3])
    assert cfg.params.compensator.fnn_width.shape == (5, 4)


@pytest.mark.parametrize(
    "item, words",
    [
        ("predefined_time.m_x=0.7", ["predefined_time.m_x", "0.7", "0.0 < m_x < 0.5"]),
        ("predefined_time.sigma_y=0", ["predefined_time.sigma_y", "0 ", "0.0 < sigma_y"]),
        ("outer.T_x=-1", ["outer.T_x", "-1"]),
        ("settings.dt=0.3", ["settings.dt", "0.3", "inner.T_w = 0.2"]),
        ("settings.t_final=0", ["settings.t_final", "0"]),
        ("initial.pose=[1, 2]", ["initial.pose", "2 entries", "3"]),
        ("initial.pose=[1, 2, nan]", ["initial.pose", "finite"]),
        ("filter.R=[0.01, 0, 0.01]", ["filter.R"]),
        ("settings.controler=ptc", ["settings.controler", "did you mean 'components.controller'"]),
        ("settings.controller=pct", ["components.controller", "'pct'", "did you mean 'ptc'"]),
        ("settings.reference=circel", ["components.reference", "did you mean 'circle'"]),
        ("components.controller=pct", ["components.controller", "'pct'", "did you mean 'ptc'"]),
        ("settings.filter=1", ["settings.filter = 1", "true or false", "components.estimator"]),
        ("settings.substeps=1.5", ["settings.substeps", "wrong type"]),
        ("settings.coupling=1", ["settings.coupling", "true or false"]),
        ("robt.mass=3", ["[robt]", "did you mean 'robot'"]),
        ("outer.T_y", ["malformed"]),
    ],
)
def test_bad_values_name_field_value_and_range(item, words):
    with pytest.raises(ConfigError) as info:
        fm.load_config("nominal", sets=[item])
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, (word, message)


def test_unknown_preset_and_file_sections(tmp_path):
    with pytest.raises(ConfigError, match="did you mean 'paper'"):
        fm.load_config("papr")
    f = tmp_path / "c.toml"
    f.write_text('preset = "nominal"\n[controler]\nT_x = 2.0\n')
    with pytest.raises(ConfigError, match="did you mean 'controller'"):
        fm.load_config(config=f)


def test_config_file_names_a_base_preset_and_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('preset = "nominal"\n[controller]\nT_y = 0.4\n[settings]\nt_final = 0.2\n')
    cfg = fm.load_config(config=f, sets=["outer.T_y=0.3"])
    assert cfg.data["noise"]["enabled"] is False  # from the nominal base
    assert cfg.data["outer"]["T_y"] == 0.3  # --set wins over the file
    assert cfg.settings.t_final == 0.2
    # the resolved config round-trips through TOML
    g = tmp_path / "resolved.toml"
    g.write_text(cfg.to_toml())
    assert fm.load_config(config=g).data == cfg.data


@pytest.mark.parametrize("centres, widths, shape", [(0.0, 5.0, (1, 4)), ([-50.0, 50.0], 5.0, (2, 4)),
                                                    ([[0.0, 1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0, 4.0]], (1, 4))])
def test_rule_bases_become_k_rows_of_four(centres, widths, shape):
    """A scalar centre is one rule (found by the CLI property test: it used to reach the loop
    as a 0-d array)."""
    cfg = fm.load_config("nominal", sets=[f"compensator.fnn_centres={centres}", f"compensator.fnn_width={widths}",
                                          "settings.t_final=0.01"])
    assert cfg.params.compensator.fnn_centres.shape == shape == cfg.params.compensator.fnn_width.shape
    assert int(fm.simulate(cfg.params, cfg.settings).metrics["status"]) == 0


def test_noise_covariance_alias():
    cfg = fm.load_config("paper", sets=["noise.position_covariance=0.04"])
    np.testing.assert_allclose(np.asarray(cfg.params.sensor.position_std), [0.2, 0.2, 0.2])


def test_cli_bad_value_exits_2_with_one_line():
    proc = subprocess.run([sys.executable, "-m", "fmomr_jax.cli", "simulate", "--set", "predefined_time.m_x=0.7"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "predefined_time.m_x = 0.7" in lines[0] and "0.0 < m_x < 0.5" in lines[0]


def test_cli_simulate_writes_its_files(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["simulate", "--preset", "nominal", "--set", "settings.t_final=0.3",
               "--set", "initial.pose=[0.5, 0.3, 0.4]", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "settle" in text and "status: ok" in text
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["status"] == "ok"
    assert set(summary["axes"]) == {"x", "y", "theta"}
    for axis in summary["axes"].values():
        assert {"e0", "settling_time", "bound", "predicted", "within_bound", "overshoot", "iae", "ise", "itae"} <= set(axis)
    assert {"peak_torque", "peak_wheel_speed", "mean_torque", "torque_variation"} <= set(summary)
    np.testing.assert_allclose(summary["axes"]["y"]["e0"], 0.7 * np.cos(0.4) + 0.5 * np.sin(0.4), rtol=1e-12)
    rollout = np.load(out / "rollout.npz")
    assert rollout["error"].shape == (300, 3)
    for name in ("trajectory.png", "errors.png"):
        assert (out / name).stat().st_size > 10_000
