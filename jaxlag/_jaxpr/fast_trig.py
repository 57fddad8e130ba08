"""The fast-trig rule table: float64 ``sin``/``cos`` evaluated by :mod:`jaxlag.fastmath`.

A scalarizer rule ``rule(*scalars, **params)`` replaces ``primitive.bind`` for one primitive
(:func:`jaxlag.scalarize.scalarize`'s ``rules``). These two defer to :func:`jaxlag.fastmath.sin` /
:func:`jaxlag.fastmath.cos` with the primitive's ``accuracy`` parameter, so the one guard is
fastmath's own: float64 without an explicit ``accuracy=`` request takes the fast path, anything else
is bound as written. The fast functions are ``custom_jvp`` calls whose rules use the fast functions
again, so derivatives are exact and fast; the scalarizer keeps them as calls (``README.md``).
"""

from __future__ import annotations

from .. import fastmath

__all__ = ["FAST_TRIG"]


def _sin(x, accuracy=None):
    return fastmath.sin(x, accuracy=accuracy)


def _cos(x, accuracy=None):
    return fastmath.cos(x, accuracy=accuracy)


#: Rules replacing float64 sin/cos by :mod:`jaxlag.fastmath` (≤ 1 ulp, vectorisable). Measured: faster
#: for batched simulations (vmap), slower for a single trajectory, where each call is a scalar.
FAST_TRIG = {"sin": _sin, "cos": _cos}
