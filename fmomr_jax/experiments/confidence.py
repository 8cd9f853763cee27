"""Confidence bounds on a verdict: what "the bound held in N of N runs" says about the runs not drawn.

A sweep's runs are independent draws from its distribution (``[sweep.vary]``: uniform, normal,
log-uniform, disk and choice draws, each run from its own counter-based key), so the number of
violations among n runs is binomial with the unknown violation probability p. The exact
(Clopper-Pearson) bounds invert the binomial tail (C. J. Clopper, E. S. Pearson, "The use of
confidence or fiducial limits illustrated in the case of the binomial", Biometrika 26(4), 1934):

- the one-sided upper bound p_u at confidence C after k violations in n runs is the p at which
  P(X <= k) = 1 - C, that is the C-quantile of Beta(k + 1, n - k) (1 when k = n);
- the two-sided interval at C is [Beta((1-C)/2; k, n - k + 1), Beta((1+C)/2; k + 1, n - k)].

With no violation p_u = 1 - (1 - C)^(1/n), about ln(1/(1 - C)) / n: the "rule of three", 3/n at
95 %. The bounds say nothing about a distribution other than the one drawn from; a ``grid``
(deterministic cells), a Sobol or Latin-hypercube design and a falsifier's points are not
independent draws, and :func:`sampling_design` says where a sweep's runs are not.

The quantiles come from ``scipy.special.betaincinv`` (SciPy is a dependency of JAX).
"""

from __future__ import annotations

import math

DEFAULT_CONFIDENCE = 0.95
METHOD = "Clopper-Pearson"
ASSUMPTION = "i.i.d. starts from the sweep's distribution"


def _check(violations: int, runs: int, confidence: float) -> None:
    if not (isinstance(runs, int) and runs >= 1):
        raise ValueError(f"runs = {runs!r}: allowed an integer >= 1")
    if not (isinstance(violations, int) and 0 <= violations <= runs):
        raise ValueError(f"violations = {violations!r}: allowed an integer in [0, runs = {runs}]")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence = {confidence!r}: allowed 0 < confidence < 1")


def violation_upper_bound(violations: int, runs: int, confidence: float = DEFAULT_CONFIDENCE) -> float:
    """The exact one-sided upper bound on the violation probability at ``confidence``.

    Args:
      violations: the runs where the bound did not hold, k.
      runs: the runs drawn, n >= 1.
      confidence: C, 0 < C < 1 (0.95 by default).

    Returns:
      p_u with P(Binomial(n, p_u) <= k) = 1 - C: the C-quantile of Beta(k + 1, n - k); 1 when k = n.
    """
    from scipy.special import betaincinv

    _check(violations, runs, confidence)
    if violations == runs:
        return 1.0
    if violations == 0:  # in closed form: 1 - (1 - C)^(1/n), exact where betaincinv rounds
        return -math.expm1(math.log1p(-confidence) / runs)
    return float(betaincinv(violations + 1, runs - violations, confidence))


def violation_interval(violations: int, runs: int, confidence: float = DEFAULT_CONFIDENCE) -> tuple[float, float]:
    """The exact two-sided interval of the violation probability at ``confidence``.

    Args:
      violations: the runs where the bound did not hold, k.
      runs: the runs drawn, n >= 1.
      confidence: C, 0 < C < 1.

    Returns:
      (lower, upper): the (1-C)/2-quantile of Beta(k, n - k + 1) (0 when k = 0) and the
      (1+C)/2-quantile of Beta(k + 1, n - k) (1 when k = n).
    """
    from scipy.special import betaincinv

    _check(violations, runs, confidence)
    tail = (1.0 - confidence) / 2.0
    lower = 0.0 if violations == 0 else float(betaincinv(violations, runs - violations + 1, tail))
    upper = 1.0 if violations == runs else float(betaincinv(violations + 1, runs - violations, 1.0 - tail))
    return lower, upper


def violation_lower_bound(violations: int, runs: int, confidence: float = DEFAULT_CONFIDENCE) -> float:
    """The exact one-sided lower bound on the violation probability at ``confidence``.

    Args:
      violations: the runs where the bound did not hold, k.
      runs: the runs drawn, n >= 1.
      confidence: C, 0 < C < 1.

    Returns:
      p_l with P(Binomial(n, p_l) >= k) = 1 - C: the (1-C)-quantile of Beta(k, n - k + 1); 0 when k = 0.
    """
    from scipy.special import betaincinv

    _check(violations, runs, confidence)
    return 0.0 if violations == 0 else float(betaincinv(violations, runs - violations + 1, 1.0 - confidence))


def runs_for(epsilon: float, confidence: float = DEFAULT_CONFIDENCE) -> int:
    """The fixed sample size that certifies p < epsilon at ``confidence`` if no run violates:
    the least n with (1 - epsilon)^n <= 1 - C, about ln(1/(1 - C)) / epsilon.

    Args:
      epsilon: the violation probability to certify below, 0 < epsilon < 1.
      confidence: C, 0 < C < 1.

    Returns:
      n, the runs.
    """
    if not (0.0 < epsilon < 1.0):
        raise ValueError(f"epsilon = {epsilon!r}: allowed 0 < epsilon < 1")
    _check(0, 1, confidence)
    return math.ceil(math.log1p(-confidence) / math.log1p(-epsilon) - 1e-12)


def statement(violations: int, runs: int, confidence: float = DEFAULT_CONFIDENCE) -> str:
    """The bound in words, as the sweep's last line gives it: ``violation probability below
    3.0e-4 at 95 % confidence (Clopper-Pearson, i.i.d. starts from the sweep's distribution)``;
    with violations, the two-sided interval of the share of runs within the bound follows.

    Args:
      violations: the runs where the bound did not hold, k.
      runs: the runs drawn, n >= 1.
      confidence: C, 0 < C < 1.

    Returns:
      The sentence (no trailing period).
    """
    upper = violation_upper_bound(violations, runs, confidence)
    line = f"violation probability below {format_probability(upper)} at {_pct(confidence)} confidence ({METHOD}, {ASSUMPTION})"
    if violations:
        low, high = violation_interval(violations, runs, confidence)
        line += f"; share within the bound in [{_share(1 - high)}, {_share(1 - low)}] at {_pct(confidence)} (two-sided)"
    return line


def format_probability(x: float) -> str:
    """A probability as the verdicts print it: ``3.0e-4`` below 0.01, else two digits (``0.92``).

    Args:
      x: the probability.

    Returns:
      The text.
    """
    if x >= 0.01:
        return f"{x:.2g}"
    mantissa, exponent = f"{x:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _share(x: float) -> str:
    return f"{100 * x:.2f} %"


def _pct(c: float) -> str:
    return f"{100 * c:g} %"


def sampling_design(distributions, noise_enabled: bool) -> dict:
    """Whether a sweep's runs are independent draws from one distribution, and where not, why.

    Args:
      distributions: the sweep's :class:`~fmomr_jax.experiments.distributions.Distribution`
        objects (``[sweep.vary]``).
      noise_enabled: whether the runs draw measurement noise (each run its own seed).

    Returns:
      ``{"iid": bool, "reason": str, "per_cell": [paths]}``: iid when every varied field is
      drawn at random (uniform, normal, log-uniform, disk, choice: each run from its own key) and
      something is drawn. A ``grid`` is visited cell by cell, not drawn: the runs of one cell are
      still i.i.d. over the other fields' draws, so the bound holds per cell (``per_cell``
      names the grid fields). With nothing drawn (no random field, noise off) every run is the
      same closed loop and no bound applies.
    """
    grids = [d.path for d in distributions if d.kind == "grid"]
    drawn = any(d.kind != "grid" for d in distributions) or bool(noise_enabled)
    if not drawn:
        what = "every run is the same closed loop" if not grids else "the runs of a grid cell are the same loop"
        return {"iid": False, "reason": f"nothing is drawn at random ({what})", "per_cell": []}
    if grids:
        return {"iid": False, "reason": f"{', '.join(grids)} {'is a grid' if len(grids) == 1 else 'are grids'}, "
                                        f"not random draws", "per_cell": grids}
    return {"iid": True, "reason": "", "per_cell": []}


__all__ = ["ASSUMPTION", "DEFAULT_CONFIDENCE", "METHOD", "format_probability", "runs_for", "sampling_design", "statement",
           "violation_interval", "violation_lower_bound", "violation_upper_bound"]
