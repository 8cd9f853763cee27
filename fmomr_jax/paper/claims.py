"""The paper's published numbers, the conditions we reproduce them under, and its claims.

Qin et al., Processes 2023, 11(1), 23, Sec. 5 (docs/model.md §10, §11, §13). Three things live here:

- :data:`TABLE4`: the overshoot peaks and settling times the paper publishes (Table 4);
- the *reproduction conditions*: the paper states no sample time, actuator limits, noise
  levels or baseline gains, so :func:`scenario` names the ones used here (documented in
  ``docs/reproduction.md``), and :func:`baseline_grid_search` is how the baseline gains of the
  presets were chosen;
- the claims of Sec. 5, each a pure function of a few measured numbers returning a
  :class:`ClaimResult` (so a test can flip the numbers and watch the verdict flip).
  Continuous measures (IAE, rms) must differ by more than :data:`MARGIN` to count; Table 4's
  overshoot and settling time, and the wheel-1 error, compare strictly (a tie is not "smaller").
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from ..engine.metrics import AXES

# ---------------------------------------------------------------------------------------------
# Published numbers
# ---------------------------------------------------------------------------------------------

#: Table 4 (overshoot peak in m or rad, settling time in s), T1FNNPTC ("ptc") vs FPFNNSMC.
TABLE4 = {
    "ptc": {"x": (0.03279, 0.2), "y": (-0.01, 0.554), "theta": (0.03, 0.14)},
    "fpfnnsmc": {"x": (0.08314, 0.4654), "y": (0.0, 0.714), "theta": (-0.246, 0.404)},
}

#: The paper's names for our controller keys (legends use them).
LABELS = {"ptc": "T1FNNPTC", "ptc_no_fnn": "PTC (no T1FNN)", "smc": "SMC", "fpfnnsmc": "FPFNNSMC"}

# ---------------------------------------------------------------------------------------------
# Reproduction conditions
# ---------------------------------------------------------------------------------------------

#: Actuator limits used for every reproduction run (**Choice**, unstated in the paper): each
#: component of the commanded twist within 2 (m/s, m/s, rad/s) and each wheel torque within
#: 1e4 N m. Without a twist limit the exact-flow transient asks for ~1e8 N m; with a torque
#: limit alone the outer loop winds up and the proposed controller does not settle.
REPRODUCTION_LIMITS = {"twist": 2.0, "torque": 1e4}

#: Settling band for the wheel-speed error of Fig. 10 (rad/s; the circle needs ~20 rad/s).
WHEEL_BAND = 1.0


def scenario(kind: str, controller: str, t_final: float, *, filter: bool = True, sets=()):
    """The :class:`~fmomr_jax.config.Config` of one reproduction run (time series recorded).

    ``kind``: ``"clean"`` (preset ``nominal``: noise off, band 0.02; Figs. 6-12, Table 4) or
    ``"noisy"`` (preset ``paper``: noise of docs/model.md §8.1, band 0.05; Figs. 13-15).
    Both add :data:`REPRODUCTION_LIMITS`; ``sets`` (``SECTION.KEY=VALUE`` strings or
    ``(section, key, value)`` triples) are applied last, so a user can move any of them.
    """
    from ..config import ConfigError, load_config

    presets = {"clean": "nominal", "noisy": "paper"}
    if kind not in presets:
        raise ConfigError(f"scenario = {kind!r} is unknown: allowed one of {list(presets)}")
    base = [
        ("components", "controller", controller),
        ("components", "estimator", "kalman" if filter else "none"),
        ("settings", "t_final", float(t_final)),
        ("settings", "record", True),
        ("limits", "twist", REPRODUCTION_LIMITS["twist"]),
        ("limits", "torque", REPRODUCTION_LIMITS["torque"]),
    ]
    return load_config(presets[kind], sets=base + list(sets))


def baseline_grid_search(kp=(3.0, 5.0, 7.0, 10.0, 15.0), smc_gain=(300.0, 1000.0, 3000.0, 10000.0),
                         smc_boundary=(1.0, 2.0, 5.0, 10.0, 20.0, 50.0), seeds=(0, 1), t_final=5.0,
                         max_slope_ts=0.5):
    """Rank baseline gains by the mean total IAE of ``smc`` and ``fpfnnsmc`` (how the presets' gains were chosen).

    Every combination runs under the noisy reproduction scenario (the paper's noise and
    filter, :data:`REPRODUCTION_LIMITS`) for each noise seed, one ``kp`` for all three axes.
    Objective: IAE_x + IAE_y + IAE_theta, averaged over the seeds and the two baselines.
    Noise is what keeps the gains finite: noise-free, every gain beyond the twist limit's
    reach ties. Combinations whose boundary-layer slope smc_gain/smc_boundary exceeds
    ``max_slope_ts / Ts`` are skipped (a slope near 2/Ts is the discrete stability edge; such
    a loop chatters), as are any with a failed run.

    Returns:
      list of dicts (kp, smc_gain, smc_boundary, iae_smc, iae_fpfnnsmc, objective), best first.
    """
    import jax.numpy as jnp

    from ..engine.batch import simulate_batch
    from ..params import replace

    combos = [c for c in itertools.product(kp, smc_gain, smc_boundary, seeds)]
    grid = np.array([c[:3] for c in combos], float)
    seed = jnp.asarray(np.array([c[3] for c in combos], np.int32))
    totals = {}
    for controller in ("smc", "fpfnnsmc"):
        cfg = scenario("noisy", controller, t_final, sets=[("settings", "record", False)])
        dt = cfg.settings.dt
        p = replace(cfg.params, **{"outer.kp_x": grid[:, 0], "outer.kp_y": grid[:, 0],
                                   "outer.kp_theta": grid[:, 0], "inner.smc_gain": grid[:, 1],
                                   "inner.smc_boundary": grid[:, 2], "noise.seed": seed})
        m = simulate_batch(p, cfg.settings).metrics
        iae = np.asarray(m["iae"]).sum(axis=1)
        iae = np.where(np.asarray(m["status"]) == 0, iae, np.inf)
        totals[controller] = iae.reshape(-1, len(seeds)).mean(axis=1)
    rows = []
    for i, (k, g, b) in enumerate(dict.fromkeys(tuple(c[:3]) for c in combos)):
        if g / b > max_slope_ts / dt:
            continue
        objective = 0.5 * (totals["smc"][i] + totals["fpfnnsmc"][i])
        if math.isfinite(objective):
            rows.append({"kp": k, "smc_gain": g, "smc_boundary": b, "iae_smc": float(totals["smc"][i]),
                         "iae_fpfnnsmc": float(totals["fpfnnsmc"][i]), "objective": float(objective)})
    return sorted(rows, key=lambda r: r["objective"])


# ---------------------------------------------------------------------------------------------
# Signal helpers (numpy, on recorded series; same definitions as metrics.py)
# ---------------------------------------------------------------------------------------------


def settling_time(t, e, band):
    """First sample time after which ``|e| <= band`` for good; 0 if never outside, NaN if the last sample is outside.

    ``t``: ``Float[Array, "N"]``; ``e``: ``Float[Array, "N ..."]`` (trailing axes kept).
    """
    t, e = np.asarray(t), np.asarray(e)
    outside = np.abs(e) > band
    n = len(t)
    idx = np.arange(n).reshape((n,) + (1,) * (e.ndim - 1))
    last = np.max(np.where(outside, idx, -1), axis=0)
    dt = t[1] - t[0] if n > 1 else 0.0
    return np.where(last >= n - 1, np.nan, (last + 1) * dt)


def overshoot(e):
    """Largest excursion opposite in sign to e(0), signed; for e(0) = 0 the signed extreme."""
    e = np.asarray(e)
    e0, hi, lo = e[0], e.max(axis=0), e.min(axis=0)
    extreme = np.where(np.abs(hi) >= np.abs(lo), hi, lo)
    return np.where(e0 > 0, np.minimum(lo, 0.0), np.where(e0 < 0, np.maximum(hi, 0.0), extreme))


def rms(x, axis=0):
    return np.sqrt(np.mean(np.square(np.asarray(x)), axis=axis))


def steady_window(t_final: float) -> float:
    """Start of the window for steady-state measures: 1 s, or half the horizon if shorter."""
    return min(1.0, 0.5 * t_final)


# ---------------------------------------------------------------------------------------------
# Claims of Sec. 5 (docs/model.md §13)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClaimResult:
    key: str
    section: str  # where the paper makes it
    statement: str  # the paper's claim, paraphrased
    held: bool
    evidence: str  # the measured numbers, in words
    checks: dict = field(default_factory=dict)  # each sub-comparison -> bool


#: Relative margin for the continuous measures (IAE, rms): "lower" means lower by more than
#: 1 %, so a verdict never rests on a noise-level difference. Ties within it count as "as good".
MARGIN = 0.01


def _lower(a, b) -> bool:
    """a is lower than b by more than :data:`MARGIN` (both non-negative)."""
    return float(a) < (1.0 - MARGIN) * float(b)


def _never_to_inf(x):
    x = float(x)
    return math.inf if math.isnan(x) else x


def _fmt(x):
    return "never" if (isinstance(x, float) and math.isinf(x)) else f"{x:.4g}"


def claim_tracking(position_iae: dict) -> ClaimResult:
    """Fig. 6-9: the proposed controller tracks at least as well as FPFNNSMC, and better than SMC.

    ``position_iae``: controller -> IAE_x + IAE_y (m s).
    """
    p, f, s = (float(position_iae[k]) for k in ("ptc", "fpfnnsmc", "smc"))
    checks = {"ptc <= fpfnnsmc (within 1 %)": p <= (1.0 + MARGIN) * f, "ptc < smc": _lower(p, s)}
    return ClaimResult(
        "tracking", "5.1, Figs. 6-9",
        "T1FNNPTC tracks the circle at least as well as FPFNNSMC and better than SMC",
        all(checks.values()),
        f"position IAE (x + y): T1FNNPTC {_fmt(p)}, FPFNNSMC {_fmt(f)}, SMC {_fmt(s)} m s", checks)


def claim_smc_worst(position_iae: dict) -> ClaimResult:
    """Fig. 6: SMC is worse than both others 'because of the absence of T1FNN'."""
    p, f, s = (float(position_iae[k]) for k in ("ptc", "fpfnnsmc", "smc"))
    checks = {"smc > fpfnnsmc": _lower(f, s), "smc > ptc": _lower(p, s)}
    return ClaimResult(
        "smc_worst", "5.1, Fig. 6",
        "SMC (no T1FNN) tracks worse than both T1FNNPTC and FPFNNSMC",
        all(checks.values()),
        f"position IAE (x + y): SMC {_fmt(s)} vs FPFNNSMC {_fmt(f)} and T1FNNPTC {_fmt(p)} m s", checks)


def claim_table4(ptc: dict, fpfnnsmc: dict) -> ClaimResult:
    """Table 4: smaller overshoot peak (in magnitude) and settling time than FPFNNSMC on every axis.

    ``ptc``, ``fpfnnsmc``: axis -> (overshoot, settling time); a NaN settling time (never)
    counts as infinite.
    """
    checks, parts = {}, []
    for axis in AXES:
        (op, sp), (of, sf) = ptc[axis], fpfnnsmc[axis]
        sp, sf = _never_to_inf(sp), _never_to_inf(sf)
        checks[f"|overshoot_{axis}| smaller"] = abs(op) < abs(of)
        checks[f"settling_{axis} smaller"] = sp < sf
        parts.append(f"{axis}: overshoot {op:.4g} vs {of:.4g}, settling {_fmt(sp)} vs {_fmt(sf)} s")
    held = sum(checks.values())
    return ClaimResult(
        "table4", "5.1, Table 4",
        "T1FNNPTC has a smaller overshoot peak and settling time than FPFNNSMC on every axis",
        all(checks.values()),
        "T1FNNPTC vs FPFNNSMC, " + "; ".join(parts) + f" ({held} of {len(checks)} comparisons hold)", checks)


def claim_wheel1(wheel1: dict) -> ClaimResult:
    """Fig. 10: the wheel-1 speed error of T1FNNPTC converges faster and overshoots less than both others.

    ``wheel1``: controller -> (settling time into :data:`WHEEL_BAND`, |overshoot|) of e_w1.
    """
    checks = {}
    for other in ("fpfnnsmc", "smc"):
        checks[f"settles before {other}"] = _never_to_inf(wheel1["ptc"][0]) < _never_to_inf(wheel1[other][0])
        checks[f"overshoots less than {other}"] = abs(wheel1["ptc"][1]) < abs(wheel1[other][1])
    text = ", ".join(f"{LABELS[k]} {_fmt(_never_to_inf(v[0]))} s / {abs(v[1]):.3g} rad/s" for k, v in wheel1.items())
    return ClaimResult(
        "wheel1", "5.1, Fig. 10",
        "the wheel-1 speed error of T1FNNPTC converges faster and with less overshoot than the other two",
        all(checks.values()), f"settling into ±{WHEEL_BAND:g} rad/s / |overshoot|: {text}", checks)


def claim_network_wheel_error(rms_with: float, rms_without: float, t_from: float) -> ClaimResult:
    """Fig. 11: with T1FNN the wheel-speed tracking error is smaller (rms over the four wheels, t >= t_from)."""
    ok = _lower(rms_with, rms_without)
    return ClaimResult(
        "network_wheel_error", "5.2, Fig. 11",
        "the T1FNN lowers the wheel-speed tracking error",
        ok, f"rms wheel-speed error for t >= {t_from:g} s: with T1FNN {rms_with:.5g}, without {rms_without:.5g} rad/s",
        {"with < without": ok})


def claim_network_indices(with_fnn: dict, without_fnn: dict) -> ClaimResult:
    """Fig. 12: with T1FNN the ITAE, IAE and ISE are lower (each index on each axis).

    ``with_fnn``, ``without_fnn``: index name ('itae', 'iae', 'ise') -> 3 values over the axes.
    """
    checks = {}
    for index in ("itae", "iae", "ise"):
        for i, axis in enumerate(AXES):
            checks[f"{index}_{axis}"] = _lower(with_fnn[index][i], without_fnn[index][i])
    held = [k for k, v in checks.items() if v]
    failed = [k for k, v in checks.items() if not v]
    return ClaimResult(
        "network_indices", "5.2, Fig. 12",
        "the T1FNN lowers the ITAE, IAE and ISE of the tracking error",
        all(checks.values()),
        f"{len(held)} of {len(checks)} index-axis pairs lower (by > 1 %) with T1FNN"
        + (f"; not lower: {', '.join(failed)}" if failed else ""), checks)


def _lower_per_axis(lower, higher) -> tuple[dict, str]:
    """Per axis: is ``lower`` below ``higher`` (by the claims' margin)? And 'x a vs b, ...'."""
    checks = {f"{axis}": _lower(lower[i], higher[i]) for i, axis in enumerate(AXES)}
    text = ", ".join(f"{axis} {float(lower[i]):.3g} vs {float(higher[i]):.3g}" for i, axis in enumerate(AXES))
    return checks, text


def claim_filter(rms_estimate: dict | list, rms_measured: dict | list) -> ClaimResult:
    """Figs. 13-15: the filtered position is closer to the truth than the measurement (rms, per axis)."""
    checks, text = _lower_per_axis(rms_estimate, rms_measured)
    return ClaimResult(
        "filter", "5.3, Figs. 13-15",
        "the Kalman estimate is closer to the true pose than the raw measurement",
        all(checks.values()), f"rms error of estimate vs measurement: {text} (m, m, rad)", checks)


def claim_filter_tracking(rms_filtered: dict | list, rms_unfiltered: dict | list, t_from: float) -> ClaimResult:
    """Sec. 5.3: with the filter in the feedback the true tracking error is smaller than without it."""
    checks, text = _lower_per_axis(rms_filtered, rms_unfiltered)
    return ClaimResult(
        "filter_tracking", "5.3",
        "feeding back the estimate instead of the raw measurement gives a smaller true tracking error",
        all(checks.values()), f"rms true tracking error for t >= {t_from:g} s, filter on vs off: {text}", checks)


def claim_predefined_bound(settling: list, bound: list) -> ClaimResult:
    """Sec. 3 (the design claim behind Table 4): every axis settles within its predefined time T."""
    checks = {axis: _never_to_inf(settling[i]) <= float(bound[i]) for i, axis in enumerate(AXES)}
    text = ", ".join(f"{axis} {_fmt(_never_to_inf(settling[i]))} s (T = {float(bound[i]):g})"
                     for i, axis in enumerate(AXES))
    return ClaimResult(
        "predefined_bound", "3, Table 4",
        "T1FNNPTC settles on every axis within its predefined time T "
        "(Table 4's own y, 0.554 s > T_y = 0.5 s, does not)",
        all(checks.values()), f"settling times: {text}", checks)
