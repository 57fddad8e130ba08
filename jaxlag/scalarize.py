"""Scalarize a JAX function: re-express its jaxpr as element-wise operations on scalars.

Why
---
The autodiff equations of motion of a small mechanism are hundreds of tiny array operations on
vectors of length 2–6 (slices, stacks, pads, 2×2 ``dot_general``\\ s from the Hessian and the Jacobians).
XLA on CPU compiles them into dozens of separate kernels per integrator stage, each with a fixed
launch cost, so a generic EOM runs ~100× slower than a hand-written closed form. The closed form is
fast because it is nothing but scalar arithmetic, which XLA fuses into one loop.

:func:`scalarize` gives every user Lagrangian that property. It traces ``fun`` to a jaxpr, then
re-evaluates the jaxpr with every array value held as a NumPy *object array of JAX scalars*:

* element-wise primitives (arithmetic, transcendental functions, comparisons, ``select_n``,
  conversions) are applied scalar by scalar with the primitive's own ``bind``;
* structural primitives (``slice``, ``squeeze``, ``reshape``, ``broadcast_in_dim``, ``transpose``,
  ``concatenate``, ``pad``, ``rev``, ``split``, ``stack``/``unstack``, ``iota``) become free NumPy
  index bookkeeping — no operation at all in the output program, and so do gathers and scatters
  with constant indices;
* ``dot_general`` and reductions become explicit sums of scalar products;
* nested ``jit``/``closed_call``/``checkpoint`` bodies are inlined;
* every scalar operation is folded when its operands are constants or identities (``x·0``, ``x·1``,
  ``x+0``, …) and shared when the same primitive was already applied to the same operands (common
  subexpressions: the autodiff EOM evaluates ``sin θ`` once per mass-matrix entry and Jacobian term);
* ``custom_jvp_call`` / ``custom_vjp_call`` are kept (bound as they are), so their custom derivative
  rules survive;
* anything else (``scan``, ``cond``, ``while``, ``cumsum``, gathers with traced indices, ...) falls back
  to the original primitive on re-assembled arrays, so the result and its derivatives are always correct.

The interpreter is :mod:`jaxlag._jaxpr` (shared with the CasADi translation, :mod:`jaxlag.casadi`); the
primitives handled scalar by scalar are ``jaxlag._jaxpr.SUPPORTED`` (also :data:`ELEMENTWISE` here, the
element-wise ones), and ``jaxlag/_jaxpr/README.md`` gives the invariants.

The output program is mathematically identical (same primitives, same order of scalar operations up
to the summation order of small dot products) and is itself jit-, vmap-, grad- and jacfwd-able. Under
``vmap`` every scalar becomes a ``(B,)`` array: a struct-of-arrays layout by construction.

Optional ``rules`` override how an element-wise primitive is evaluated on scalars: :data:`FAST_TRIG`
evaluates float64 sin/cos with :mod:`jaxlag.fastmath` (vectorisable, ≤ 1 ulp).

Example
-------
>>> import jax, jax.numpy as jnp
>>> from jaxlag.scalarize import scalarize
>>> f = lambda x: jnp.array([[1.0, 2.0], [3.0, 4.0]]) @ jnp.sin(x)
>>> x = jnp.array([0.1, 0.2])
>>> bool(jnp.allclose(scalarize(f)(x), f(x), rtol=1e-15))
True
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from ._jaxpr import ELEMENTWISE, FAST_TRIG
from ._jaxpr.core import dead_code_removed, evaluate
from ._jaxpr.scalar import ScalarTarget, to_array, to_objects

__all__ = ["scalarize", "ELEMENTWISE", "FAST_TRIG"]


def scalarize(fun: Callable, rules: Mapping[str, Callable] | None = None, *, simplify: bool = True) -> Callable:
    """Return a function equal to ``fun`` whose program is scalar element-wise arithmetic.

    The scalarized program is built once per argument signature (tree structure, shapes, dtypes) and
    cached on the returned function; later calls with the same signature replay the cached jaxpr,
    inlined into the caller's trace (no call boundary, so XLA still fuses across it).

    Args:
        fun: a JAX-traceable function of pytrees of arrays.
        rules: element-wise rules by primitive name, ``rule(*scalars, **params)`` in place of
            ``primitive.bind`` (e.g. :data:`FAST_TRIG`); every name must be in :data:`ELEMENTWISE`.
        simplify: (default) fold the products and sums of ``dot_general`` and the reductions like every
            other element-wise operation, and share repeated subexpressions
            (:class:`jaxlag._jaxpr.scalar.ScalarTarget`). Measured on the cart-pendulum: 322 → 163 scalar
            equations, the fit's compile 3.3 → 2.3 s and its run 20 → 17 ms. ``False`` is the plain
            element-by-element translation (folding element-wise primitives only), kept for comparison.

    Returns:
        A function with ``fun``'s signature and outputs (equal to round-off, derivatives included),
        itself jit-, vmap-, grad- and jacfwd-able.

    Raises:
        ValueError: a name in ``rules`` is not an element-wise primitive (it would never be used).
        TypeError: a rule is not callable.

    Example:
        >>> import jax.numpy as jnp
        >>> from jaxlag.scalarize import FAST_TRIG, scalarize
        >>> f = scalarize(lambda x: jnp.sin(x) * x, FAST_TRIG)
        >>> bool(jnp.allclose(f(jnp.array([0.5, 1.0])), jnp.sin(jnp.array([0.5, 1.0])) * jnp.array([0.5, 1.0])))
        True
    """
    unknown = sorted(set(rules or {}) - ELEMENTWISE)
    if unknown:
        raise ValueError(
            f"scalarize: rules for {unknown}, which are not element-wise primitives; rules replace "
            f"the scalar bind of one of {sorted(ELEMENTWISE)}"
        )
    bad = sorted(k for k, v in (rules or {}).items() if not callable(v))
    if bad:
        raise TypeError(f"scalarize: the rules for {bad} are not callable; pass rule(*scalars, **params)")
    rules = dict(rules or {})
    cache: dict = {}

    def build(flat, tree):
        closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)), return_shape=True)(
            *flat
        )
        leaves, out_tree = jax.tree_util.tree_flatten(out_shape)

        def scalar_program(*fl):
            outs = evaluate(closed.jaxpr, closed.consts, [to_objects(x) for x in fl], ScalarTarget(rules, simplify))
            return [to_array(o, s.dtype) for o, s in zip(outs, leaves, strict=True)]

        # the scalar translation of an autodiff program keeps every primal it computed on the way: for the
        # cart-pendulum's vector field, the Lagrangian's value and the like were 56 of 160 equations
        program = dead_code_removed(jax.make_jaxpr(scalar_program)(*flat))
        return program, out_tree

    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        flat = [jnp.asarray(x) for x in flat]
        # the program is built from (shape, dtype) alone (strong types), so weak-typed operands (Python
        # floats, e.g. a system's default parameters) share it: with weak_type in the key a large field
        # was scalarized twice per simulate (the field-size probe, then the call: 2 x 3 s for a 6-DOF arm)
        key = (tree, tuple((x.shape, x.dtype) for x in flat))
        hit = cache.get(key)
        if hit is None:
            avals = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in flat]
            hit = cache[key] = build(avals, tree)
        program, out_tree = hit
        outs = jax.core.eval_jaxpr(program.jaxpr, program.consts, *flat)
        return jax.tree_util.tree_unflatten(out_tree, outs)

    return wrapped


@functools.lru_cache(maxsize=128)
def _host_jaxpr(fun: Callable, tree, avals: tuple):
    """The jaxpr of ``fun`` at these argument shapes, traced once per (function, shapes): a warm
    :func:`evaluate_on_host` of a bound method (``system.mass_matrix``, which ``simulate`` checks at every call)
    only walks it. Functions that are not hashable, or new each call (lambdas), are traced every time."""
    flat = [jax.ShapeDtypeStruct(shape, dtype) for shape, dtype in avals]
    closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)), return_shape=True)(
        *flat
    )
    leaves, out_tree = jax.tree_util.tree_flatten(out_shape)
    return closed, tuple(leaves), out_tree


def evaluate_on_host(fun: Callable, *args):
    """Evaluate ``fun`` on concrete arguments by constant folding, in NumPy, without compiling it.

    The jaxpr of ``fun`` is walked by the scalarizer's interpreter with every array held as an object
    array of NumPy scalars, so every element-wise operation folds to a constant (NumPy's float64
    arithmetic); a primitive without a NumPy fold is applied eagerly by JAX. For a one-off value of a large
    program this is much cheaper than compiling it: the mass matrix of a 6-DOF arm at one state (thousands
    of scalar operations) takes a fraction of a second instead of 3–4 s of XLA compile. The values equal
    the compiled program's to round-off (NumPy's ``sin``/``cos`` may differ from XLA's in the last bit).

    Args:
        fun: a JAX-traceable function of pytrees of arrays.
        *args: concrete arguments (arrays, numbers, pytrees of them); no tracers.

    Returns:
        ``fun(*args)`` with every leaf a NumPy array.

    Raises:
        TypeError: an argument is a JAX tracer (inside ``jit``/``grad``), which has no value to fold.

    Example:
        >>> import jax.numpy as jnp
        >>> from jaxlag.scalarize import evaluate_on_host
        >>> evaluate_on_host(lambda x: jnp.outer(x, x).sum(axis=0), jnp.array([1.0, 2.0])).tolist()
        [3.0, 6.0]
    """
    import numpy as np

    flat, tree = jax.tree_util.tree_flatten(args)
    if any(isinstance(x, jax.core.Tracer) for x in flat):
        raise TypeError("evaluate_on_host: an argument is a JAX tracer; call it on concrete values, outside jit")
    flat = [np.asarray(x) for x in flat]
    avals = tuple((x.shape, x.dtype) for x in flat)
    try:
        hash(fun)
    except TypeError:
        closed, leaves, out_tree = _host_jaxpr.__wrapped__(fun, tree, avals)
    else:
        closed, leaves, out_tree = _host_jaxpr(fun, tree, avals)
    outs = evaluate(closed.jaxpr, closed.consts, [to_objects(x) for x in flat], ScalarTarget({}, simplify=False))
    vals = []
    for o, s in zip(outs, leaves, strict=True):
        box = o if isinstance(o, np.ndarray) else np.asarray(o, dtype=object)
        vals.append(np.asarray([np.asarray(e) for e in box.ravel()], dtype=s.dtype).reshape(s.shape))
    return jax.tree_util.tree_unflatten(out_tree, vals)
