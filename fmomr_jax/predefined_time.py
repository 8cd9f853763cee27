"""The predefined-time function and its two discretizations, (6), (10), (29)-(31).

With 0 < m < 1/2 and sigma > 0, on the error magnitude a = |e|:

    h(a)   = 1 - exp(-a^(2m) / (2 sigma^2))                         (10), g applied to a^m
    phi(e) = sign(e) / h'(a) = sign(e) (sigma^2 / m) a^(1-2m) exp(a^(2m) / (2 sigma^2))

The nominal law e' = -phi(e)/T makes h(|e(t)|) fall at exactly rate 1/T, so e reaches 0
at t* = T h(|e0|) < T for every e0 (the predefined bound), and enters the band |e| <= b at
t_b(e0) = T (h(|e0|) - h(b)).

Sampling (MODEL.md section 8). The literal gain grows like exp(a^(2m)/(2 sigma^2)) (about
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
"""

from __future__ import annotations

import jax.numpy as jnp

from .fastmath import fast_log

def _safe_positive(a):
    """(mask, a with the non-positive entries replaced by 1) for NaN-free gradients."""
    mask = a > 0
    return mask, jnp.where(mask, a, jnp.ones_like(a))


def h(a, m, sigma):
    """h(a) = 1 - exp(-a^(2m) / (2 sigma^2)) of (10) on a = |e| >= 0; h(0) = 0, h(inf) = 1."""
    mask, a_safe = _safe_positive(a)
    value = -jnp.expm1(-(a_safe ** (2.0 * m)) / (2.0 * sigma**2))
    return jnp.where(mask, value, jnp.zeros_like(value))


def h_inverse(y, m, sigma):
    """h^-1(y) = (-2 sigma^2 ln(1 - y))^(1/(2m)) for y in [0, 1)."""
    mask, y_safe = _safe_positive(y)
    value = (-2.0 * sigma**2 * jnp.log1p(-y_safe)) ** (1.0 / (2.0 * m))
    return jnp.where(mask, value, jnp.zeros_like(value))


def phi(e, m, sigma):
    """phi(e) = sign(e) (sigma^2/m) |e|^(1-2m) exp(|e|^(2m) / (2 sigma^2)), the gain of (6)."""
    a = jnp.abs(e)
    mask, a_safe = _safe_positive(a)
    value = (sigma**2 / m) * a_safe ** (1.0 - 2.0 * m) * jnp.exp(a_safe ** (2.0 * m) / (2.0 * sigma**2))
    return jnp.where(mask, jnp.sign(e) * value, jnp.zeros_like(value))


def settling_time(e0, T, m, sigma):
    """Nominal time to reach zero from e0: t* = T h(|e0|) < T."""
    return T * h(jnp.abs(e0), m, sigma)


def band_entry_time(e0, band, T, m, sigma):
    """Nominal time to enter |e| <= band from e0: t_b = T (h(|e0|) - h(band)), 0 if inside."""
    return T * jnp.maximum(h(jnp.abs(e0), m, sigma) - h(jnp.asarray(band), m, sigma), 0.0)


def explicit_rate(e, T, m, sigma, dt=None):
    """The literal law's rate phi(e)/T ('explicit' discretization: held over the sample).

    ``dt`` is accepted for a common signature with :func:`exact_rate` and unused.
    """
    del dt
    return phi(e, m, sigma) / T


def exact_rate(e, T, m, sigma, dt):
    """Exact-flow rate (e - u)/Ts that moves e along the nominal solution for one sample.

    Properties (tested): after ceil(T h(|e0|)/Ts) samples the nominal error is exactly 0;
    |rate| <= |e|/Ts; rate -> phi(e)/T as Ts -> 0; finite for any finite e in float32/64.
    """
    a = jnp.abs(e)
    mask_a, a_safe = _safe_positive(a)
    # Powers through one shared log each (a^(2m) = exp(2m ln a)), the vectorised log/exp above.
    z = jnp.exp((2.0 * m) * fast_log(a_safe)) / (2.0 * sigma**2)
    # ln(1 - h(a) + Ts/T) = logaddexp(-z, ln(Ts/T)) without forming exp(+z) or 1 - h; the
    # log(1 + t), t in [0, 1], is off by at most an ulp of 1 against log1p, negligible beside
    # the larger term (|ln(Ts/T)| >= ln 2 since Ts < T).
    log_step = fast_log(dt / T)
    top = jnp.maximum(-z, log_step)
    log_remaining = top + fast_log(1.0 + jnp.exp(-jnp.abs(z + log_step)))
    y = -2.0 * sigma**2 * log_remaining  # = h^-1 argument in "z units"; > 0 iff h(a) > Ts/T
    mask_y, y_safe = _safe_positive(y)
    u = jnp.where(mask_y, jnp.exp(fast_log(y_safe) / (2.0 * m)), jnp.zeros_like(y))
    u = jnp.where(mask_a, jnp.minimum(u, a_safe), jnp.zeros_like(u))
    return jnp.sign(e) * (a - u) / dt


RATES = {"exact": exact_rate, "explicit": explicit_rate}
