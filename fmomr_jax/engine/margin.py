"""The robustness margin of the predefined settling bound, folded in the scan carry.

The bound is the signal-temporal-logic property "from T_i on, |e_i| stays within the band b",
for each axis i in (x, y, theta), on the true body-frame error e_i(t_k) at the sample times
t_k = k Ts. Its quantitative semantics (Donze and Maler 2010; the robustness of G_[T_i, t_f]):

    rho_i = min over the samples k in K_i of (b - |e_i(t_k)|)
    rho   = min over i of rho_i / b        (normalised: 0 is the boundary, 1 a zero error)

The bound holds on the sampled run exactly when rho >= 0. K_i are the samples that the hard
metric (:mod:`fmomr_jax.engine.metrics`) looks at, so the two verdicts agree sample for sample: the
metric's settling time is (k + 1) Ts for the last sample k outside the band, and it is within
the bound when (k + 1) Ts <= T_i. Hence K_i = {k : (k + 1) Ts > T_i} (computed with the same
floating-point product), plus the last sample k = N - 1 always (a run still outside the band
at the end has no settling time: the metric says "not within", and so does rho < 0).

**A failed run** (diverged or non-finite, :class:`~fmomr_jax.engine.metrics.Status`) gets
:func:`failed_margin`, -(2 D + pi) / b with D = ``settings.divergence_position``: below any
healthy run's margin, since a healthy run's position errors stay below sqrt(2) D (the loop
checks the world-frame error against D at every step) and its heading error is wrapped to pi.
Its time margins are -inf. A failed lane is frozen by the loop and never spreads NaN.

**The smooth margin** replaces the min by a soft min with temperature tau (normalised units):

    rho_smooth = -tau log sum_{i, k in K_i} exp(-(1 - |e_i(t_k)| / b) / tau)

over the same samples, streamed in the carry as a running log-sum-exp. It lies below rho by at
most tau log(3 N) and tends to rho as tau -> 0; it is for gradients only (every verdict uses
rho). The time gate K_i is hard, so its gradient does not follow T_i itself.

**The time margin** of axis i is T_i - settling time_i (seconds; -inf when it never settled).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from .metrics import STATUS_OK

DEFAULT_TEMPERATURE = 0.02
"""tau of the smooth margin, in normalised units (a fiftieth of the band)."""


def failed_margin(settings) -> float:
    """The margin of a diverged or non-finite run: -(2 D + pi) / b (module docstring)."""
    return -(2.0 * settings.divergence_position + math.pi) / settings.band


def init(dtype):
    """The carry of :func:`fold` at k = 0."""
    return {
        "k": jnp.zeros((), jnp.int32),
        "exact": jnp.full(3, jnp.inf, dtype),  # running min of b - |e_i| over K_i
        "soft_max": jnp.full((), -jnp.inf, dtype),  # running max of -(normalised margin) / tau
        "soft_sum": jnp.zeros((), dtype),  # sum of exp(x - soft_max) over the samples seen
    }


def fold(acc, *, error, alive, bound, settings, temperature: float = DEFAULT_TEMPERATURE):
    """Fold sample k (true error ``Float[Array, "3"]``, ``alive``: the run was healthy at t_k)
    into the carry; ``bound``: T per axis ``Float[Array, "3"]``."""
    k = acc["k"]
    dtype = acc["exact"].dtype
    band = settings.band
    # The metric's own test, (k + 1) Ts > T_i, in the same arithmetic (metrics.finalize).
    late = ((k + 1).astype(dtype) * settings.dt > bound) | (k == settings.n_steps - 1)
    use = late & alive
    margin = band - jnp.abs(error)
    exact = jnp.where(use, jnp.minimum(acc["exact"], margin), acc["exact"])
    # Streaming log-sum-exp of x = -(margin / b) / tau over the samples in use.
    x = jnp.where(use, -(margin / band) / temperature, -jnp.inf)
    new_max = jnp.maximum(acc["soft_max"], jnp.max(x))
    safe_max = jnp.where(jnp.isfinite(new_max), new_max, jnp.zeros_like(new_max))
    rescale = jnp.where(jnp.isfinite(acc["soft_max"]), jnp.exp(acc["soft_max"] - safe_max), jnp.zeros_like(safe_max))
    soft_sum = acc["soft_sum"] * rescale + jnp.sum(jnp.where(use, jnp.exp(x - safe_max), jnp.zeros_like(x)))
    return {"k": k + 1, "exact": exact, "soft_max": new_max, "soft_sum": soft_sum}


def finalize(acc, metrics: dict, settings, temperature: float = DEFAULT_TEMPERATURE) -> dict:
    """Per-run margins from the carry and the run's metrics (``metrics.finalize``'s dict).

    Returns ``margin`` (rho, normalised), ``margin_axes`` (rho_i / b, ``Float[Array, "3"]``),
    ``smooth_margin`` and ``time_margin`` (T_i - settling time_i, s, ``Float[Array, "3"]``).
    """
    band = settings.band
    dtype = acc["exact"].dtype
    failed = metrics["status"] != STATUS_OK
    low = jnp.asarray(failed_margin(settings), dtype)
    axes = jnp.where(failed, low, acc["exact"] / band)
    # The samples in use include the last one, so the sum is never empty for a healthy run.
    soft = -temperature * (acc["soft_max"] + jnp.log(jnp.maximum(acc["soft_sum"], jnp.finfo(dtype).tiny)))
    settling = metrics["settling_time"]
    time_margin = jnp.where(jnp.isnan(settling) | failed, -jnp.inf, metrics["bound"] - settling)
    return {
        "margin": jnp.min(axes),
        "margin_axes": axes,
        "smooth_margin": jnp.where(failed, low, soft),
        "time_margin": time_margin,
    }


def extra(settings, temperature: float = DEFAULT_TEMPERATURE):
    """The ``(init, fold)`` pair for :func:`fmomr_jax.engine.closed_loop.run_loop`'s ``extra`` hook."""

    def fold_sample(acc, *, params, sample, bound):
        del params
        return fold(acc, error=sample["error"], alive=sample["alive"], bound=bound, settings=settings,
                    temperature=temperature)

    return init, fold_sample


def simulate_with_margin(params, settings, temperature: float = DEFAULT_TEMPERATURE):
    """:func:`~fmomr_jax.engine.closed_loop.simulate_unjitted` with the run's margins among its
    metrics (``margin``, ``margin_axes``, ``smooth_margin``, ``time_margin``: :func:`finalize`), for
    a batch program that a sweep and a falsifier search share (not jitted).

    Args:
      params: :class:`~fmomr_jax.Params`, unbatched.
      settings: :class:`~fmomr_jax.Settings`.
      temperature: tau of the smooth margin, in normalised units.

    Returns:
      :class:`~fmomr_jax.SimulationResult`.
    """
    from .closed_loop import SimulationResult, run_loop

    metrics, acc, series, state = run_loop(params, settings, extra=extra(settings, temperature))
    return SimulationResult(metrics={**metrics, **finalize(acc, metrics, settings, temperature)}, series=series,
                            final_state=state)


def run_margin(params, settings, temperature: float = DEFAULT_TEMPERATURE):
    """One closed loop with its robustness margins (the module's docstring; not jitted: trace it
    inside your own ``jit``, ``vmap`` or ``grad``).

    Args:
      params: :class:`~fmomr_jax.Params`, unbatched.
      settings: :class:`~fmomr_jax.Settings` (no time series are kept).
      temperature: tau of the smooth margin, in normalised units.

    Returns:
      ``(metrics, margins)``: the run's metrics (as :func:`fmomr_jax.simulate`'s) and
      ``margins``: ``margin`` (rho, normalised: >= 0 exactly when the bound held),
      ``margin_axes`` (rho_i / b, ``Float[Array, "3"]``), ``smooth_margin`` (the soft min) and
      ``time_margin`` (T_i - settling time_i, s, ``Float[Array, "3"]``).
    """
    from .closed_loop import run_loop

    metrics, acc, _, _ = run_loop(params, settings.replace(record=False), extra=extra(settings, temperature))
    return metrics, finalize(acc, metrics, settings, temperature)


__all__ = ["DEFAULT_TEMPERATURE", "extra", "failed_margin", "finalize", "fold", "init", "run_margin",
           "simulate_with_margin"]
