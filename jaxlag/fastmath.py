"""Fast, fusable float64 ``sin``, ``cos`` and ``sincos`` in pure ``jax.numpy``.

Why
---
XLA's CPU backend evaluates float64 ``sin``/``cos`` element by element through a scalar routine
(about 15 ns per element and function on the 2-core machines this project runs on), which dominates
batched simulations of mechanisms whose equations of motion are full of ``sin(q)``/``cos(q)``. The
functions here use only element-wise arithmetic, comparisons and ``select`` (no gathers, no
``lax.cond``, no integer tables), so XLA vectorises them.

Performance (measured on this project's 2-core x86 machines; ``benchmarks/fastmath.py``)
------------------------------------------------------------------------------------------
* Large arrays: ``sincos`` about 5 ns per element against about 30 ns for ``jnp.sin`` + ``jnp.cos``
  (5-6x); ``sin`` alone about 3 ns against 15 ns.
* Whole simulations (``jaxlag.simulate(..., fast_math=True)``, whose scalarized vector field calls
  these functions through ``jaxlag.scalarize.FAST_TRIG``): faster for ``vmap``-ed batches, where
  XLA's own float64 sin/cos are per-lane calls of libm's scalar ``sincos`` inside otherwise
  vectorised loops (seen in the object code), and no faster for a single trajectory, where every
  ``sin`` is a scalar and the ~30 ns latency of this dependent chain is what XLA's scalar routine
  costs too. Measured, cart-pendulum, 1000 RK4 steps, per-trajectory parameters, CPU time in one
  process: 1.6-1.7x the default at B = 1024 and 4096 (with the scalar-state loop and 512-bit vectors
  that ``fast_math=True`` also selects), 0.93-1.13x for one trajectory. Use it for batched work.

Algorithm
---------
* Range reduction by pi/2, Cody-Waite style with the four-part split of fdlibm's
  ``__ieee754_rem_pio2``: ``n = round(x * 2/pi)``, then ``x - n*P1 - n*P2 - n*P3 - n*P3t`` with
  ``P1, P2, P3`` holding 33 bits of pi/2 each (so the products ``n*Pi`` are exact while
  ``|n| < 2**20``) and ``P3t`` the next 53 bits. The subtractions are exact Fast2Sum steps (see
  :func:`_reduce` for why they are exact here) and keep the reduced argument as an unevaluated
  double-double ``r_hi + r_lo`` with ~150 bits of pi/2, enough for the worst cancellation next to
  multiples of pi/2 in this range. No step relies on FMA contraction, but none is hurt by it.
* On ``[-pi/4, pi/4]`` the minimax polynomials of fdlibm/FreeBSD ``__kernel_sin`` (degree 13) and
  ``__kernel_cos`` (degree 14), including their first-order correction for ``r_lo``.
* The quadrant ``n mod 4`` is computed in floating point; sin/cos are swapped with ``jnp.where`` on
  odd quadrants and the sign is applied by an exact *division* by ``+-1``. The division is a
  deliberate fusion barrier: XLA duplicates chains of cheap element-wise ops into every consumer
  fusion (each broadcast, concatenate and derivative term that reads ``sin(q)``), which made whole
  simulations 3-5x slower than with ``jnp.sin``; ending the chain with an op XLA classes as
  expensive stops that, at no measurable cost on arrays.

Accuracy (float64)
------------------
* ``|x| <= FAST_MAX = 2**20 * pi/2`` (about 1.647e6): max error below 1 ulp (measured against
  mpmath; see ``tests/test_fastmath.py``), including arguments next to multiples of pi/2, where the
  result is tiny and a naive reduction loses every digit.
* ``FAST_MAX < |x| < NAN_FROM = 2**50`` (about 1.1e15): degraded, results within ``[-1, 1]``. The
  products ``n*Pi`` are no longer exact; the guaranteed absolute error is ``~|x| * 2**-53``. Where
  XLA/LLVM contract ``x - n*P1`` into an FMA (x86 with FMA, as on this project's machines) it is
  much smaller: measured ``<= 1.2e-16`` up to 1e10, ``3e-14`` up to 1e13, ``4e-12`` up to 2**50.
* ``|x| >= 2**50``: nan (the error would reach ~0.06; at 2**53 no phase information is left).
  Use ``jnp.sin``/``jnp.cos`` if you need these arguments. (A ``jnp.where`` fallback to ``jnp.sin``
  is deliberately *not* built in: ``where`` evaluates both branches, so it would cost as much as the
  slow ``jnp.sin`` it is meant to replace.)
* Special values follow IEEE: ``sin(±0) = ±0``, ``sin(tiny) = tiny`` (exact for ``|x| < 2**-26``),
  ``cos(0) = 1``, ``sin/cos(±inf) = nan``, ``sin/cos(nan) = nan``.

dtypes
------
Only float64 takes the fast path. Any other dtype (float32, float16, bfloat16, complex, integer
inputs) is passed to ``jnp.sin``/``jnp.cos`` unchanged, so the functions are drop-in replacements;
an explicit ``accuracy=`` request (as in :func:`jax.lax.sin`) goes to ``jax.lax.sin``/``cos``. This is
the one guard of the fast path; the scalarizer's fast-trig rules defer to it.
Float64 requires ``jax_enable_x64`` (which importing :mod:`jaxlag` switches on).

Derivatives
-----------
Each function is a :func:`jax.custom_jvp` whose rule uses the fast functions again
(``d sin = cos dx``, ``d cos = -sin dx``, ``d sincos = (cos dx, -sin dx)``). Forward mode, reverse mode
and any order of derivatives are therefore the exact derivatives of sin/cos, computed fast; the
polynomial is never differentiated. Everything works under ``jit``, ``vmap``, ``grad``, ``jacfwd``,
``jacrev`` and ``hessian``.

Example
-------
>>> import jax, jax.numpy as jnp
>>> jax.config.update("jax_enable_x64", True)
>>> from jaxlag import fastmath
>>> s, c = fastmath.sincos(jnp.linspace(0.0, 1.0, 3))
>>> bool(jnp.allclose(s, jnp.sin(jnp.linspace(0.0, 1.0, 3)), rtol=1e-15, atol=0))
True
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sin", "cos", "sincos", "FAST_MAX", "NAN_FROM"]

# --- constants (exact binary values, as in fdlibm e_rem_pio2.c / k_sin.c / k_cos.c) ----------------
_INV_PIO2 = float.fromhex("0x1.45f306dc9c883p-1")  # 2/pi rounded
_PIO2_1 = float.fromhex("0x1.921fb54400000p+0")  # first 33 bits of pi/2
_PIO2_2 = float.fromhex("0x1.0b4611a600000p-34")  # second 33 bits of pi/2
_PIO2_3 = float.fromhex("0x1.3198a2e000000p-69")  # third 33 bits of pi/2
_PIO2_3T = float.fromhex("0x1.b839a252049c1p-104")  # pi/2 - (P1 + P2 + P3), rounded

#: Largest ``|x|`` for which the reduction is exact and the error below 1 ulp.
FAST_MAX = float((2**20) * (math.pi / 2))

#: From this ``|x|`` (2**50, about 1.13e15) on the results are nan: the absolute error of the
#: reduction would reach ~0.06 (at 2**53 every double is an even integer and no phase is left).
#: Below it the reduced argument stays within ~0.86 of 0, where the kernels stay within [-1, 1].
NAN_FROM = _NAN_FROM = 2.0**50

_TINY = 2.0**-26  # |x| below this, sin(x) rounds to x

# __kernel_sin: sin(x) ~ x + S1 x^3 + ... + S6 x^13 on [-pi/4, pi/4], |error| < 2**-58
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
# __kernel_cos: cos(x) ~ 1 - x^2/2 + C1 x^4 + ... + C6 x^14 on [-pi/4, pi/4], |error| < 2**-58
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


def _fast_two_sum(a, b):
    """``a + b = s + e`` exactly when ``exponent(a) >= exponent(b)`` or ``a + b`` is exact (Dekker)."""
    s = a + b
    e = b - (s - a)
    return s, e


def _reduce(x):
    """``x = n*pi/2 + (r_hi + r_lo)`` with ``|r_hi + r_lo| <~ pi/4``; returns (n, r_hi, r_lo).

    Exactness for ``|n| < 2**20``: ``n*P1``, ``n*P2``, ``n*P3`` are exact (33-bit constants), and
    ``a = x - n*P1`` is exact (Sterbenz). The two Fast2Sum steps are exact: either the larger operand
    comes first, or the difference is exactly representable (both operands lie on the grid
    ``2**-65 Z`` resp. ``2**-96 Z`` and the difference is below ``2**53`` grid units); see
    ``tests/test_fastmath.py`` for the adversarial arguments (nearest doubles to ``k*pi/2``). The
    tail ``t`` is far below ``ulp(s)``, so the last step is a plain Fast2Sum.
    """
    n = jnp.round(x * _INV_PIO2)  # (x = -0.0 gives r = +0.0; sin's tiny-argument branch fixes it)
    a = x - n * _PIO2_1
    s, e1 = _fast_two_sum(a, -(n * _PIO2_2))
    s, e2 = _fast_two_sum(s, -(n * _PIO2_3))
    t = (e1 - n * _PIO2_3T) + e2  # e1 - n*P3t is off the critical path
    return (n, *_fast_two_sum(s, t))


def _kernel_sin(x, y):
    """sin(x + y) for |x| <= ~pi/4, |y| <= ulp(x)/2 (FreeBSD k_sin.c, iy = 1)."""
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


def _kernel_cos(x, y):
    """cos(x + y) for |x| <= ~pi/4, |y| <= ulp(x)/2 (FreeBSD k_cos.c)."""
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


def _sincos_impl(x):
    """Branch-free float64 (sin x, cos x); see the module docstring for the accuracy."""
    n, r_hi, r_lo = _reduce(x)
    ks = _kernel_sin(r_hi, r_lo)
    kc = _kernel_cos(r_hi, r_lo)
    q = n - 4.0 * jnp.floor(n * 0.25)  # n mod 4 in {0, 1, 2, 3}, exact in floating point
    odd = (q == 1.0) | (q == 3.0)
    # Quadrant signs, and nan where the phase is lost (|x| >= 2**50), applied by a *division* by
    # +-1 (or nan), which is exact. The division is deliberate: it ends the chain with an operation
    # that XLA classes as expensive, so XLA's fusion passes do not duplicate the whole ~60-op chain
    # into every consumer (a broadcast, a concatenate, each user of a derivative term), which they
    # do for chains of cheap ops and which made whole simulations several times slower.
    hopeless = jnp.abs(x) >= _NAN_FROM
    sign_s = jnp.where(hopeless, jnp.nan, jnp.where(q >= 2.0, -1.0, 1.0))
    sign_c = jnp.where(hopeless, jnp.nan, jnp.where((q == 1.0) | (q == 2.0), -1.0, 1.0))
    s = jnp.where(odd, kc, ks) / sign_s
    c = jnp.where(odd, ks, kc) / sign_c
    # tiny (and +-0, subnormal) arguments: sin x = x, correctly rounded and sign-preserving. This
    # comes after the division, which XLA's CPU runtime would flush to zero for subnormals; a
    # trailing select is cheap to duplicate. (cos needs no special case: the kernel gives 1.)
    s = jnp.where(jnp.abs(x) < _TINY, x, s)
    return s, c


# --- custom_jvp wrappers: derivatives use the fast functions again --------------------------------
@jax.custom_jvp
def _sincos64(x):
    return _sincos_impl(x)


@_sincos64.defjvp
def _sincos64_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = _sincos64(x)
    return (s, c), (c * t, -(s * t))


@jax.custom_jvp
def _sin64(x):
    return _sincos_impl(x)[0]


@_sin64.defjvp
def _sin64_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = _sincos64(x)
    return s, c * t


@jax.custom_jvp
def _cos64(x):
    return _sincos_impl(x)[1]


@_cos64.defjvp
def _cos64_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = _sincos64(x)
    return c, -(s * t)


# jit-wrapped entry points: eager calls compile one kernel instead of dispatching ~40 small ops;
# under an outer jit the nested call is inlined by XLA and fuses with its neighbours.
_sin64_jit = jax.jit(_sin64)
_cos64_jit = jax.jit(_cos64)
_sincos64_jit = jax.jit(_sincos64)


def _is_f64(x) -> bool:
    return np.dtype(x.dtype) == np.float64


def _fast(x, accuracy) -> bool:
    """The one guard of the fast path: float64 and no explicit ``accuracy`` request."""
    return accuracy is None and _is_f64(x)


def sin(x, accuracy=None):
    """Fast float64 ``sin``; other dtypes go to :func:`jax.numpy.sin`. See the module docstring.

    ``accuracy`` (as in :func:`jax.lax.sin`): when given, ``jax.lax.sin(x, accuracy=accuracy)`` is used.
    """
    x = jnp.asarray(x)
    if _fast(x, accuracy):
        return _sin64_jit(x)
    return jnp.sin(x) if accuracy is None else jax.lax.sin(x, accuracy=accuracy)


def cos(x, accuracy=None):
    """Fast float64 ``cos``; other dtypes go to :func:`jax.numpy.cos`. See the module docstring.

    ``accuracy`` (as in :func:`jax.lax.cos`): when given, ``jax.lax.cos(x, accuracy=accuracy)`` is used.
    """
    x = jnp.asarray(x)
    if _fast(x, accuracy):
        return _cos64_jit(x)
    return jnp.cos(x) if accuracy is None else jax.lax.cos(x, accuracy=accuracy)


def sincos(x):
    """``(sin(x), cos(x))`` sharing one range reduction; float64 fast path, else ``jnp``."""
    x = jnp.asarray(x)
    if _is_f64(x):
        return _sincos64_jit(x)
    return jnp.sin(x), jnp.cos(x)
