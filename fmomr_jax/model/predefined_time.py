"""The predefined-time function and its two discretizations, (6), (10), (29)-(31).

With 0 < m < 1/2 and sigma > 0, on the error magnitude a = |e|:

    h(a)   = 1 - exp(-a^(2m) / (2 sigma^2))                         (10), g applied to a^m
    phi(e) = sign(e) / h'(a) = sign(e) (sigma^2 / m) a^(1-2m) exp(a^(2m) / (2 sigma^2))

The nominal law e' = -phi(e)/T makes h(|e(t)|) fall at exactly rate 1/T, so e reaches 0
at t* = T h(|e0|) < T for every e0 (the predefined bound), and enters the band |e| <= b at
t_b(e0) = T (h(|e0|) - h(b)).

Sampling (docs/model.md §4). The literal gain grows like exp(a^(2m)/(2 sigma^2)) (about
e^12.5 at |e| = 1 for m = sigma = 0.2) and blows up under forward Euler. The default
``exact`` discretization replaces phi(e)/T by the rate that carries the nominal error along
its exact continuous solution over one sample Ts:

    u    = sign(e) h^-1( max(h(|e|) - Ts/T, 0) ),   rate = (e - u) / Ts,
    h^-1(y) = (-2 sigma^2 ln(1 - y))^(1/(2m)),

with ln(1 - h(|e|) + Ts/T) = logaddexp(-|e|^(2m)/(2 sigma^2), ln(Ts/T)) so nothing overflows.
Reference: Jimenez-Rodriguez et al., "Consistent Discretization of a Class of
Predefined-Time Stable Systems", IFAC 2020 (arXiv 2001.08318).

All functions here are elementwise and safe to differentiate at e = 0 (the double-``where``
pattern keeps NaN out of the unselected branch's gradient).

**The family.** h is one predefined-time function g (g(0) = 0, increasing, g < 1); the second
half of this module works for any: :func:`exact_step` (the exact sample of the nominal system),
:func:`exact_rate_from`, :func:`phi_from` (the literal gain by autodiff), :func:`numeric_inverse`
(for a g given without its inverse), and the classes :class:`PaperFunction` (h, with the fast
rate above, on one loop), :class:`PaperPredefinedTime` (h in the four loops, with m and sigma
per loop: the loops' default) and :class:`ArctanFunction` ((2/pi) arctan r)^(1 - rho2)),
registered by name in :data:`PREDEFINED_TIME_FUNCTIONS`.
"""

from __future__ import annotations

import functools
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from ..engine.fastmath import fast_log
from .components import Component, component, param


def safe_positive(a):
    """(mask, a with the non-positive entries replaced by 1), so that a power or log of ``a`` under
    ``jnp.where(mask, ...)`` has NaN-free gradients.

    Args:
      a: values, any shape.

    Returns:
      (a > 0, a with its non-positive entries set to 1), each the shape of ``a``.
    """
    mask = a > 0
    return mask, jnp.where(mask, a, jnp.ones_like(a))


def h(a, m, sigma):
    """h(a) = 1 - exp(-a^(2m) / (2 sigma^2)) of (10) on a = |e| >= 0; h(0) = 0, h(inf) = 1.

    Args:
      a: error magnitudes |e| >= 0, any shape (m or rad: the loop's unit).
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).

    Returns:
      h(a) in [0, 1), the shape of ``a``.
    """
    mask, a_safe = safe_positive(a)
    value = -jnp.expm1(-(a_safe ** (2.0 * m)) / (2.0 * sigma**2))
    return jnp.where(mask, value, jnp.zeros_like(value))


def h_inverse(y, m, sigma):
    """h^-1(y) = (-2 sigma^2 ln(1 - y))^(1/(2m)) for y in [0, 1).

    Args:
      y: values of h in [0, 1), any shape.
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).

    Returns:
      The magnitudes a with h(a) = y, the shape of ``y``.
    """
    mask, y_safe = safe_positive(y)
    value = (-2.0 * sigma**2 * jnp.log1p(-y_safe)) ** (1.0 / (2.0 * m))
    return jnp.where(mask, value, jnp.zeros_like(value))


def phi(e, m, sigma):
    """phi(e) = sign(e) (sigma^2/m) |e|^(1-2m) exp(|e|^(2m) / (2 sigma^2)), the gain of (6):
    sign(e) / h'(|e|), 0 at e = 0.

    Args:
      e: errors, any shape.
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).

    Returns:
      phi(e), the shape of ``e``: about e^12.5 at |e| = 1 for m = sigma = 0.2, why the loop
      samples the law exactly (docs/model.md §4).
    """
    a = jnp.abs(e)
    mask, a_safe = safe_positive(a)
    value = (sigma**2 / m) * a_safe ** (1.0 - 2.0 * m) * jnp.exp(a_safe ** (2.0 * m) / (2.0 * sigma**2))
    return jnp.where(mask, jnp.sign(e) * value, jnp.zeros_like(value))


def settling_time(e0, T, m, sigma):
    """Nominal time to reach zero from e0: t* = T h(|e0|) < T (:meth:`PaperFunction.settling_time`).

    Args:
      e0: initial errors, any shape.
      T: the predefined time, s.
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).

    Returns:
      t*, s, the shape of ``e0``.
    """
    return PaperFunction(m, sigma).settling_time(e0, T)


def band_entry_time(e0, band, T, m, sigma):
    """Nominal time to enter |e| <= band from e0: t_b = T (h(|e0|) - h(band)), 0 if inside
    (:meth:`PaperFunction.band_entry_time`).

    Args:
      e0: initial errors, any shape.
      band: the band b > 0, in the error's unit.
      T: the predefined time, s.
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).

    Returns:
      t_b, s, the shape of ``e0``.
    """
    return PaperFunction(m, sigma).band_entry_time(e0, band, T)


def explicit_rate(e, T, m, sigma, dt=None):
    """The literal law's rate phi(e)/T ('explicit' discretization: held over the sample).

    Args:
      e: errors, any shape.
      T: the predefined time, s.
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).
      dt: unused; accepted for a common signature with :func:`exact_rate`.

    Returns:
      The rate, the error's unit per s, the shape of ``e``.
    """
    del dt
    return phi(e, m, sigma) / T


def exact_rate(e, T, m, sigma, dt):
    """Exact-flow rate (e - u)/Ts that moves e along the nominal solution for one sample.

    rate = (e - u)/Ts with u = sign(e) h^-1(max(h(|e|) - Ts/T, 0)), evaluated through
    ``logaddexp`` (docs/model.md §4). Properties (tested): after ceil(T h(|e0|)/Ts) samples
    the nominal error is exactly 0; |rate| <= |e|/Ts; rate -> phi(e)/T as Ts -> 0; finite for
    any finite e in float32 and float64.

    Args:
      e: errors, any shape.
      T: the predefined time, s (T > Ts).
      m: the exponent m, 0 < m < 1/2 (Table 3: 0.2).
      sigma: sigma > 0 (Table 3: 0.2).
      dt: the sample time Ts, s.

    Returns:
      The rate, the error's unit per s, the shape of ``e``.
    """
    a = jnp.abs(e)
    mask_a, a_safe = safe_positive(a)
    # Powers through one shared log each (a^(2m) = exp(2m ln a)), the vectorised log/exp above.
    z = jnp.exp((2.0 * m) * fast_log(a_safe)) / (2.0 * sigma**2)
    # ln(1 - h(a) + Ts/T) = logaddexp(-z, ln(Ts/T)) without forming exp(+z) or 1 - h; the
    # log(1 + t), t in [0, 1], is off by at most an ulp of 1 against log1p, negligible beside
    # the larger term (|ln(Ts/T)| >= ln 2 since Ts < T).
    log_step = fast_log(dt / T)
    top = jnp.maximum(-z, log_step)
    log_remaining = top + fast_log(1.0 + jnp.exp(-jnp.abs(z + log_step)))
    y = -2.0 * sigma**2 * log_remaining  # = h^-1 argument in "z units"; > 0 iff h(a) > Ts/T
    mask_y, y_safe = safe_positive(y)
    u = jnp.where(mask_y, jnp.exp(fast_log(y_safe) / (2.0 * m)), jnp.zeros_like(y))
    u = jnp.where(mask_a, jnp.minimum(u, a_safe), jnp.zeros_like(u))
    return jnp.sign(e) * (a - u) / dt


RATES = {"exact": exact_rate, "explicit": explicit_rate}


# ---------------------------------------------------------------------------------------------
# Predefined-time functions as a family
# ---------------------------------------------------------------------------------------------
#
# A predefined-time function g on the error magnitude r = |e| >= 0 has g(0) = 0, is increasing
# and stays below 1. The nominal law e' = -(1/T) sign(e) / g'(|e|) makes g(|e(t)|) fall at rate
# exactly 1/T, so e reaches 0 at t* = T g(|e0|) < T: the predefined bound, whatever e0. The
# paper's h is one such g; any other is swept, tuned and verified the same way. Sampled exactly
# (docs/model.md §4), one sample of the nominal system is
#
#     e_{k+1} = sign(e_k) g^-1( max(g(|e_k|) - Ts/T, 0) )                       (exact_step)
#
# and the exact-flow rate is (e_k - e_{k+1}) / Ts.


def exact_step(g, g_inverse, e, T, dt):
    """The nominal error one sample later, sign(e) g^-1(max(g(|e|) - Ts/T, 0)), sampled exactly.

    Zero from sample ceil(T g(|e0|)/Ts) on; never beyond |e| (a rounding guard); safe to
    differentiate at e = 0 and where the step lands on 0.

    Args:
      g: the predefined-time function, elementwise on magnitudes (its parameters closed over).
      g_inverse: its inverse on [0, 1), elementwise.
      e: errors e_k, any shape.
      T: the predefined time, s.
      dt: the sample time Ts, s.

    Returns:
      e_{k+1}, the shape of ``e``.
    """
    a = jnp.abs(e)
    mask_a, a_safe = safe_positive(a)
    remaining = g(a_safe) - dt / T
    moving = mask_a & (remaining > 0)
    # Outside ``moving`` the inverse is evaluated at 1/2, a harmless point, and discarded.
    y_safe = jnp.where(moving, remaining, jnp.full_like(remaining, 0.5))
    u = jnp.where(moving, jnp.minimum(g_inverse(y_safe), a_safe), jnp.zeros_like(a_safe))
    return jnp.sign(e) * u


def exact_rate_from(g, g_inverse, e, T, dt):
    """The exact-flow rate (e - exact_step(e)) / Ts of any predefined-time function.

    Args:
      g: the predefined-time function, elementwise on magnitudes (its parameters closed over).
      g_inverse: its inverse on [0, 1), elementwise.
      e: errors, any shape.
      T: the predefined time, s.
      dt: the sample time Ts, s.

    Returns:
      The rate, the error's unit per s, the shape of ``e``.
    """
    return (e - exact_step(g, g_inverse, e, T, dt)) / dt


def derivative(g, a):
    """g'(a), elementwise, by forward-mode autodiff.

    Args:
      g: a function acting elementwise.
      a: where to take the derivative, any shape.

    Returns:
      g'(a), the shape of ``a``.
    """
    return jax.jvp(g, (a,), (jnp.ones_like(a),))[1]


def phi_from(g, e):
    """phi(e) = sign(e) / g'(|e|), the gain of the literal law, by autodiff; 0 at e = 0 (the limit
    for every g with g'(0) = inf, as the paper's h and the arctangent family have).

    Autodiff inherits the conditioning of how g is written: h through expm1 has the derivative
    expm1(x) + 1 in JAX, which loses digits where h is near 1 (2.8e-8 relative at |e| = 4), so
    :class:`PaperFunction` keeps the closed form of phi.

    Args:
      g: the predefined-time function, elementwise on magnitudes.
      e: errors, any shape.

    Returns:
      phi(e), the shape of ``e``.
    """
    a = jnp.abs(e)
    mask, a_safe = safe_positive(a)
    return jnp.where(mask, jnp.sign(e) / derivative(g, a_safe), jnp.zeros_like(a))


def numeric_inverse(g, y):
    """g^-1(y) for y in [0, 1) by bisection over the bit patterns of the non-negative floats.

    The non-negative floats are ordered as their bit patterns are, so 64 (float64; 32 for
    float32) halvings of [0, largest float] give the smallest float r with g(r) >= y, within one
    ulp of the true inverse, whatever the scale of g: no bracket to guess, no step to tune,
    and no failure mode but a g that is not increasing. The gradient is the implicit
    function's, dr = (dy - dg) / g'(r) (:func:`with_implicit_gradient`), exact at the solution.

    Args:
      g: an increasing function, elementwise on magnitudes.
      y: values in [0, 1), float32 or float64, any shape.

    Returns:
      r with g(r) = y, the shape and dtype of ``y``.
    """
    y = jnp.asarray(y)
    float_t = y.dtype
    int_t = jnp.int64 if float_t == jnp.float64 else jnp.int32
    top = jax.lax.bitcast_convert_type(jnp.asarray(jnp.finfo(float_t).max, float_t), int_t)
    y_c = jax.lax.stop_gradient(y)

    def halve(_, bounds):
        lo, hi = bounds
        mid = lo + (hi - lo) // 2
        below = g(jax.lax.bitcast_convert_type(mid, float_t)) < y_c
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo = jnp.zeros(y.shape, int_t)
    hi = jnp.full(y.shape, top, int_t)
    _, hi = jax.lax.fori_loop(0, 8 * jnp.dtype(float_t).itemsize, halve, (lo, hi))
    r = jax.lax.bitcast_convert_type(hi, float_t)
    return with_implicit_gradient(g, y, r)


def with_implicit_gradient(g, y, r):
    """``r``, a solution of g(r) = y found without gradients, with the gradient of the implicit
    function: dr = (dy - dg) / g'(r), where dg is g's change through its parameters at fixed r
    (the implicit function theorem, exact at the solution). Where r = 0 or g'(r) is not positive
    and finite the gradient is zero (and the division is guarded, so no NaN reaches it).

    A custom JVP (``jax.custom_jvp``, g's parameters hoisted by ``jax.closure_convert``): the
    forward pass returns r as it is and computes nothing more; g'(r) and dg are computed only
    under differentiation.

    Args:
      g: an increasing function, elementwise; the parameters it closes over get gradients.
      y: the targets, any shape.
      r: the solutions, the shape of ``y``.

    Returns:
      r, differentiable in y and in g's parameters.
    """
    r = jax.lax.stop_gradient(r)
    g_of, parameters = jax.closure_convert(g, r)
    return _implicit_solution(g_of, y, r, *parameters)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _implicit_solution(g_of, y, r, *parameters):
    del g_of, y, parameters
    return r


@_implicit_solution.defjvp
def _implicit_solution_jvp(g_of, primals, tangents):
    y, r, *parameters = primals
    dy, _, *dparameters = tangents
    # r again through this rule, so that a second derivative sees r move with y and the
    # parameters (the slope and dg below are then differentiated along the implicit function).
    r = _implicit_solution(g_of, y, r, *parameters)
    # dg: g's change through its parameters with r held; g'(r): its slope in r.
    _, dg = jax.jvp(lambda *ps: g_of(r, *ps), tuple(parameters), tuple(dparameters))
    slope = derivative(lambda radius: g_of(radius, *parameters), jnp.where(r > 0, r, jnp.ones_like(r)))
    solved = (r > 0) & jnp.isfinite(slope) & (slope > 0)
    dr = jnp.where(solved, (dy - dg) / jnp.where(solved, slope, jnp.ones_like(slope)), jnp.zeros_like(r))
    return r, dr


LOOPS = ("x", "y", "theta", "w")
"""The four loops a predefined-time function serves: the outer law's axes and the wheel loop."""


class PredefinedTimeFunction(Component):
    """Base of the family: a subclass gives :meth:`g` (elementwise on magnitudes) and, if it has
    one, :meth:`g_inverse` (else the numeric inverse is used) and a faster :meth:`exact_rate`.
    Parameters are the :func:`~fmomr_jax.model.components.param` fields of the subclass (traced leaves:
    vmapped, differentiated); decorate it with :func:`~fmomr_jax.model.components.component`.
    The contract g must keep (g(0) = 0, increasing, g < 1) and what it buys (the bound
    T g(|e0|) < T from any e0): docs/model.md §3.2.

    In the loop one component serves the four loops (:data:`LOOPS`): each law asks for its
    loop's function with :meth:`loop`. By default every parameter is a vector over the four
    loops in the config (``p = [0.4, 0.4, 0.4, 0.4]``) and :meth:`loop` takes element i; a
    class that names a field per loop itself (:class:`PaperPredefinedTime`: ``m_x`` ...
    ``sigma_w``) sets ``vector_fields = False`` and overrides :meth:`loop`.

    ``strongly_predefined`` is the class's claim that the bound is the supremum: sup over e0 of
    the settling time T g(|e0|) equals T, that is g -> 1 as r -> inf. False by default (nothing
    claimed: T is a bound, perhaps one no start reaches); the paper's h, the arctangent, the
    kappa and exponential classes and Aldana-Lopez et al.'s fixed-time law set it True
    (docs/laws.md).

    ``bounded`` says that T bounds the settling time from every e0 (g < 1); the finite-time
    baseline and the capped prescribed-time law of :mod:`fmomr_jax.model.laws` set it False.
    ``time_varying`` marks a law of time, with no g: it overrides :meth:`rate`, which reads
    ``context.t``, and :meth:`band_entry_time`.
    """

    kind: ClassVar[str] = "predefined_time"
    vector_fields: ClassVar[bool] = True
    strongly_predefined: ClassVar[bool] = False
    bounded: ClassVar[bool] = True
    time_varying: ClassVar[bool] = False

    def loop(self, i: int) -> "PredefinedTimeFunction":
        """The function of one loop.

        Args:
          i: the loop: 0, 1, 2 for x, y, theta of the outer law, 3 for the wheels.

        Returns:
          The function with scalar parameters (element ``i`` of each vector).
        """
        return jax.tree_util.tree_map(lambda a: a[i], self)

    def axes(self) -> "PredefinedTimeFunction | None":
        """The outer law's three loops as one function whose parameters are vectors over
        (x, y, theta), for what is computed for the three axes at once (the predicted band
        entry); None (the default): loop by loop, with :meth:`loop`."""
        return None

    def g(self, r):
        """The function itself, what a subclass must give (docs/model.md §3.2): g(0) = 0,
        increasing, g < 1.

        Args:
          r: error magnitudes |e| >= 0, any shape.

        Returns:
          g(r) in [0, 1), the shape of ``r``.
        """
        raise NotImplementedError(f"{type(self).__module__}:{type(self).__qualname__} must define g(r)")

    def g_inverse(self, y):
        """g^-1 on [0, 1): by default :func:`numeric_inverse` (bisection, within one ulp);
        a subclass with a closed form gives it.

        Args:
          y: values in [0, 1), any shape.

        Returns:
          r with g(r) = y, the shape of ``y``.
        """
        return numeric_inverse(self.g, y)

    def rate(self, e, T, context):
        """The rate the laws feed back for the error e, what both loops call once per sample:
        :meth:`exact_rate` under ``settings.discretization = "exact"``, else :meth:`explicit_rate`.
        A law of time (:class:`~fmomr_jax.model.laws.PrescribedTimeFunction`) overrides it and
        reads ``context.t``.

        Args:
          e: errors, any shape.
          T: the predefined time, s.
          context: the :class:`~fmomr_jax.model.controllers.LoopContext` (``dt``,
            ``discretization``, ``t``).

        Returns:
          The rate, the error's unit per s, the shape of ``e``.
        """
        if context.discretization == "exact":
            return self.exact_rate(e, T, context.dt)
        return self.explicit_rate(e, T, context.dt)

    def exact_rate(self, e, T, dt):
        """The exact-flow rate of the nominal law over one sample (docs/model.md §4), what the
        loop uses under ``settings.discretization = "exact"``.

        Args:
          e: errors, any shape.
          T: the predefined time, s.
          dt: the sample time Ts, s.

        Returns:
          The rate (e - e_{k+1})/Ts, the shape of ``e``.
        """
        return exact_rate_from(self.g, self.g_inverse, e, T, dt)

    def exact_step(self, e, T, dt):
        """The nominal error one sample later, sign(e) g^-1(max(g(|e|) - Ts/T, 0)).

        Args:
          e: errors e_k, any shape.
          T: the predefined time, s.
          dt: the sample time Ts, s.

        Returns:
          e_{k+1}, the shape of ``e``.
        """
        return exact_step(self.g, self.g_inverse, e, T, dt)

    def phi(self, e):
        """The literal gain phi(e) = sign(e) / g'(|e|), 0 at e = 0 (:func:`phi_from`).

        Args:
          e: errors, any shape.

        Returns:
          phi(e), the shape of ``e``.
        """
        return phi_from(self.g, e)

    def explicit_rate(self, e, T, dt=None):
        """The literal law's rate phi(e)/T, held over the sample (``"explicit"``).

        Args:
          e: errors, any shape.
          T: the predefined time, s.
          dt: unused.

        Returns:
          The rate, the shape of ``e``.
        """
        del dt
        return self.phi(e) / T

    def settling_time(self, e0, T):
        """Nominal time to reach zero: T g(|e0|) < T.

        Args:
          e0: initial errors, any shape.
          T: the predefined time, s.

        Returns:
          The time, s, the shape of ``e0``.
        """
        return T * self.g(jnp.abs(e0))

    def band_entry_time(self, e0, band, T):
        """Nominal time to enter |e| <= band: T (g(|e0|) - g(band)), 0 if inside.

        Args:
          e0: initial errors, any shape.
          band: the band b > 0, in the error's unit.
          T: the predefined time, s.

        Returns:
          t_b, s, the shape of ``e0``.
        """
        return T * jnp.maximum(self.g(jnp.abs(e0)) - self.g(jnp.asarray(band, jnp.result_type(e0))), 0.0)


@component
class PaperFunction(PredefinedTimeFunction):
    """The paper's h(a) = 1 - exp(-a^(2m) / (2 sigma^2)) of (10), 0 < m < 1/2, sigma > 0, with
    its closed-form inverse and the fast exact-flow rate the loop uses (:func:`exact_rate`).
    Strongly predefined: h -> 1, so sup over e0 of T h(|e0|) is T."""

    strongly_predefined: ClassVar[bool] = True

    m: Any = param(low=0.0, high=0.5)
    sigma: Any = param(low=0.0)

    def g(self, r):
        return h(r, self.m, self.sigma)

    def g_inverse(self, y):
        return h_inverse(y, self.m, self.sigma)

    def exact_rate(self, e, T, dt):
        return exact_rate(e, T, self.m, self.sigma, dt)

    def phi(self, e):
        return phi(e, self.m, self.sigma)


@component
class PaperPredefinedTime(PredefinedTimeFunction):
    """The paper's h (10) in all four loops, with its own m and sigma per loop: the outer law's
    axes x, y, theta and the wheel loop w (Table 3: 0.2 each). The loops' default
    predefined-time function; :meth:`loop` gives one loop's :class:`PaperFunction`. Strongly
    predefined, as h is."""

    vector_fields: ClassVar[bool] = False
    strongly_predefined: ClassVar[bool] = True

    m_x: Any = param(0.2, low=0.0, high=0.5, doc="m of h in the x loop")
    m_y: Any = param(0.2, low=0.0, high=0.5, doc="m of h in the y loop")
    m_theta: Any = param(0.2, low=0.0, high=0.5, doc="m of h in the theta loop")
    m_w: Any = param(0.2, low=0.0, high=0.5, doc="m of h in the wheel loop")
    sigma_x: Any = param(0.2, low=0.0, doc="sigma of h in the x loop")
    sigma_y: Any = param(0.2, low=0.0, doc="sigma of h in the y loop")
    sigma_theta: Any = param(0.2, low=0.0, doc="sigma of h in the theta loop")
    sigma_w: Any = param(0.2, low=0.0, doc="sigma of h in the wheel loop")

    def loop(self, i: int) -> PaperFunction:
        if i < 3:  # an axis: indexed from the stacked axes, as :meth:`axes` gives them (the
            # program of the hand-written loop, so a gradient sums in the same order)
            return jax.tree_util.tree_map(lambda a: a[i], self.axes())
        return PaperFunction(self.m_w, self.sigma_w)

    def axes(self) -> PaperFunction:
        return PaperFunction(jnp.stack([self.m_x, self.m_y, self.m_theta]),
                             jnp.stack([self.sigma_x, self.sigma_y, self.sigma_theta]))

    def g(self, r):
        raise TypeError("PaperPredefinedTime serves four loops, each with its own m and sigma: call "
                        "loop(i).g(r) (i = 0, 1, 2, 3 for x, y, theta, w)")


@component
class ArctanFunction(PredefinedTimeFunction):
    """g(r) = ((2/pi) arctan r)^(1 - rho2), 0 < rho2 < 1 (Jimenez-Rodriguez et al. 2020,
    arXiv 2001.08318), with g^-1(y) = tan((pi/2) y^(1/(1 - rho2))).

    phi(e) = sign(e) (pi/2) (1 + r^2) ((2/pi) arctan r)^rho2 / (1 - rho2): zero at e = 0, and
    growing like r^2 far out (the paper's h grows like exp(r^(2m))). Strongly predefined:
    g -> 1, so sup over e0 of T g(|e0|) is T (more of the kappa-class: :mod:`fmomr_jax.model.laws`).
    """

    strongly_predefined: ClassVar[bool] = True

    rho2: Any = param(0.5, low=0.0, high=1.0, doc="rho2 of Jimenez-Rodriguez et al. 2020")

    def g(self, r):
        return ((2.0 / math.pi) * jnp.arctan(r)) ** (1.0 - self.rho2)

    def g_inverse(self, y):
        return jnp.tan((0.5 * math.pi) * y ** (1.0 / (1.0 - self.rho2)))


def register_predefined_time_function(name: str, cls: type | None = None):
    """Register a :class:`PredefinedTimeFunction` subclass under ``name`` (shorthand for
    ``fmomr_jax.register("predefined_time", name, cls)``); usable as a decorator.

    Args:
      name: the name ``components.predefined_time`` takes.
      cls: the class; None returns a decorator.

    Returns:
      The class (or, without ``cls``, the decorator).
    """
    from ..registry import register

    return register("predefined_time", name, cls)


def _register_builtins():
    from ..registry import register, registered

    register("predefined_time", "paper", PaperPredefinedTime)
    register("predefined_time", "arctan", ArctanFunction)
    return registered("predefined_time")


PREDEFINED_TIME_FUNCTIONS: dict[str, type] = _register_builtins()
"""The registered predefined-time functions by name (the registry's live dict)."""
