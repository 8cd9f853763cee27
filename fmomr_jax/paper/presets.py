"""Named presets, as plain nested dictionaries in the TOML config's form.

- ``paper``: Tables 2-3 of the paper, measurement noise as docs/model.md §8.1 (position
  std 0.1 m = sqrt(R), velocity std sqrt(20) m/s = sqrt(Q)), band 0.05 (the noise leaves a
  floor of about 0.013 m rms, so a 0.02 band is never entered for good).
- ``nominal``: the same robot and gains, noise off, band 0.02; uncertainty and network on.
  The predefined bound is a deterministic claim: verify it here.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from ..errors import ConfigError, did_you_mean

_PAPER: dict[str, dict[str, Any]] = {
    # The loop's parts: the proposed controller (outer and inner laws, the T1FNN), the Kalman
    # filter, the noise, the circle, the wheel dynamics (4).
    "components": {"controller": "ptc", "estimator": "kalman", "sensor": "gaussian", "reference": "circle",
                   "plant": "dynamic"},
    "settings": {
        "dt": 1e-3,
        "t_final": 10.0,
        "substeps": 1,
        "discretization": "exact",
        "band": 0.05,
        "coupling": False,
        "dtype": "float64",
        "saturation": "hard",
        "record": False,
        "divergence_position": 1e3,
        "divergence_wheel_speed": 1e6,
        "checkpoint_segments": 0,
    },
    "robot": {
        "lx": 0.16,
        "ly": 0.12,
        "mass": 5.5,
        "radius": 0.05,
        "I_z": 6.921,
        "I_w": 6.921,
        "damping": [1.0, 1.0, 1.0, 1.0],
    },
    # The laws' gains (Table 3), each in the section of its component's kind. [outer] and
    # [inner] hold the gains of the proposed laws and of the baselines (components.controller
    # chooses which laws the loop is made of, and they read their own).
    "outer": {
        "T_x": 1.0,
        "T_y": 0.5,
        "T_theta": 1.0,
        # Baseline gains (docs/model.md §10), chosen by paper.baseline_grid_search: the best mean
        # IAE of smc and fpfnnsmc under the paper's noise and the reproduction limits
        # (docs/reproduction.md). smc_gain / smc_boundary = 500 1/s = 0.5 / Ts.
        "kp_x": 7.0,
        "kp_y": 7.0,
        "kp_theta": 7.0,
    },
    "inner": {"T_w": 0.2, "k_d": 2.0, "smc_gain": 1e4, "smc_boundary": 20.0},
    "compensator": {"gamma_r": 0.01, "fnn_centres": [-100.0, -50.0, 0.0, 50.0, 100.0], "fnn_width": 5.0},
    # The paper's h (10) in every loop: m and sigma per loop.
    "predefined_time": {
        "m_x": 0.2,
        "m_y": 0.2,
        "m_theta": 0.2,
        "m_w": 0.2,
        "sigma_x": 0.2,
        "sigma_y": 0.2,
        "sigma_theta": 0.2,
        "sigma_w": 0.2,
    },
    "filter": {"Q": [20.0, 20.0, 20.0], "R": [0.01, 0.01, 0.01]},
    "noise": {
        "enabled": True,
        "position_std": [0.1, 0.1, 0.1],
        "velocity_std": [math.sqrt(20.0)] * 3,
        "seed": 0,
    },
    "limits": {"twist": math.inf, "wheel_speed": math.inf, "torque": math.inf},
    "initial": {"pose": [0.0, 0.0, 0.0], "wheel_speed": [0.0, 0.0, 0.0, 0.0]},
    "reference": {"radius": 1.0, "rate": 1.0},
    "plant": {"uncertainty": "paper"},
}

_NOMINAL = copy.deepcopy(_PAPER)
_NOMINAL["settings"]["band"] = 0.02
_NOMINAL["noise"]["enabled"] = False

PRESETS = {"paper": _PAPER, "nominal": _NOMINAL}


def preset(name: str) -> dict:
    """A deep copy of the named preset's config dictionary."""
    if name not in PRESETS:
        raise ConfigError(f"preset = {name!r} is unknown: allowed {sorted(PRESETS)}{did_you_mean(name, PRESETS)}")
    return copy.deepcopy(PRESETS[name])
