"""The one list of jaxpr primitives the interpreter handles, by class (see ``README.md`` beside this file).

Both targets (the scalarizer and the CasADi translation) handle every primitive of :data:`SUPPORTED` (the
C target of the batched kernels, :mod:`.c`, all but ``erf_inv``, and falls back to XLA there);
``tests/test_jaxpr_conformance.py`` runs each one through both, so a name added here without a test
case fails that test. Everything else takes the target's fallback (``README.md``, "Fallback").
Names are as they appear in the jaxprs of jax 0.10.2.
"""

from __future__ import annotations

__all__ = ["ELEMENTWISE", "STRUCTURAL", "MOVEMENT", "CALLS", "CUSTOM_DERIVATIVE", "SUPPORTED"]

#: One scalar operation per output element (operands of the output's shape or of shape ``()``).
ELEMENTWISE = frozenset(
    """
abs acos acosh add add_any and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type copy cos cosh
div eq erf erf_inv exp exp2 expm1 floor ge gt integer_pow is_finite le log log1p logistic lt max min mul ne neg
not or pow rem round rsqrt select_n sign sin sinh sqrt square sub tan tanh xor
""".split()
)

#: Index bookkeeping on the object arrays (no operation in the output), and the contractions
#: (``dot_general``, ``reduce_*``) as explicit sums/products/max/min of scalars.
STRUCTURAL = frozenset(
    """
slice squeeze reshape broadcast_in_dim transpose concatenate pad rev split stack unstack iota
dot_general reduce_sum reduce_prod reduce_max reduce_min
""".split()
)

#: Pure data movement, resolved by running the primitive on element ids when every index operand is a
#: constant and the data are float64 (otherwise: the fallback).
MOVEMENT = frozenset({"gather", "dynamic_slice", "dynamic_update_slice", "scatter"})

#: Calls whose bodies are inlined (``jax.jit``, ``jax.checkpoint``, ``closed_call``/``call``).
CALLS = frozenset({"jit", "closed_call", "call", "remat2"})

#: Functions with custom derivative rules. The scalarizer *keeps* them (binds the original primitive,
#: so the custom rule survives); the CasADi translation inlines the primal body (CasADi differentiates
#: the primal expression).
CUSTOM_DERIVATIVE = frozenset({"custom_jvp_call", "custom_vjp_call"})

#: Every primitive both targets handle.
SUPPORTED = ELEMENTWISE | STRUCTURAL | MOVEMENT | CALLS | CUSTOM_DERIVATIVE
