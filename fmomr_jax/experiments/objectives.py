"""Differentiable objectives from a closed-loop rollout (docs/model.md §11).

Every term is a per-run integral accumulated in the scan carry next to the metrics of
``metrics.py``, so memory is O(batch) whatever the horizon (gradients: see ``checkpoint``
below). On the true body-frame error e_j(t_k) of axis j in {x, y, theta}, t_k = k Ts:

    iae_j        = sum_k |e_j| Ts                      ise_j = sum_k e_j^2 Ts
    itae_j       = sum_k t_k |e_j| Ts
    outside_j    = sum_k s((|e_j| - b)/kappa) Ts                      soft time outside the band
    late_j       = sum_k s((t_k - f T_j)/w) s((|e_j| - b)/kappa) Ts  soft time outside after f T_j
    effort       = (1/t_f) sum_k mean_i tau_i^2 Ts                    mean-square torque, (N m)^2
    twist_effort = (1/t_f) sum_k |v|^2 Ts                             mean-square commanded twist
    saturation   = (1/t_f) sum_k mean_c s((|u_c|/L_c - r)/v) Ts      soft share of time near a limit

with s the logistic sigmoid, b the settling band, kappa = ``band_softness`` b, f the
``late_fraction`` of the predefined bound T_j (f = 1: the bound itself as a soft constraint),
w = ``late_width`` seconds, and u_c every limited channel (twist, desired wheel speed, torque)
with a finite limit L_c. ``outside`` is a smooth surrogate of the settling time (it equals it
for an error that leaves the band only before settling); ``late`` is zero, up to the
sigmoids' tails, exactly when each axis is inside its band from f T_j on.

A hard clip has zero gradient while it is active, so a limit-saturation penalty only steers
the gains under ``settings.saturation = "smooth"`` (L tanh(x/L)); tune with smooth limits and
verify with hard ones (``tuning.tune`` does both).

A run that fails (diverged or non-finite) is frozen by the loop; its error terms keep
accumulating against the moving reference, so failing is never cheaper than tracking badly.
The metrics' IAE, ISE and ITAE stop at the failure instead; both fold the same increments
(``metrics.error_integrals``). The metrics' ``soft_outside`` is the surrogate ``outside`` at
kappa = 0.1 b, written as Ts / (1 + exp(-x)): the two expressions are kept apart, since one
would move the other's last bit, and the tuning's result with it.

The run's loss is ``sum_term weight_term * sum_j axis_weight_j * term_j`` (effort,
twist_effort and saturation are scalars); :func:`aggregate` turns a batch of run losses into one number
(mean, a soft maximum, or the CVaR of the worst runs).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..engine.closed_loop import run_loop
from ..engine.devices import local_devices, map_over_devices
from ..engine.metrics import error_integrals
from ..fields import Field, defaults
from ..params import Params, Settings

TERMS = ("iae", "ise", "itae", "outside", "late", "effort", "twist_effort", "saturation")
AXIS_TERMS = ("iae", "ise", "itae", "outside", "late")
AGGREGATES = ("mean", "soft_max", "cvar")


OBJECTIVE_TABLE = {
    **{term: Field("float", low=0.0, low_open=False, default=1.0 if term == "iae" else 10.0 if term == "late" else 0.0)
       for term in TERMS},
    "axis_weights": Field("vector", size=3, low=0.0, low_open=False, default=(1.0, 1.0, 1.0)),
    "late_fraction": Field("float", low=0.0, default=1.0),
    "late_width": Field("float", low=0.0, default=0.01, unit="s"),
    "band_softness": Field("float", low=0.0, default=0.1),
    "saturation_ratio": Field("float", low=0.0, default=0.9),
    "saturation_width": Field("float", low=0.0, default=0.02),
    "aggregate": Field("choice", choices=AGGREGATES, default="mean"),
    "temperature": Field("float", low=0.0, default=1.0),
    "cvar_alpha": Field("float", low=0.0, low_open=False, high=1.0, default=0.75),
}
"""The ``[tune.objective]`` table: each key's range and default (:class:`Objective`)."""
_DEFAULT = defaults(OBJECTIVE_TABLE)

@dataclass(frozen=True)
class Objective:
    """Weights and smoothing of the tuning loss (static: hashable, a change recompiles).

    Attributes:
      iae: the weight of the IAE per axis (the module's terms; 0 leaves a term out).
      ise: the weight of the ISE.
      itae: the weight of the ITAE.
      outside: the weight of the soft time outside the band.
      late: the weight of the soft time outside the band after f T_j.
      effort: the weight of the mean-square torque.
      twist_effort: the weight of the mean-square commanded twist.
      saturation: the weight of the soft share of time near a limit.
      axis_weights: weights of the axes (x, y, theta) in the per-axis terms.
      late_fraction: f, the target as a fraction of each axis's bound T_j (1: the bound).
      late_width: w, seconds: width of the time sigmoid around f T_j.
      band_softness: kappa / b, width of the band sigmoid relative to the band.
      saturation_ratio: r of the saturation penalty, in |u|/L units.
      saturation_width: v of the saturation penalty, in |u|/L units.
      aggregate: 'mean' | 'soft_max' | 'cvar' over the batch of runs.
      temperature: of 'soft_max', in loss units (tau log mean exp(l / tau)).
      cvar_alpha: 'cvar' is the mean loss of the worst (1 - alpha) share of runs.
    """

    iae: float = _DEFAULT["iae"]
    ise: float = _DEFAULT["ise"]
    itae: float = _DEFAULT["itae"]
    outside: float = _DEFAULT["outside"]
    late: float = _DEFAULT["late"]
    effort: float = _DEFAULT["effort"]
    twist_effort: float = _DEFAULT["twist_effort"]
    saturation: float = _DEFAULT["saturation"]
    axis_weights: tuple = _DEFAULT["axis_weights"]
    late_fraction: float = _DEFAULT["late_fraction"]
    late_width: float = _DEFAULT["late_width"]
    band_softness: float = _DEFAULT["band_softness"]
    saturation_ratio: float = _DEFAULT["saturation_ratio"]
    saturation_width: float = _DEFAULT["saturation_width"]
    aggregate: str = _DEFAULT["aggregate"]
    temperature: float = _DEFAULT["temperature"]
    cvar_alpha: float = _DEFAULT["cvar_alpha"]

    def replace(self, **changes) -> "Objective":
        """This objective with some weights changed.

        Args:
          **changes: field name -> new value.

        Returns:
          A new :class:`Objective` (a new compiled rollout where it is used).
        """
        return dataclasses.replace(self, **changes)


def _sigmoid(x):
    return jax.nn.sigmoid(x)


def init_terms(dtype):
    z3 = jnp.zeros(3, dtype)
    z = jnp.zeros((), dtype)
    return {"iae": z3, "ise": z3, "itae": z3, "outside": z3, "late": z3, "effort": z, "twist_effort": z,
            "saturation": z}


def accumulate_terms(acc, *, t, error, sample, params: Params, bound, settings: Settings, objective: Objective):
    """Fold one sample into the objective carry (the integrals of the module docstring).

    ``error``: true error ``Float[Array, "3"]`` at t; ``sample``: the loop's per-sample dict
    (twist, wheel_speed_d, torque); ``bound``: T per axis ``Float[Array, "3"]``.
    """
    dt = settings.dt
    a = jnp.abs(error)
    band = settings.band
    outside = _sigmoid((a - band) / (objective.band_softness * band))
    after_target = _sigmoid((t - objective.late_fraction * bound) / objective.late_width)

    # Effort and saturation count only on healthy steps (a failing step may hold inf).
    healthy = sample["healthy"]
    torque = jnp.where(healthy, sample["torque"], jnp.zeros_like(sample["torque"]))
    twist = jnp.where(healthy, sample["twist"], jnp.zeros_like(sample["twist"]))
    near_limit, channels = jnp.zeros((), a.dtype), 0
    lim = params.limits
    for value, limit in ((sample["twist"], lim.twist), (sample["wheel_speed_d"], lim.wheel_speed),
                         (torque, lim.torque)):
        finite = jnp.isfinite(limit)
        safe_limit = jnp.where(finite, limit, jnp.ones_like(limit))
        ratio = jnp.where(healthy, jnp.abs(value), jnp.zeros_like(value)) / safe_limit
        soft = _sigmoid((ratio - objective.saturation_ratio) / objective.saturation_width)
        near_limit = near_limit + jnp.sum(jnp.where(finite, soft, jnp.zeros_like(soft)))
        channels += value.shape[-1]
    iae, ise, itae = error_integrals(acc["iae"], acc["ise"], acc["itae"], a, t, dt)
    return {
        "iae": iae,
        "ise": ise,
        "itae": itae,
        "outside": acc["outside"] + outside * dt,
        "late": acc["late"] + after_target * outside * dt,
        "effort": acc["effort"] + jnp.mean(torque**2) * dt / settings.t_final,
        "twist_effort": acc["twist_effort"] + jnp.sum(twist**2) * dt / settings.t_final,
        "saturation": acc["saturation"] + near_limit / channels * dt / settings.t_final,
    }


def default_segments(n_steps: int) -> int:
    """The divisor of ``n_steps`` closest to sqrt(n_steps): O(sqrt N) memory for gradients."""
    root = math.sqrt(n_steps)
    divisors = [d for d in range(1, n_steps + 1) if n_steps % d == 0]
    return min(divisors, key=lambda d: (abs(d - root), d))


def rollout_unjitted(params: Params, settings: Settings, objective: Objective, truncate: bool = False):
    """:func:`rollout` without its ``jax.jit`` (to trace inside your own ``jit``, ``vmap`` or ``grad``):
    the closed loop of :func:`fmomr_jax.simulate` with the objective's integrals in its carry."""

    def fold(acc, *, params, sample, bound):
        return accumulate_terms(acc, t=sample["t"], error=sample["error"], sample=sample, params=params,
                                bound=bound, settings=settings, objective=objective)

    result, terms, _, _ = run_loop(params, settings.replace(record=False), extra=(init_terms, fold),
                                   truncate=truncate)
    return result, terms


@functools.partial(jax.jit, static_argnames=("settings", "objective", "truncate"))
def rollout(params: Params, settings: Settings, objective: Objective = Objective(), truncate: bool = False):
    """One closed loop (the same step as :func:`fmomr_jax.simulate`) with the objective's
    integrals folded in the carry; jitted, differentiable in ``params``.

    Args:
      params: :class:`~fmomr_jax.Params`, unbatched.
      settings: :class:`~fmomr_jax.Settings`; ``checkpoint_segments > 0`` bounds gradient
        memory; ``record`` is ignored (no time series are kept).
      objective: the :class:`Objective` (static).
      truncate: cut the gradient through the loop state at each segment boundary (truncated
        backpropagation; the values are unchanged).

    Returns:
      ``(metrics, terms)``: the run's metrics (as :func:`fmomr_jax.simulate`'s) and the
      objective's terms of the module docstring (``Float[Array, "3"]`` per axis, scalars for
      effort, twist_effort and saturation).
    """
    return rollout_unjitted(params, settings, objective, truncate)


def run_loss(terms: dict, objective: Objective):
    """The weighted sum of one run's terms (works on batched terms: leading axes kept).

    Args:
      terms: the terms of :func:`rollout`.
      objective: the :class:`Objective` whose weights apply.

    Returns:
      The run loss, a scalar (or one per run for batched terms).
    """
    axis_weights = jnp.asarray(objective.axis_weights, terms["iae"].dtype)
    total = jnp.zeros(terms["effort"].shape, terms["effort"].dtype)
    for name in TERMS:
        weight = getattr(objective, name)
        if weight == 0.0:
            continue
        value = jnp.sum(terms[name] * axis_weights, axis=-1) if name in AXIS_TERMS else terms[name]
        total = total + weight * value
    return total


def aggregate(losses, objective: Objective):
    """One number from a batch of run losses ``Float[Array, "batch"]``.

    mean; soft_max = tau log mean exp(l / tau) (between the mean and the max, -> max as
    tau -> 0); cvar = mean of the worst ceil((1 - alpha) n) runs (a subgradient at ties).

    Args:
      losses: the run losses, ``Float[Array, "batch"]``.
      objective: its ``aggregate``, ``temperature`` and ``cvar_alpha`` apply.

    Returns:
      The loss, a scalar.
    """
    losses = jnp.ravel(losses)
    if objective.aggregate == "mean":
        return jnp.mean(losses)
    if objective.aggregate == "soft_max":
        tau = objective.temperature
        return tau * (jax.nn.logsumexp(losses / tau) - math.log(losses.shape[0]))
    if objective.aggregate == "cvar":
        worst = max(1, math.ceil((1.0 - objective.cvar_alpha) * losses.shape[0]))
        return jnp.mean(jax.lax.top_k(losses, worst)[0])
    raise ValueError(f"objective.aggregate = {objective.aggregate!r} is unknown: allowed one of {list(AGGREGATES)}")


def batch_loss(params: Params, settings: Settings, objective: Objective, axes=None, truncate: bool = False):
    """Aggregated loss over a batch: ``vmap`` of :func:`rollout` over the leaves in ``axes``,
    the batch split over the local devices (:func:`fmomr_jax.engine.devices.map_over_devices`).

    Args:
      params: :class:`~fmomr_jax.Params`, batched on the leaves ``axes`` marks.
      settings: :class:`~fmomr_jax.Settings`.
      objective: the :class:`Objective`.
      axes: an in_axes pytree (:func:`fmomr_jax.batch_axes`); None for one unbatched run.
      truncate: truncated backpropagation, as in :func:`rollout`.

    Returns:
      ``(loss, (metrics, terms))``, metrics and terms with a leading batch axis.
    """
    if axes is None:
        result, terms = rollout_unjitted(params, settings, objective, truncate)
        losses = run_loss(terms, objective)[None]
        result, terms = jax.tree_util.tree_map(lambda x: x[None], (result, terms))
    else:
        per_run = jax.vmap(lambda p: rollout_unjitted(p, settings, objective, truncate), in_axes=(axes,))
        result, terms = map_over_devices(per_run, params, axes, local_devices())
        losses = run_loss(terms, objective)
    return aggregate(losses, objective), (result, terms)


__all__ = ["AGGREGATES", "Objective", "TERMS", "aggregate", "batch_loss", "default_segments", "rollout",
           "run_loss"]
