"""Float64 cos, sin and log1p written as array operations, so that XLA:CPU vectorises them.

XLA:CPU evaluates float64 ``cos``, ``sin`` and ``log1p`` one element at a time: in the
rollout's step they cost ≈ 11 ns each per run, the largest costs after memory traffic
(results/bench/NOTES.md). The functions here are fdlibm's algorithms (the libm of
FreeBSD, musl and Java's StrictMath) with its coefficients, expressed with elementwise
operations only, so they fuse into the surrounding loop and run on all SIMD lanes:

* :func:`sincos`: Cody–Waite reduction of x by π/2 (four 26-bit parts of π/2, so that
  every n·part is exact while |n| < 2²⁷), then ``__kernel_sin`` / ``__kernel_cos`` on
  [-π/4, π/4].
* :func:`log1p_unit`: ``s_log1p.c`` for u in [0, 1] (all that softplus needs). Under jit XLA
  rewrites (1 + u) - 1 as u, so fdlibm's correction term for the rounding of 1 + u vanishes.

Both are within 2 ulps of the correctly rounded value (measured against mpmath on 6000
arguments each, |x| ≤ :data:`FAST_LIMIT`; NumPy's libm is within 1); tests/test_fastmath.py
checks 2 ulps from NumPy.

:func:`heading_trig` picks :func:`sincos` for a whole batch when every |ψ| is within the
limit and falls back to ``jnp.cos``/``jnp.sin`` otherwise (one branch for the batch, so
the common case pays no per-element select).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

# π/2 = P0 + P1 + P2 + P3 + (tail), each part with at most 26 significant bits.
_PIO2 = (float.fromhex("0x1.921fb58000000p+0"), float.fromhex("-0x1.dde9740000000p-27"),
         float.fromhex("0x1.1a62630000000p-54"), float.fromhex("0x1.8a2e038000000p-81"))
_PIO2_TAIL = -1.4973849048591698e-33
_TWO_OVER_PI = 0.6366197723675814

# fdlibm k_sin.c / k_cos.c coefficients (|r| ≤ π/4).
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)

# fdlibm s_log1p.c
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LP = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01, 2.222219843214978396e-01,
       1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01)
_SQRT2 = 1.4142135623730951

FAST_LIMIT = 2.0e8  # rad: |n| = |round(2x/π)| < 2²⁷ keeps the reduction exact


def _poly_sincos(x: Array) -> tuple[Array, Array]:
    n = jnp.round(x * _TWO_OVER_PI)
    r = x
    for part in _PIO2:
        r = r - n * part
    r = r - n * _PIO2_TAIL
    z = r * r
    sin_r = r + (z * r) * (_S[0] + z * (_S[1] + z * (_S[2] + z * (_S[3] + z * (_S[4] + z * _S[5])))))
    tail = z * (z * (_C[0] + z * (_C[1] + z * (_C[2] + z * (_C[3] + z * (_C[4] + z * _C[5]))))))
    half = 0.5 * z
    w = 1.0 - half
    cos_r = w + (((1.0 - w) - half) + tail)
    q = n.astype(jnp.int32) & 3  # quadrant: x = n π/2 + r
    sin_x = jnp.where(q == 0, sin_r, jnp.where(q == 1, cos_r, jnp.where(q == 2, -sin_r, -cos_r)))
    cos_x = jnp.where(q == 0, cos_r, jnp.where(q == 1, -sin_r, jnp.where(q == 2, -cos_r, sin_r)))
    return cos_x, jnp.where(x == 0.0, x, sin_x)  # sin(±0) = ±0 (the reduction turns -0 into +0)


@jax.custom_jvp
def sincos(x: Array) -> tuple[Array, Array]:
    """(cos x, sin x) of float64 x with |x| ≤ FAST_LIMIT, elementwise, within 2 ulps.

    Other dtypes go to jnp.cos / jnp.sin (XLA vectorises those in float32).
    Derivatives are the exact ones, (-sin x, cos x) dx.
    """
    if jnp.result_type(x) != jnp.float64:
        return libm_sincos(x)
    return _poly_sincos(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    c, s = sincos(x)
    return (c, s), (-s * dx, c * dx)


def libm_sincos(x: Array) -> tuple[Array, Array]:
    """(jnp.cos x, jnp.sin x)."""
    return jnp.cos(x), jnp.sin(x)


def heading_trig(psi: Array) -> tuple[Array, Array]:
    """(cos ψ, sin ψ) of every heading in ``psi`` (any shape, one run or a whole batch).

    One branch for all: :func:`sincos` when every |ψ| ≤ FAST_LIMIT, else jnp.cos/sin.
    The branch's outputs are materialised once, which also stops XLA:CPU from
    recomputing the pair inside every fused consumer (results/bench/NOTES.md).
    """
    return jax.lax.cond(jnp.all(jnp.abs(psi) <= FAST_LIMIT), sincos, libm_sincos, psi)


def log1p_unit(u: Array) -> Array:
    """log(1 + u) for float64 u in [0, 1], elementwise, within 2 ulps (fdlibm s_log1p.c).

    1 + u is in [1, 2], so the exponent k is 0, or 1 above √2. Then 1 + u = 2^k (1 + f)
    and log(1 + f) = f - f²/2 + s (f²/2 + R(s²)) with s = f / (2 + f); c corrects the
    rounding of 1 + u. Other dtypes (and u outside [0, 1]: not checked) go to jnp.log1p.
    """
    if jnp.result_type(u) != jnp.float64:
        return jnp.log1p(u)
    y = 1.0 + u
    big = y > _SQRT2
    k = jnp.where(big, 1.0, 0.0)
    f = jnp.where(big, 0.5 * y - 1.0, u)  # 0.5 y - 1 is exact (Sterbenz)
    c = jnp.where(big, (u - (y - 1.0)) / y, 0.0)  # y = 1 + u rounded: log(1+u) = log(y) + c/y
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    r = z * (_LP[0] + z * (_LP[1] + z * (_LP[2] + z * (_LP[3] + z * (_LP[4] + z * (_LP[5] + z * _LP[6]))))))
    return k * _LN2_HI - ((hfsq - (s * (hfsq + r) + (k * _LN2_LO + c))) - f)
