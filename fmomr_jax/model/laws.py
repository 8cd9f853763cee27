"""The predefined-time laws of the literature, as predefined-time functions g (docs/model.md §3.2).

Each class gives g on the error magnitude r = |e| (g(0) = 0, increasing, g < 1); the law it
induces is e' = -(1/T) sign(e) / g'(|e|), whose settling time from e0 is T(e0) = T g(|e0|) < T,
and the loop samples it exactly (docs/model.md §4) from g and g^-1. A law is
*strongly predefined* (:attr:`PredefinedTimeFunction.strongly_predefined`) when
sup over e0 of T(e0) = T, that is g -> 1 as r -> inf; otherwise T is a bound that no start reaches.

Shipped here, each registered by name for ``components.predefined_time``:

| name | class | g(r) | strongly predefined |
|---|---|---|---|
| ``kappa_exp`` | :class:`KappaExponentialFunction` | (1 - a^(-r))^(1 - rho2) | yes |
| ``kappa_rational`` | :class:`KappaRationalFunction` | (r / (r + a))^(1 - rho2) | yes |
| ``exponential`` | :class:`ExponentialFunction` | 1 - exp(-r^p) | yes |
| ``fixed_time`` | :class:`FixedTimeFunction` | t(r) / B (Polyakov's bound B) | no: sup = T gamma / B |
| ``fixed_time_sup`` | :class:`FixedTimeSupFunction` | t(r) / gamma (its least upper bound) | yes |
| ``prescribed_time`` | :class:`PrescribedTimeFunction` | none: a gain of time, k/(T - t) | no (capped) |
| ``finite_time`` | :class:`FiniteTimeFunction` | (r / a)^(1 - alpha), unbounded | no bound |

with t(r) = integral_0^r ds / (alpha s^p + beta s^q), 0 < p < 1 < q, the settling time of
Polyakov's fixed-time law x' = -(alpha |x|^p + beta |x|^q) sign x from |x0| = r. Its closed form
(:func:`fixed_time_integral`): with u = (beta/alpha) s^(q-p), then v = u / (1 + u),

    t(r) = gamma I_V(m_p, m_q),   V = U / (1 + U),   U = (beta/alpha) r^(q-p),
    gamma = Gamma(m_p) Gamma(m_q) / (alpha (q - p)) (alpha/beta)^m_p,
    m_p = (1 - p)/(q - p),   m_q = (q - 1)/(q - p),

I the regularised incomplete beta function. The last two are the literature's baselines: the
prescribed-time law of Song et al. 2017 reads the loop's time (``context.t``) and is no
function g, and the finite-time law has no bound (``bounded`` is False).

The module lives beside
:mod:`fmomr_jax.model.predefined_time` (the family's machinery and the paper's h) so that
module stays the paper's; the classes here use only its public base class.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from .components import component, param
from .predefined_time import PredefinedTimeFunction, safe_positive, with_implicit_gradient


@jax.custom_jvp
def _one_minus_exp_neg(z):
    """1 - exp(-z) through expm1, with the derivative exp(-z) written out: JAX's own derivative of
    expm1 is expm1 + 1, which is 0 once exp(-z) < 1e-16 (and the gain 1/g' infinite)."""
    return -jnp.expm1(-z)


@_one_minus_exp_neg.defjvp
def _one_minus_exp_neg_jvp(primals, tangents):
    (z,), (dz,) = primals, tangents
    return _one_minus_exp_neg(z), jnp.exp(-z) * dz


def _kappa_power_inverse(y, rho2):
    """kappa = y^(1/(1 - rho2)), the kappa-class's first step back from g."""
    mask, y_safe = safe_positive(y)
    return mask, y_safe ** (1.0 / (1.0 - rho2))


@component
class KappaExponentialFunction(PredefinedTimeFunction):
    """The kappa-class of Jimenez-Rodriguez et al. with kappa(r) = 1 - a^(-r), a > 1:
    g(r) = (1 - a^(-r))^(1 - rho2), 0 <= rho2 < 1.

    Reference: E. Jimenez-Rodriguez, A. J. Munoz-Vazquez, J. D. Sanchez-Torres, M. Defoort,
    A. G. Loukianov, "A Lyapunov-like characterization of predefined-time stability",
    IEEE TAC 65(11), 2020, and "Consistent discretization of a class of predefined-time stable
    systems", IFAC 2020 (arXiv 2001.08318). Their law
    x' = -(1/(rho1 (1 - rho2))) kappa(|x|)^rho2 / kappa'(|x|) sign x is the law of this g with
    rho1 = T.

    T(x0) = T (1 - a^(-|x0|))^(1 - rho2) < T, and sup T(x0) = T (strongly predefined).
    g^-1(y) = -ln(1 - y^(1/(1 - rho2))) / ln a. At rho2 = 0 the gain phi(0+) = 1/ln a is
    finite, so the law is discontinuous at 0 (a sign term); rho2 > 0 makes it continuous.

    Attributes:
      a: the base a > 1 of kappa.
      rho2: the exponent rho2, 0 <= rho2 < 1.
    """

    strongly_predefined: ClassVar[bool] = True

    a: Any = param(2.0, low=1.0, doc="base a > 1 of kappa(r) = 1 - a^(-r) (Jimenez-Rodriguez et al. 2020)")
    rho2: Any = param(0.5, low=0.0, low_open=False, high=1.0, doc="rho2 of Jimenez-Rodriguez et al. 2020")

    def g(self, r):
        kappa = _one_minus_exp_neg(r * jnp.log(self.a))
        return kappa ** (1.0 - self.rho2)

    def g_inverse(self, y):
        mask, kappa = _kappa_power_inverse(y, self.rho2)
        value = -jnp.log1p(-kappa) / jnp.log(self.a)
        return jnp.where(mask, value, jnp.zeros_like(value))


@component
class KappaRationalFunction(PredefinedTimeFunction):
    """The kappa-class of Jimenez-Rodriguez et al. with kappa(r) = r / (r + a), a > 0:
    g(r) = (r / (r + a))^(1 - rho2), 0 <= rho2 < 1.

    Reference: Jimenez-Rodriguez et al., IEEE TAC 65(11), 2020, and IFAC 2020
    (arXiv 2001.08318), as :class:`KappaExponentialFunction`.

    T(x0) = T (|x0| / (|x0| + a))^(1 - rho2) < T, and sup T(x0) = T (strongly predefined).
    g^-1(y) = a k / (1 - k) with k = y^(1/(1 - rho2)). The gain phi grows like r^2 / a far out;
    at rho2 = 0, phi(0+) = a is finite (a discontinuous law).

    Attributes:
      a: the scale a > 0 of kappa, in the error's unit.
      rho2: the exponent rho2, 0 <= rho2 < 1.
    """

    strongly_predefined: ClassVar[bool] = True

    a: Any = param(1.0, low=0.0, doc="scale a > 0 of kappa(r) = r / (r + a) (Jimenez-Rodriguez et al. 2020)")
    rho2: Any = param(0.5, low=0.0, low_open=False, high=1.0, doc="rho2 of Jimenez-Rodriguez et al. 2020")

    def g(self, r):
        return (r / (r + self.a)) ** (1.0 - self.rho2)

    def g_inverse(self, y):
        mask, kappa = _kappa_power_inverse(y, self.rho2)
        value = self.a * kappa / (1.0 - kappa)
        return jnp.where(mask, value, jnp.zeros_like(value))


@component
class ExponentialFunction(PredefinedTimeFunction):
    """The exponential class of Sanchez-Torres et al.: g(r) = 1 - exp(-r^p), 0 < p <= 1.

    Reference: J. D. Sanchez-Torres, D. Gomez-Gutierrez, E. Lopez, A. G. Loukianov,
    "A class of predefined-time stable dynamical systems", IMA J. Math. Control Inf. 35, 2018.
    The law is x' = -(1/(p T)) exp(|x|^p) |x|^(1-p) sign x (their Tc is T).

    T(x0) = T (1 - exp(-|x0|^p)) < T, and sup T(x0) = T (strongly predefined).
    g^-1(y) = (-ln(1 - y))^(1/p). At p = 1 the gain phi(0+) = 1 is finite (a discontinuous
    law). The paper's h (10) is this class at p = 2m with r rescaled
    (examples/predefined_time/sanchez_torres.py writes the same class as a user's own).

    Attributes:
      p: the exponent p, 0 < p <= 1.
    """

    strongly_predefined: ClassVar[bool] = True

    p: Any = param(0.5, low=0.0, high=1.0, high_open=False, doc="exponent p of Sanchez-Torres et al. 2018")

    def g(self, r):
        mask, r_safe = safe_positive(r)
        value = _one_minus_exp_neg(r_safe**self.p)
        return jnp.where(mask, value, jnp.zeros_like(value))

    def g_inverse(self, y):
        mask, y_safe = safe_positive(y)
        value = (-jnp.log1p(-y_safe)) ** (1.0 / self.p)
        return jnp.where(mask, value, jnp.zeros_like(value))


# ---------------------------------------------------------------------------------------------
# Fixed time: Polyakov 2012 and its least upper bound (Aldana-Lopez et al. 2019)
# ---------------------------------------------------------------------------------------------

_SERIES_TERMS = 60
"""Terms of the series of :func:`_incomplete_beta_of_log_odds`: at V <= 1/2 the remainder after
60 is below 2 (1/2)^60 = 1.7e-18 of the sum."""


def _log_beta_of_complements(a, b):
    """ln B(a, b) for a + b = 1: ln(pi / sin(pi min(a, b))), by Euler's reflection formula
    Gamma(a) Gamma(1 - a) = pi / sin(pi a) (DLMF 5.5.3) and Gamma(1) = 1. One sine and one log
    where JAX's betaln costs three log-gammas (six times the whole series here, measured); the
    smaller argument keeps pi a away from pi, where the sine would lose digits."""
    return math.log(math.pi) - jnp.log(jnp.sin(math.pi * jnp.minimum(a, b)))


def _incomplete_beta_of_log_odds(x, a, b):
    """I_V(a, b) at V = 1/(1 + exp(-x)), for a + b = 1 (the fixed-time laws' m_p + m_q) and every
    finite x, finite and differentiable in x, a and b.

    On the smaller of V and 1 - V, s <= 1/2 (the complement I_V(a, b) = 1 - I_(1-V)(b, a) keeps
    the digits near 1), the hypergeometric series of DLMF 8.17.8 with a + b = 1,

        I_s(a, b) = s^a (1 - s)^b / (a B(a, b)) sum_n n! / (a + 1)_n s^n,

    whose terms fall at least as fast as s^n: :data:`_SERIES_TERMS` terms in Horner form, a
    loop of fixed length with no data-dependent exit (JAX's betainc is a continued fraction in a
    while loop of up to 600 steps that every lane of a batch waits on). The prefactor is
    taken in logs (``log_sigmoid``), so the value and its gradient stay finite where V or
    1 - V underflows (float32 below about 1e-38).
    """
    left = x <= 0
    xs = jnp.where(left, x, -x)  # the log-odds of s = min(V, 1 - V)
    aa, bb = jnp.where(left, a, b), jnp.where(left, b, a)
    s = jax.nn.sigmoid(xs)

    def horner(i, total):
        n = (_SERIES_TERMS - i).astype(s.dtype)
        return 1.0 + s * (n / (n + aa)) * total

    # A loop of 10 bodies of 6 terms: the fully unrolled 60 compile in twice the time and run
    # slower (benchmarks/law_cost.py).
    total = jax.lax.fori_loop(0, _SERIES_TERMS, horner, jnp.ones_like(s * aa), unroll=6)
    inner = jnp.exp(aa * jax.nn.log_sigmoid(xs) + bb * jax.nn.log_sigmoid(-xs) - jnp.log(aa) - _log_beta_of_complements(a, b)) * total
    return jnp.where(left, inner, 1.0 - inner)


def _fixed_time_exponents(p, q):
    return (1.0 - p) / (q - p), (q - 1.0) / (q - p)


def fixed_time_least_upper_bound(alpha, beta, p, q):
    """gamma = Gamma(m_p) Gamma(m_q) / (alpha (q - p)) (alpha/beta)^m_p, the supremum over x0 of
    the settling time of x' = -(alpha |x|^p + beta |x|^q) sign x (Aldana-Lopez et al. 2019,
    k = 1; Gamma(k) = 1), m_p = (1 - p)/(q - p), m_q = (q - 1)/(q - p).

    Reference: R. Aldana-Lopez, D. Gomez-Gutierrez, E. Jimenez-Rodriguez, J. D. Sanchez-Torres,
    M. Defoort, "Enhancing the settling time estimation of a class of fixed-time stable systems",
    Int. J. Robust Nonlinear Control 29(12), 2019 (arXiv 1809.07012).

    Args:
      alpha: alpha > 0.
      beta: beta > 0.
      p: the exponent near 0, 0 < p < 1.
      q: the exponent far out, q > 1.

    Returns:
      gamma, s: 4.8368 for alpha = beta = 1/2, p = 1/2, q = 2.
    """
    m_p, m_q = _fixed_time_exponents(p, q)
    # Gamma(m_p) Gamma(m_q) = B(m_p, m_q) Gamma(m_p + m_q) = B(m_p, m_q), as m_p + m_q = 1
    return jnp.exp(_log_beta_of_complements(m_p, m_q) + m_p * jnp.log(alpha / beta)) / (alpha * (q - p))


def fixed_time_classical_bound(alpha, beta, p, q):
    """B = 1/(alpha (1 - p)) + 1/(beta (q - 1)), Polyakov's bound on the settling time of
    x' = -(alpha |x|^p + beta |x|^q) sign x (k = 1), above its least upper bound
    (:func:`fixed_time_least_upper_bound`).

    Reference: A. Polyakov, "Nonlinear feedback design for fixed-time stabilization of linear
    control systems", IEEE TAC 57(8), 2012, Lemma 1.

    Args:
      alpha: alpha > 0.
      beta: beta > 0.
      p: the exponent near 0, 0 < p < 1.
      q: the exponent far out, q > 1.

    Returns:
      B, s: 6 for alpha = beta = 1/2, p = 1/2, q = 2.
    """
    return 1.0 / (alpha * (1.0 - p)) + 1.0 / (beta * (q - 1.0))


def _fixed_time_fraction(r, alpha, beta, p, q):
    """t(r) / gamma = I_V(m_p, m_q), V = U/(1 + U), U = (beta/alpha) r^(q-p); 0 at r = 0."""
    mask, r_safe = safe_positive(r)
    m_p, m_q = _fixed_time_exponents(p, q)
    log_odds = jnp.log(beta / alpha) + (q - p) * jnp.log(r_safe)  # ln U
    value = _incomplete_beta_of_log_odds(log_odds, m_p, m_q)
    return jnp.where(mask, value, jnp.zeros_like(value))


def fixed_time_integral(r, alpha, beta, p, q):
    """t(r) = integral_0^r ds / (alpha s^p + beta s^q), in closed form: gamma I_V(m_p, m_q)
    with V = U/(1 + U), U = (beta/alpha) r^(q-p) (module docstring). It is the settling time of
    x' = -(alpha |x|^p + beta |x|^q) sign x from |x0| = r, and rises to
    gamma = :func:`fixed_time_least_upper_bound` as r -> inf.

    Differentiable in r, alpha, beta, p and q (:func:`_incomplete_beta_of_log_odds`).

    Args:
      r: magnitudes r >= 0, any shape.
      alpha: alpha > 0.
      beta: beta > 0.
      p: the exponent near 0, 0 < p < 1.
      q: the exponent far out, q > 1.

    Returns:
      t(r), s, the shape of ``r``.
    """
    return fixed_time_least_upper_bound(alpha, beta, p, q) * _fixed_time_fraction(r, alpha, beta, p, q)


_NEWTON_STEPS = 6
"""Safeguarded Newton steps of :func:`fixed_time_inverse`: 4 reach 1e-14 for moderate exponents,
6 for q - p up to about 50 (tests/test_laws.py checks it against the bisection inverse)."""


def fixed_time_inverse(fraction, alpha, beta, p, q):
    """r with t(r) / gamma = fraction, fraction in (0, 1): the inverse of :class:`FixedTimeSupFunction`'s g.

    In the log-odds x = ln U of :func:`fixed_time_integral`, g = I_V(m_p, m_q) is solved by
    Newton's method on ln I - ln y (y <= 1/2) or on ln(1 - I) - ln(1 - y), nearly linear in x
    in each tail, from the tails' leading terms inverted, and kept inside the bracket
    r_lo <= r <= r_hi that the integrand's two terms give (t <= r^(1-p) / (alpha (1-p)) and
    gamma - t <= r^(1-q) / (beta (q-1))): a step that would leave it bisects instead.
    :data:`_NEWTON_STEPS` steps, each one evaluation of I, against the 64 of the bisection over the
    floats (:func:`~fmomr_jax.model.predefined_time.numeric_inverse`). The gradient is that
    of the implicit function
    (:func:`~fmomr_jax.model.predefined_time.with_implicit_gradient`, as the bisection's).

    Args:
      fraction: y = t(r) / gamma in (0, 1), any shape.
      alpha: alpha > 0.
      beta: beta > 0.
      p: the exponent near 0, 0 < p < 1.
      q: the exponent far out, q > 1.

    Returns:
      r, the shape of ``fraction``.
    """
    y = jnp.asarray(fraction)
    m_p, m_q = _fixed_time_exponents(p, q)
    y_c = jax.lax.stop_gradient(y)
    a, b = jax.lax.stop_gradient((m_p, m_q))
    alpha_c, beta_c, p_c, q_c = jax.lax.stop_gradient((alpha, beta, p, q))
    gamma = fixed_time_least_upper_bound(alpha_c, beta_c, p_c, q_c)
    shift = jnp.log(beta_c / alpha_c)  # x = shift + (q - p) ln r
    lo = shift + (q_c - p_c) * jnp.log(alpha_c * (1.0 - p_c) * gamma * y_c) / (1.0 - p_c)
    hi = shift - (q_c - p_c) * jnp.log(beta_c * (q_c - 1.0) * gamma * (1.0 - y_c)) / (q_c - 1.0)
    ln_beta = _log_beta_of_complements(a, b)
    low = y_c <= 0.5
    # The start: I ~ V^a / (a B) and 1 - I ~ (1 - V)^b / (b B) inverted, inside the bracket.
    ln_v = jnp.minimum((jnp.log(y_c) + jnp.log(a) + ln_beta) / a, -1e-12)
    ln_w = jnp.minimum((jnp.log1p(-y_c) + jnp.log(b) + ln_beta) / b, -1e-12)
    start = jnp.where(low, ln_v - jnp.log(-jnp.expm1(ln_v)), jnp.log(-jnp.expm1(ln_w)) - ln_w)
    target = jnp.where(low, jnp.log(y_c), jnp.log1p(-y_c))

    def newton(_, state):
        x, lo, hi = state
        # I near 0, its complement I_(1-V)(b, a) = 1 - I near 1: one evaluation either way.
        value = _incomplete_beta_of_log_odds(jnp.where(low, x, -x), jnp.where(low, a, b), jnp.where(low, b, a))
        h = jnp.log(value) - target  # increasing in x for I, decreasing for its complement
        beyond = jnp.where(low, h > 0, h < 0)
        lo, hi = jnp.where(beyond, lo, x), jnp.where(beyond, x, hi)
        density = jnp.exp(a * jax.nn.log_sigmoid(x) + b * jax.nn.log_sigmoid(-x) - ln_beta)  # dI/dx
        step = x - h * value / jnp.where(low, density, -density)
        # The bracket's ends carry rounding too (the start's end can be the root to 1e-10): a
        # step within 1e-12 of the bracket is kept, not traded for a bisection.
        slack = 1e-12 * (1.0 + jnp.abs(x))
        inside = (step >= lo - slack) & (step <= hi + slack)
        return jnp.where(inside, step, 0.5 * (lo + hi)), lo, hi

    x, _, _ = jax.lax.fori_loop(0, _NEWTON_STEPS, newton, (jnp.clip(start, lo, hi), lo, hi))
    # Where q - p is small, r for y near 0 or 1 lies beyond the floats: clipped, as the
    # bisection's result would be, and given no gradient there.
    r = jnp.clip(jnp.exp((x - shift) / (q_c - p_c)), 0.0, jnp.finfo(y.dtype).max)
    return with_implicit_gradient(lambda radius: _fixed_time_fraction(radius, alpha, beta, p, q), y, r)


_FIXED_TIME_FIELDS = dict(
    alpha=lambda: param(0.5, low=0.0, doc="alpha > 0, the gain of |e|^p (Polyakov 2012)"),
    beta=lambda: param(0.5, low=0.0, doc="beta > 0, the gain of |e|^q (Polyakov 2012)"),
    p=lambda: param(0.5, low=0.0, high=1.0, doc="exponent 0 < p < 1 of the term near 0 (Polyakov 2012)"),
    q=lambda: param(2.0, low=1.0, doc="exponent q > 1 of the term far out (Polyakov 2012)"),
)


@component
class FixedTimeSupFunction(PredefinedTimeFunction):
    """The strongly predefined-time law of Aldana-Lopez et al.: Polyakov's integral normalised by
    its least upper bound, g(r) = t(r) / gamma = I_V(m_p, m_q).

    The law is x' = -(gamma/T)(alpha |x|^p + beta |x|^q) sign x, gamma =
    Gamma(m_p) Gamma(m_q) / (alpha (q - p)) (alpha/beta)^m_p, m_p = (1 - p)/(q - p),
    m_q = (q - 1)/(q - p) (k = 1); g is the regularised incomplete beta function at
    V = U/(1 + U), U = (beta/alpha) r^(q-p).

    T(x0) = T I_V(m_p, m_q) < T, and sup T(x0) = T (strongly predefined). g^-1 is
    :func:`fixed_time_inverse` (safeguarded Newton).

    Reference: R. Aldana-Lopez, D. Gomez-Gutierrez, E. Jimenez-Rodriguez, J. D. Sanchez-Torres,
    M. Defoort, "Enhancing the settling time estimation of a class of fixed-time stable systems",
    Int. J. Robust Nonlinear Control 29(12), 2019 (arXiv 1809.07012).

    Attributes:
      alpha: alpha > 0.
      beta: beta > 0.
      p: the exponent near 0, 0 < p < 1.
      q: the exponent far out, q > 1.
    """

    strongly_predefined: ClassVar[bool] = True

    alpha: Any = _FIXED_TIME_FIELDS["alpha"]()
    beta: Any = _FIXED_TIME_FIELDS["beta"]()
    p: Any = _FIXED_TIME_FIELDS["p"]()
    q: Any = _FIXED_TIME_FIELDS["q"]()

    def g(self, r):
        return _fixed_time_fraction(r, self.alpha, self.beta, self.p, self.q)

    def g_inverse(self, y):
        mask, y_safe = safe_positive(y)
        value = fixed_time_inverse(y_safe, self.alpha, self.beta, self.p, self.q)
        return jnp.where(mask, value, jnp.zeros_like(value))


@component
class FixedTimeFunction(FixedTimeSupFunction):
    """Polyakov's fixed-time law normalised by his bound: g(r) = t(r) / B.

    x' = -(alpha |x|^p + beta |x|^q) sign x, 0 < p < 1 < q (k = 1 of the paper's
    (alpha |x|^p + beta |x|^q)^k) settles from x0 at t(|x0|) = integral_0^|x0| ds/(alpha s^p +
    beta s^q) (:func:`fixed_time_integral`), below B = 1/(alpha (1 - p)) + 1/(beta (q - 1))
    (:func:`fixed_time_classical_bound`). With g = t / B the loop's law is
    e' = -(B/T)(alpha |e|^p + beta |e|^q) sign e: Polyakov's law at T = B, time-scaled otherwise.

    T(x0) = T t(|x0|) / B, and sup T(x0) = T gamma / B < T (gamma:
    :func:`fixed_time_least_upper_bound`): not strongly predefined, the bound is conservative
    (gamma / B = 0.806 at alpha = beta = 1/2, p = 1/2, q = 2). g^-1 is :func:`fixed_time_inverse`
    of g B / gamma.

    Reference: A. Polyakov, "Nonlinear feedback design for fixed-time stabilization of linear
    control systems", IEEE TAC 57(8), 2012.

    Attributes: those of :class:`FixedTimeSupFunction` (alpha, beta > 0; 0 < p < 1 < q).
    """

    strongly_predefined: ClassVar[bool] = False

    # The fields are :class:`FixedTimeSupFunction`'s; g is its g scaled by gamma / B.
    def _scale(self):
        """gamma / B: Polyakov's g is Aldana-Lopez et al.'s times it."""
        return (fixed_time_least_upper_bound(self.alpha, self.beta, self.p, self.q)
                / fixed_time_classical_bound(self.alpha, self.beta, self.p, self.q))

    def g(self, r):
        return self._scale() * super().g(r)

    def g_inverse(self, y):
        return super().g_inverse(y / self._scale())


# ---------------------------------------------------------------------------------------------
# Two laws that are not predefined-time functions: a law of time and a finite-time baseline
# ---------------------------------------------------------------------------------------------


@component
class FiniteTimeFunction(PredefinedTimeFunction):
    """The finite-time baseline u = -k sig^alpha(e) = -k |e|^alpha sign e, 0 <= alpha < 1, as a g:
    g(r) = (r / a)^(1 - alpha), with k = a^(1 - alpha) / ((1 - alpha) T).

    Its settling time from e0 is T(e0) = |e0|^(1 - alpha) / (k (1 - alpha)) = T (|e0| / a)^(1 - alpha):
    T is the time from |e0| = a, smaller errors settle sooner and larger ones later, without
    bound (g is not below 1: the law makes no predefined promise, which is what a comparison
    with it shows; :attr:`bounded` is False). The loop samples it exactly as any g,
    e_{k+1} = sign(e_k) g^-1(max(g(|e_k|) - Ts/T, 0)) with g^-1(y) = a y^(1/(1 - alpha)).
    Sampled by explicit Euler (``settings.discretization = "explicit"``), e_{k+1} =
    e_k - h k sig^alpha(e_k) does not settle: it ends in the period-2 orbit +-(k h / 2)^(1/(1 - alpha)),
    whose multiplier (1 - 2 alpha)^2 < 1 makes it attracting for 0 < alpha < 1.

    Reference: S. P. Bhat, D. S. Bernstein, "Finite-time stability of continuous autonomous
    systems", SIAM J. Control Optim. 38(3), 2000 (the settling-time function of sig^alpha).

    Attributes:
      alpha: the exponent, 0 <= alpha < 1 (0: the sign law).
      a: the error, in the error's unit, from which the law settles at exactly T.
    """

    strongly_predefined: ClassVar[bool] = False
    bounded: ClassVar[bool] = False

    alpha: Any = param(0.5, low=0.0, low_open=False, high=1.0, doc="exponent alpha of sig^alpha (finite time)")
    a: Any = param(1.0, low=0.0, doc="the error from which the law settles at T (its gain k = a^(1-alpha)/((1-alpha) T))")

    def g(self, r):
        mask, r_safe = safe_positive(r / self.a)
        value = r_safe ** (1.0 - self.alpha)
        return jnp.where(mask, value, jnp.zeros_like(value))

    def g_inverse(self, y):
        mask, y_safe = safe_positive(y)
        value = self.a * y_safe ** (1.0 / (1.0 - self.alpha))
        return jnp.where(mask, value, jnp.zeros_like(value))

    def phi(self, e):
        """sign(e) / g'(|e|) = a^(1 - alpha) |e|^alpha sign(e) / (1 - alpha), in closed form.

        Args:
          e: errors, any shape.

        Returns:
          phi(e), the shape of ``e`` (0 at e = 0).
        """
        mask, r_safe = safe_positive(jnp.abs(e))
        value = self.a ** (1.0 - self.alpha) * r_safe**self.alpha / (1.0 - self.alpha)
        return jnp.where(mask, jnp.sign(e) * value, jnp.zeros_like(value))

    def gain(self, T):
        """The law's k = a^(1 - alpha) / ((1 - alpha) T) at the loop's T.

        Args:
          T: the loop's time, s.

        Returns:
          k, in the error's unit^(1 - alpha) per s.
        """
        return self.a ** (1.0 - self.alpha) / ((1.0 - self.alpha) * T)


@component
class PrescribedTimeFunction(PredefinedTimeFunction):
    """The prescribed-time law of Song, Wang, Holloway and Krstic: a time-varying gain that grows
    without bound as t -> T, u = -(k / (T - t)) e for t < T, capped as implementations cap it.

    Uncapped, e(t) = e0 ((T - t) / T)^k reaches zero at exactly t = T from every e0 (and the
    command k e0 (T - t)^(k-1) / T^k stays bounded for k >= 1). The gain
    (k/T) mu(t), mu = T / (T - t), is capped at mu <= ``mu_max``: from t_c = T (1 - 1/mu_max)
    on, and after T, the law is the linear e' = -(k mu_max / T) e, so the error is
    e0 mu_max^-k at t_c and decays exponentially after (never exactly zero). The time counts
    from the run's start (t = 0), so the law acts once: an error that appears after T (a
    disturbance, the wheels' error driven by the outer loop) meets the capped linear gain.

    Sampled exactly (``discretization = "exact"``), one sample multiplies e by
    exp(-(G(t_{k+1}) - G(t_k))), G(t) the integral of the capped gain from 0 (closed form,
    :meth:`gain_integral`); explicit Euler holds the gain of t_k over the sample. It is not a
    function g of the error (:meth:`g` raises): it reads ``context.t``, which
    :class:`~fmomr_jax.model.controllers.LoopContext` carries.

    Band entry from e0 (:meth:`band_entry_time`, the ``predicted`` metric): T (1 - (b/|e0|)^(1/k))
    while that is before t_c, else t_c + (T / (k mu_max)) ln(|e0| mu_max^-k / b); within T
    whenever |e0| < b (e mu_max)^k, so the capped law is not bounded for every e0
    (:attr:`bounded` is False) though it is in practice.

    Reference: Y. Song, Y. Wang, J. Holloway, M. Krstic, "Time-varying feedback for regulation
    of normal-form nonlinear systems in prescribed finite time", Automatica 83, 2017.

    Attributes:
      k: the exponent k > 0 of the decay ((T - t)/T)^k.
      mu_max: the cap of mu = T / (T - t), >= 1.
    """

    strongly_predefined: ClassVar[bool] = False
    bounded: ClassVar[bool] = False
    time_varying: ClassVar[bool] = True

    k: Any = param(2.0, low=0.0, doc="exponent k of the decay ((T - t)/T)^k (Song et al. 2017)")
    mu_max: Any = param(100.0, low=1.0, low_open=False, doc="cap of the gain's mu = T/(T - t)")

    def g(self, r):
        raise TypeError("PrescribedTimeFunction is a law of time, not a function g of the error: its rate "
                        "reads context.t (rate(e, T, context)); band_entry_time gives its settling")

    def g_inverse(self, y):
        raise TypeError("PrescribedTimeFunction has no g and no inverse (a law of time)")

    def gain(self, t, T):
        """The capped gain (k/T) min(T/(T - t), mu_max) at t (mu_max from T on).

        Args:
          t: the time, s.
          T: the prescribed time, s.

        Returns:
          The gain, 1/s.
        """
        remaining = T - t
        capped = remaining <= T / self.mu_max
        safe = jnp.where(capped, jnp.ones_like(remaining), remaining)
        return jnp.where(capped, self.k * self.mu_max / T, self.k / safe)

    def gain_integral(self, t, T):
        """G(t), the integral of :meth:`gain` from 0 to t: k ln(T/(T - t)) up to
        t_c = T (1 - 1/mu_max), then k ln(mu_max) + (k mu_max / T)(t - t_c).

        Args:
          t: the time, s (>= 0).
          T: the prescribed time, s.

        Returns:
          G(t), dimensionless.
        """
        t_c = T * (1.0 - 1.0 / self.mu_max)
        early = t < t_c
        safe = jnp.where(early, t, jnp.zeros_like(t))
        log_part = -self.k * jnp.log1p(-safe / T)
        return jnp.where(early, log_part, self.k * jnp.log(self.mu_max) + (self.k * self.mu_max / T) * (t - t_c))

    def rate(self, e, T, context):
        if context.t is None:
            raise ValueError("PrescribedTimeFunction needs the loop's time: context.t is None (call it "
                             "from the loop's step, whose LoopContext carries t)")
        t = jnp.asarray(context.t, jnp.result_type(e))
        if context.discretization == "exact":
            decay = self.gain_integral(t + context.dt, T) - self.gain_integral(t, T)
            return e * (-jnp.expm1(-decay)) / context.dt
        return self.gain(t, T) * e

    def exact_rate(self, e, T, dt):
        raise TypeError("PrescribedTimeFunction's rate depends on t: call rate(e, T, context)")

    def explicit_rate(self, e, T, dt=None):
        raise TypeError("PrescribedTimeFunction's rate depends on t: call rate(e, T, context)")

    def settling_time(self, e0, T):
        """The uncapped law's time to zero: T from every e0 != 0 (0 at e0 = 0). The capped law
        is within |e0| mu_max^-k of zero at T (1 - 1/mu_max) (:meth:`band_entry_time`).

        Args:
          e0: initial errors, any shape.
          T: the prescribed time, s.

        Returns:
          The time, s, the shape of ``e0``.
        """
        return jnp.where(e0 != 0, T * jnp.ones_like(e0), jnp.zeros_like(e0))

    def band_entry_time(self, e0, band, T):
        """The capped law's time to enter |e| <= band from e0 (the class docstring's formula).

        Args:
          e0: initial errors, any shape.
          band: the band b > 0, in the error's unit.
          T: the prescribed time, s.

        Returns:
          t_b, s, the shape of ``e0`` (0 inside the band).
        """
        r0 = jnp.abs(e0)
        band = jnp.asarray(band, jnp.result_type(e0))
        outside = r0 > band
        r_safe = jnp.where(outside, r0, 2.0 * band)
        ratio = band / r_safe  # < 1
        early = T * (1.0 - ratio ** (1.0 / self.k))
        t_c = T * (1.0 - 1.0 / self.mu_max)
        late = t_c + (T / (self.k * self.mu_max)) * (jnp.log(r_safe / band) - self.k * jnp.log(self.mu_max))
        return jnp.where(outside, jnp.where(early <= t_c, early, late), jnp.zeros_like(r0))


LAWS: dict[str, type] = {
    "kappa_exp": KappaExponentialFunction,
    "kappa_rational": KappaRationalFunction,
    "exponential": ExponentialFunction,
    "fixed_time": FixedTimeFunction,
    "fixed_time_sup": FixedTimeSupFunction,
    "prescribed_time": PrescribedTimeFunction,
    "finite_time": FiniteTimeFunction,
}
"""The laws of this module by their registered name."""


def _register():
    from ..registry import register

    for name, cls in LAWS.items():
        register("predefined_time", name, cls)


_register()
