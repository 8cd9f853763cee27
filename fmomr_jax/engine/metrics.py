"""Per-run metrics accumulated in the scan carry (Sec. 5, Table 4, Fig. 12; docs/model.md §11).

All per-axis quantities are over (x, y, theta) of the *true* body-frame tracking error at the
sample times t_k = k Ts, k = 0..N-1, in the signal's unit (m, m, rad):

- settling time: the first sample time after which |e| stays within the absolute band b
  (NaN if the last sample is still outside); 0 if it never leaves the band;
- overshoot peak: the largest excursion of the opposite sign to e(0) (for e(0) = 0: the
  signed extreme);
- IAE = sum |e| Ts, ISE = sum e^2 Ts, ITAE = sum t |e| Ts (rectangle rule);
- the noise floor: rms and peak of |e| over the last second (the whole run if shorter);
- peak |tau| and peak |omega| over all wheels;
- the mean torque: the mean over samples of the wheels' mean |tau_i| (N m), and the torque's
  total variation per second: sum_k mean_i |tau_i(t_k) - tau_i(t_{k-1})| / ((N - 1) Ts)
  (N m/s), the command's chattering.

The carry costs O(1) memory per run, so a sweep keeps no time series.
"""

from __future__ import annotations

import enum

import jax.numpy as jnp

from .fastmath import max_abs


class Status(enum.IntEnum):
    """A run's outcome, as the loop flags it (the ``status`` metric holds its integer value).

    ``OK``: healthy to the end. ``DIVERGED``: a state went beyond ``settings.divergence_*``.
    ``NONFINITE``: a state became inf or NaN. A failed run is frozen in its last healthy state.
    """

    OK = 0
    DIVERGED = 1
    NONFINITE = 2

    @property
    def label(self) -> str:
        """'ok', 'diverged' or 'non-finite', as the sweep tables and reports write it."""
        return STATUS_NAMES[self]


# Plain ints for traced code (JAX types an IntEnum member as a strong int64, not a weak int).
STATUS_OK, STATUS_DIVERGED, STATUS_NONFINITE = int(Status.OK), int(Status.DIVERGED), int(Status.NONFINITE)
STATUS_NAMES: dict[int, str] = {STATUS_OK: "ok", STATUS_DIVERGED: "diverged", STATUS_NONFINITE: "non-finite"}
"""A status code -> its name in tables and reports (``status_name``)."""
AXES = ("x", "y", "theta")
"""The names of the three tracked axes, in the order of every per-axis metric."""


def init(e0, dtype):
    z3 = jnp.zeros(3, dtype)
    return {
        "e0": e0,
        "last_outside": jnp.full(3, -1, jnp.int32),
        "e_max": e0,
        "e_min": e0,
        "iae": z3,
        "ise": z3,
        "itae": z3,
        "floor_sq": z3,
        "floor_peak": z3,
        "floor_count": jnp.zeros((), dtype),
        "peak_torque": jnp.zeros((), dtype),
        "peak_wheel_speed": jnp.zeros((), dtype),
        "soft_outside": z3,
        "torque_abs_sum": jnp.zeros((), dtype),
        "torque_variation_sum": jnp.zeros((), dtype),
        "torque_prev": jnp.zeros(4, dtype),
        "torque_count": jnp.zeros((), dtype),
    }


def error_integrals(iae, ise, itae, a, t, dt):
    """IAE, ISE and ITAE after one more sample of |e| = ``a`` at time t (rectangle rule):
    sum |e| Ts, sum e^2 Ts, sum t |e| Ts. The metrics and the tuning objectives both fold them
    (the metrics only while the run is alive, the objectives always: objectives.py says why)."""
    return iae + a * dt, ise + a**2 * dt, itae + t * a * dt


def accumulate(carry, *, k, t, error, torque, wheel_speed, alive, healthy, settings):
    """Fold sample k (time t, true error ``Float[Array, "3"]``) into the carry.

    ``alive``: the run was healthy at t_k; ``healthy``: also the step from t_k was (the
    torque and wheel-speed peaks count only then, so a failed step leaves no inf or NaN).
    """
    dt = settings.dt
    a = jnp.abs(error)
    floor_start = max(settings.t_final - 1.0, 0.0)
    in_floor = (t >= floor_start - 0.5 * dt).astype(a.dtype)
    # Smooth time-outside-band surrogate of settling time (for gradients).
    kappa = 0.1 * settings.band
    iae, ise, itae = error_integrals(carry["iae"], carry["ise"], carry["itae"], a, t, dt)
    new = {
        "e0": carry["e0"],
        "last_outside": jnp.where(a > settings.band, k.astype(jnp.int32), carry["last_outside"]),
        "e_max": jnp.maximum(carry["e_max"], error),
        "e_min": jnp.minimum(carry["e_min"], error),
        "iae": iae,
        "ise": ise,
        "itae": itae,
        "floor_sq": carry["floor_sq"] + in_floor * a**2,
        "floor_peak": jnp.maximum(carry["floor_peak"], in_floor * a),
        "floor_count": carry["floor_count"] + in_floor,
        "peak_torque": jnp.maximum(carry["peak_torque"], max_abs(torque)),
        "peak_wheel_speed": jnp.maximum(carry["peak_wheel_speed"], max_abs(wheel_speed)),
        "soft_outside": carry["soft_outside"] + dt / (1.0 + jnp.exp(-(a - settings.band) / kappa)),
        # Mean |tau| and its variation per wheel; the first sample has no predecessor.
        "torque_abs_sum": carry["torque_abs_sum"] + jnp.mean(jnp.abs(torque)),
        "torque_variation_sum": carry["torque_variation_sum"]
        + jnp.where(k > 0, jnp.mean(jnp.abs(torque - carry["torque_prev"])), 0.0),
        "torque_prev": torque,
        "torque_count": carry["torque_count"] + 1.0,
    }
    # The torque's metrics count only healthy steps (a failed step's torque may be inf or NaN);
    # they are a prefix of the samples, so consecutive counted samples are consecutive in time.
    torque_gate = alive & healthy
    gate = {"peak_torque": torque_gate, "peak_wheel_speed": torque_gate, "torque_abs_sum": torque_gate,
            "torque_variation_sum": torque_gate, "torque_prev": torque_gate, "torque_count": torque_gate}
    return {key: jnp.where(gate.get(key, alive), new[key], carry[key]) for key in carry}


def metric_columns(metrics: dict) -> dict:
    """Per-run metrics ``(B, ...)`` as flat table columns: a per-axis metric ``name`` becomes
    ``name.x``, ``name.y``, ``name.theta``; ``status`` keeps its code and gains ``status_name``;
    ``within_bound.all`` says whether every axis settled by its T. The sweep tables and
    :meth:`SimulationResult.to_dataframe <fmomr_jax.SimulationResult.to_dataframe>` use it."""
    import numpy as np

    cols = {}
    for name, values in metrics.items():
        values = np.asarray(values)
        if values.ndim == 2:
            for i, axis in enumerate(AXES):
                cols[f"{name}.{axis}"] = values[:, i]
        elif name == "status":
            cols["status"] = values.astype(np.int8)
            cols["status_name"] = np.array([STATUS_NAMES[int(s)] for s in values], object)
        else:
            cols[name] = values
    cols["within_bound.all"] = np.all(np.asarray(metrics["within_bound"]), axis=1)
    return cols


def overshoot(e0, e_max, e_min):
    """Largest excursion opposite in sign to e0 (signed); for e0 = 0 the signed extreme."""
    extreme = jnp.where(jnp.abs(e_max) >= jnp.abs(e_min), e_max, e_min)
    return jnp.where(e0 > 0, jnp.minimum(e_min, 0.0), jnp.where(e0 < 0, jnp.maximum(e_max, 0.0), extreme))


def finalize(carry, *, status, bound, settings, predicted):
    """Per-run metrics from the carry. ``bound``: ``Float[Array, "3"]``; ``predicted``: the
    band-entry times the loop's outer law predicts from e0 (the paper's t_b of (29)-(31) for
    its own), ``Float[Array, "3"]``."""
    n = settings.n_steps
    last = carry["last_outside"]
    dtype = carry["iae"].dtype
    # A run that failed has no settling time (its frozen error would look settled).
    never = (last >= n - 1) | (status != STATUS_OK)
    settling = jnp.where(never, jnp.nan, (last + 1).astype(dtype) * settings.dt)
    count = jnp.maximum(carry["floor_count"], 1.0)
    return {
        "e0": carry["e0"],
        "settling_time": settling,
        "bound": bound,
        "predicted": predicted,
        "within_bound": settling <= bound,  # NaN (never settled) compares False
        "overshoot": overshoot(carry["e0"], carry["e_max"], carry["e_min"]),
        "iae": carry["iae"],
        "ise": carry["ise"],
        "itae": carry["itae"],
        "floor_rms": jnp.sqrt(carry["floor_sq"] / count),
        "floor_peak": carry["floor_peak"],
        "soft_outside": carry["soft_outside"],
        "peak_torque": carry["peak_torque"],
        "peak_wheel_speed": carry["peak_wheel_speed"],
        "mean_torque": carry["torque_abs_sum"] / jnp.maximum(carry["torque_count"], 1.0),
        "torque_variation": carry["torque_variation_sum"] / (jnp.maximum(carry["torque_count"] - 1.0, 1.0) * settings.dt),
        "status": status,
    }
