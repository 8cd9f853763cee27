"""Kernels that XLA's CPU backend vectorises over a batch: float64 log, sin/cos, short reductions.

XLA's CPU float64 log (and pow, = exp(b log a)), sin and cos are scalar library calls, 3.5-8x
the price of its exp (``benchmarks/limit.py``). The exact-flow rate needs three logs per axis
and sample; the loop takes the sine and cosine of a heading about a dozen times per sample, and
of two wheel speeds in the uncertainty (38). These are the FreeBSD/fdlibm algorithms (e_log.c:
< 1 ulp; k_sin.c, k_cos.c with one shared argument reduction: < 1 ulp for |theta| < 1e5 rad,
beyond it the two-part pi/2 loses bits as libm-free reductions do; beyond 2^30 rad the pair is
(0, 1), bounded, where libm would be exact and the polynomials unbounded), written with jnp arithmetic
and bit operations so that XLA vectorises them. float32 keeps jnp.log/jnp.sin/jnp.cos. Like XLA
on CPU they treat subnormals as zero. Derivatives are exact (custom JVPs). Checked against
NumPy in tests/test_bench.py.

:func:`max_abs` writes the maximum over a short vector (2-4 wheels or axes) as elementwise
maxima: under ``vmap`` a reduction over such a short minor axis compiled to a separate library
call (YNNPACK) per use, together about 8 % of the loop's time.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01, 2.222219843214978396e-01,
       1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01)
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10

_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1, _PIO2_2, _PIO2_2T = 1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624879595063154e-21
_REDUCTION_LIMIT = 2.0**30  # rad: beyond it (0, 1) stands in for (sin, cos), see _sincos64


# The kernels are traced once per shape and dtype (``jax.jit(inline=True)``), then inlined where
# called: the loop body calls them dozens of times, and tracing their ~40 jnp operations at each
# call was about a third of the time to trace the loop. Inlined, the program is the same.
@jax.custom_jvp
@functools.partial(jax.jit, inline=True)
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


def fast_log(x):
    """Natural log: vectorisable polynomial in float64 (< 1 ulp), ``jnp.log`` otherwise."""
    x = jnp.asarray(x)
    return _log64(x) if x.dtype == jnp.float64 else jnp.log(x)


@jax.custom_jvp
@functools.partial(jax.jit, inline=True)
def _sincos64(x):
    # Within |x| <= 2^30 rad (about 1.1e9) the reduction keeps |y0| near pi/4 or below (its
    # error grows like ulp(x)); beyond it the polynomials grow without bound (sin(1e20) came out
    # as 1.4e29, sin(1e100) as NaN). There x = 0 stands in, so the pair is (0, 1): bounded, so
    # that a run which has already diverged stays finite and is flagged as diverged, as NumPy's
    # libm sin flags it; no healthy run reaches such a heading or wheel speed. Non-finite x
    # gives NaN. (The guard is on the input: the same output code as before it, bit for bit.)
    finite = jnp.isfinite(x)
    x = jnp.where(jnp.abs(x) <= _REDUCTION_LIMIT, x, jnp.zeros_like(x))
    n = jnp.round(x * _INV_PIO2)  # x = n pi/2 + (y0 + y1), |y0| <= pi/4
    t = x - n * _PIO2_1
    w = n * _PIO2_2
    y0 = t - w
    y1 = ((t - y0) - w) - n * _PIO2_2T
    z = y0 * y0
    zz = z * z
    r = _S[1] + z * (_S[2] + z * _S[3]) + z * zz * (_S[4] + z * _S[5])
    v = z * y0
    sin_r = y0 - ((z * (0.5 * y1 - v * r) - y1) - v * _S[0])
    rc = z * (_C[0] + z * (_C[1] + z * _C[2])) + zz * zz * (_C[3] + z * (_C[4] + z * _C[5]))
    hz = 0.5 * z
    ww = 1.0 - hz
    cos_r = ww + (((1.0 - ww) - hz) + (z * rc - y0 * y1))
    quadrant = n.astype(jnp.int64) & 3
    sin = jnp.where(quadrant == 0, sin_r, jnp.where(quadrant == 1, cos_r, jnp.where(quadrant == 2, -sin_r, -cos_r)))
    cos = jnp.where(quadrant == 0, cos_r, jnp.where(quadrant == 1, -sin_r, jnp.where(quadrant == 2, -cos_r, sin_r)))
    return jnp.where(finite, sin, jnp.nan), jnp.where(finite, cos, jnp.nan)


@_sincos64.defjvp
def _sincos64_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    sin, cos = _sincos64(x)
    return (sin, cos), (cos * dx, -sin * dx)


def sincos(theta):
    """(sin theta, cos theta); one shared vectorised evaluation in float64."""
    theta = jnp.asarray(theta)
    if theta.dtype == jnp.float64:
        return _sincos64(theta)
    return jnp.sin(theta), jnp.cos(theta)


def max_abs(x):
    """max_i |x_i| of a short vector ``Float[Array, "n"]``, as ``jnp.max(jnp.abs(x))`` (NaN
    propagates), written out as ``n - 1`` elementwise maxima."""
    a = jnp.abs(x)
    return functools.reduce(jnp.maximum, [a[i] for i in range(a.shape[0])])


# ---------------------------------------------------------------------------------------------
# Inside the loop body: materialisation points and small products
# ---------------------------------------------------------------------------------------------


@jax.custom_jvp
def materialise(tree, k):
    """Identity, computed behind a conditional XLA cannot fold (k >= 0 always holds): the
    values are written out once instead of being fused into, and recomputed by, every consumer.

    Its derivative is the identity, without the conditional: the tangent and cotangent passes
    then carry no extra conditionals (each is a few kernels of its own)."""
    return lax.cond(k >= 0, lambda x: x, lambda x: jax.tree_util.tree_map(lambda a: jnp.full_like(a, jnp.nan), x), tree)


@materialise.defjvp
def _materialise_jvp(primals, tangents):
    tree, k = primals
    return materialise(tree, k), tangents[0]


def sincos_at(theta, k):
    """:func:`sincos` inside the loop body at sample ``k``, materialised in float64 (the
    polynomial is cheap enough for XLA to copy into each of its consumers otherwise)."""
    sc = sincos(theta)
    return materialise(sc, k) if jnp.asarray(theta).dtype == jnp.float64 else sc


def matvec(A, x):
    """A @ x for a small matrix, written out as a sum of columns: XLA fuses it with its
    neighbours instead of calling a batched matrix product for a 3x4 or 4x3."""
    return sum(A[:, j] * x[j] for j in range(A.shape[1]))
