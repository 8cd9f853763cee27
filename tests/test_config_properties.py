"""Property-based checks (hypothesis): any config or --set string gives one clear error line
or a finite run; never a traceback, never a hang."""

import contextlib
import io
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fmomr_jax as fm
from fmomr_jax.cli import main
from fmomr_jax.config import SCHEMA, ConfigError

PATHS = [f"{section}.{key}" for section, keys in SCHEMA.items() for key in keys]

toml_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: repr(x).replace("nan", "nan").replace("inf", "inf")),
    st.integers(-10**20, 10**20).map(str),
    st.booleans().map(lambda b: str(b).lower()),
    st.sampled_from(['"ptc"', '"smc"', "exact", "explicit", '"circle"', "none", "float32", '"x"', "[]", "{a = 1}",
                     "1979-05-27", "[1, 2]", "[0.5, 0.3, 0.4]", "[1, 2, 3, 4]", "[[1, 2, 3, 4]]", "[nan, 1, 2]",
                     "[-1, 1, 1]", "'", "[1, 'a', 3]", "1e400", "-0.0", "1e-300"]),
    st.text(max_size=12),
)
set_strings = st.one_of(
    st.builds(lambda p, v: f"{p}={v}", st.sampled_from(PATHS), toml_values),
    st.builds(lambda p, v: f"{p}={v}", st.text(max_size=20), toml_values),
    st.text(max_size=30),
)


def _one_line(err: ConfigError):
    text = str(err)
    assert text and "\n" not in text and "Traceback" not in text


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(set_strings, min_size=1, max_size=3))
def test_any_set_string_validates_or_fails_with_one_line(items):
    try:
        cfg = fm.load_config("nominal", sets=items)
    except ConfigError as err:
        _one_line(err)
        return
    # a config that validates always builds its pytrees
    cfg.params, cfg.settings


@settings(max_examples=25, deadline=None)
@given(st.lists(set_strings, min_size=1, max_size=2))
def test_cli_never_tracebacks(items):
    argv = ["simulate", "--preset", "nominal", "--set", "settings.t_final=0.003"]
    for item in items:
        argv += ["--set", item]
    argv += ["--set", "settings.t_final=0.003", "--set", "settings.dt=0.001"]  # keep any valid run tiny
    err_buffer, out_buffer = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err_buffer), contextlib.redirect_stdout(out_buffer):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse usage errors exit 2 by themselves
            rc = exc.code
    assert rc in (0, 2)
    err = err_buffer.getvalue()
    assert "Traceback" not in err
    if rc == 2:
        lines = err.strip().splitlines()
        # a ConfigError is one line; an argparse usage error is its usage block + one error line
        assert "error:" in lines[-1] and sum("error:" in line for line in lines) == 1, lines


def _finite_or_flagged(metrics):
    status = int(metrics["status"])
    if status == 0:
        for key in ("iae", "ise", "itae", "peak_torque", "peak_wheel_speed", "e0", "overshoot"):
            assert np.all(np.isfinite(np.asarray(metrics[key]))), key
    else:
        assert status in (1, 2)
        assert np.all(np.isnan(np.asarray(metrics["settling_time"])))


positive = st.floats(1e-3, 1e3)
values = st.fixed_dictionaries({
    "outer.T_x": st.floats(0.01, 100.0),
    "outer.T_y": st.floats(0.01, 100.0),
    "predefined_time.m_y": st.floats(1e-3, 0.499),
    "predefined_time.sigma_y": st.floats(1e-2, 10.0),
    "inner.T_w": st.floats(0.01, 10.0),
    "predefined_time.m_w": st.floats(1e-3, 0.499),
    "inner.k_d": st.floats(0.0, 1e3),
    "compensator.gamma_r": st.floats(1e-4, 10.0),
    "robot.mass": st.floats(0.1, 100.0),
    "limits.torque": st.one_of(st.just(math.inf), positive),
    "initial.pose": st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3),
    "initial.wheel_speed": st.lists(st.floats(-1e4, 1e4), min_size=4, max_size=4),
})


@settings(max_examples=40, deadline=None)
@given(values)
def test_random_valid_values_run_finite_or_flagged(changes):
    base = fm.load_config("nominal", sets=["settings.t_final=0.02"])
    cfg = fm.load_config("nominal", sets=["settings.t_final=0.02"] + [(*k.split("."), v) for k, v in changes.items()])
    assert cfg.settings == base.settings  # values only: the compiled function is reused
    _finite_or_flagged(fm.simulate(cfg.params, cfg.settings).metrics)


def test_huge_horizons_are_rejected_before_compiling():
    for item in ("settings.t_final=1e300", "settings.dt=1e-300"):
        try:
            fm.load_config("nominal", sets=[item])
        except ConfigError as err:
            _one_line(err)
            assert "settings." in str(err)
        else:
            raise AssertionError(item)


def test_mismatched_rule_widths_and_duplicate_noise_keys():
    for sets in (["compensator.fnn_width=[1, 2]"], ["noise.position_std=0.1", "noise.position_covariance=0.01"]):
        try:
            fm.load_config("nominal", config={"noise": {"position_std": 0.1, "position_covariance": 0.01}}
                           if "noise" in sets[0] else None, sets=[] if "noise" in sets[0] else sets)
        except ConfigError as err:
            _one_line(err)
        else:
            raise AssertionError(sets)
