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

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

# ---------------------------------------------------------------------------------------------
# float64 log and exp as polynomials XLA can vectorise
# ---------------------------------------------------------------------------------------------
# XLA's CPU float64 log (and pow, = exp(b log a)) are scalar calls, about 4x the price of its
# exp (benchmarks/limit.py); the exact-flow rate needs three logs per axis and sample. These
# are the FreeBSD/fdlibm algorithms (e_log.c, e_exp.c: < 1 ulp), written with jnp arithmetic and
# bit operations so XLA vectorises them over the batch; float32 keeps jnp.log/jnp.exp. Like XLA
# on CPU they treat subnormals as zero. Checked against NumPy in tests/test_bench.py.

_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01, 2.222219843214978396e-01,
       1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01)
_LN2_HI, _LN2_LO, _INV_LN2 = 6.93147180369123816490e-01, 1.90821492927058770002e-10, 1.44269504088896338700e00
_EP = (1.66666666666666019037e-01, -2.77777777770155933842e-03, 6.61375632143793436117e-05,
       -1.65339022054652515390e-06, 4.13813679705723846039e-08)


@jax.custom_jvp
def _log64(x):
    # x = 2^k (1 + f) with sqrt(2)/2 <= 1 + f < sqrt(2), then log(1 + f) from s = f / (2 + f).
    ix = lax.bitcast_convert_type(x, jnp.int64) + np.int64((0x3FF00000 - 0x3FE6A09E) << 32)
    k = ((ix >> 52) - 0x3FF).astype(jnp.float64)
    f = lax.bitcast_convert_type((ix & np.int64(0x000FFFFFFFFFFFFF)) + np.int64(0x3FE6A09E << 32), jnp.float64) - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = z * (_LG[0] + w * (_LG[2] + w * (_LG[4] + w * _LG[6]))) + w * (_LG[1] + w * (_LG[3] + w * _LG[5]))
    out = s * (hfsq + r) + k * _LN2_LO - hfsq + f + k * _LN2_HI
    special = jnp.where(x == 0, -jnp.inf, jnp.where(x == jnp.inf, jnp.inf, jnp.nan))
    return jnp.where((x > 0) & (x < jnp.inf), out, special)


@_log64.defjvp
def _log64_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _log64(x), dx / x


@jax.custom_jvp
def _exp64(x):
    # x = k ln2 + r, |r| <= ln2/2; exp(r) from a rational approximation; times 2^k in two factors.
    xc = jnp.clip(x, -746.0, 710.0)
    k = jnp.round(xc * _INV_LN2)
    hi = xc - k * _LN2_HI
    lo = k * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_EP[0] + rr * (_EP[1] + rr * (_EP[2] + rr * (_EP[3] + rr * _EP[4]))))
    y = 1.0 + ((r * c) / (2.0 - c) - lo + hi)
    ki = k.astype(jnp.int64)
    k1 = ki >> 1
    scale1 = lax.bitcast_convert_type((k1 + 1023) << 52, jnp.float64)
    scale2 = lax.bitcast_convert_type((ki - k1 + 1023) << 52, jnp.float64)
    out = y * scale1 * scale2
    return jnp.where(x > 709.782712893384, jnp.inf, jnp.where(x < -745.2, 0.0, jnp.where(jnp.isnan(x), x, out)))


@_exp64.defjvp
def _exp64_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = _exp64(x)
    return y, y * dx


def fast_log(x):
    """Natural log: vectorisable polynomial in float64 (< 1 ulp), ``jnp.log`` otherwise."""
    x = jnp.asarray(x)
    return _log64(x) if x.dtype == jnp.float64 else jnp.log(x)


def fast_exp(x):
    """exp: vectorisable polynomial in float64 (< 1 ulp), ``jnp.exp`` otherwise."""
    x = jnp.asarray(x)
    return _exp64(x) if x.dtype == jnp.float64 else jnp.exp(x)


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
