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
  index bookkeeping — no operation at all in the output program;
* ``dot_general`` and reductions become explicit sums of scalar products;
* nested ``jit``/``closed_call``/``checkpoint`` bodies are inlined;
* every scalar operation is folded when its operands are constants or identities (``x·0``, ``x·1``,
  ``x+0``, …) and shared when the same primitive was already applied to the same operands (common
  subexpressions: the autodiff EOM evaluates ``sin θ`` once per mass-matrix entry and Jacobian term);
* anything else (``scan``, ``cond``, ``while``, gathers with traced indices, and ``custom_jvp_call`` /
  ``custom_vjp_call``, whose custom derivative rules must be kept) falls back to the original
  primitive on re-assembled arrays, so the result and its derivatives are always correct.

The output program is mathematically identical (same primitives, same order of scalar operations up
to the summation order of small dot products) and is itself jit-, vmap-, grad- and jacfwd-able. Under
``vmap`` every scalar becomes a ``(B,)`` array: a struct-of-arrays layout by construction.

Optional ``rules`` override how a primitive is evaluated on scalars (``jaxlag.fastmath`` uses this for
a vectorisable float64 sin/cos).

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
import numpy as np
from jax.extend import core as jcore

from .objarray import find_subjaxpr, structural

__all__ = ["scalarize", "ELEMENTWISE", "FAST_TRIG"]

ELEMENTWISE = frozenset("""
abs acos acosh add add_any and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type copy cos cosh
div eq exp exp2 expm1 floor ge gt integer_pow is_finite le log log1p logistic lt max min mul ne neg nextafter not
or pow rem round rsqrt select_n sign sin sinh sqrt square sub tan tanh xor erf erfc erf_inv lgamma digamma
""".split())

# Calls whose bodies are inlined. custom_jvp_call / custom_vjp_call are deliberately NOT inlined: their
# custom derivative rules must survive (jnp.sinc, relu at 0, ...), so they take the exact fallback.
_CALLS = ("pjit", "jit", "closed_call", "core_call", "remat", "remat2", "checkpoint")


def _obj(x) -> np.ndarray:
    """An object array of scalars from a JAX/NumPy array (shape preserved)."""
    shape = np.shape(x)
    out = np.empty(shape, dtype=object)
    if isinstance(x, jax.core.Tracer) or isinstance(x, jax.Array):
        for idx in np.ndindex(*shape):
            out[idx] = x[idx]
    else:
        arr = np.asarray(x)
        for idx in np.ndindex(*shape):
            out[idx] = arr[idx]
    return out


def _arr(a: np.ndarray, dtype):
    """Re-assemble an object array of scalars into one JAX array."""
    if not isinstance(a, np.ndarray):           # a bare element (e.g. a folded constant) is a 0-d array
        box = np.empty((), dtype=object)
        box[()] = a
        a = box
    if a.shape == ():
        return jnp.asarray(a[()], dtype=dtype)
    if a.size == 0:
        return jnp.zeros(a.shape, dtype=dtype)
    flat = [jnp.asarray(e, dtype=dtype) for e in a.ravel()]
    return jnp.reshape(jnp.stack(flat), a.shape)


def _scalar(x, dtype):
    if isinstance(x, jax.core.Tracer) or isinstance(x, jax.Array):
        return x if x.dtype == dtype else jax.lax.convert_element_type(x, dtype)
    return jnp.asarray(x, dtype=dtype)


_NOFOLD = object()

_NP_UNARY = {"neg": np.negative, "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
             "sqrt": np.sqrt, "abs": np.abs, "sign": np.sign, "square": np.square, "not": np.logical_not,
             "tanh": np.tanh, "sinh": np.sinh, "cosh": np.cosh, "log1p": np.log1p, "expm1": np.expm1,
             "copy": lambda x: x}
_NP_BINARY = {"add": np.add, "add_any": np.add, "sub": np.subtract, "mul": np.multiply, "div": np.divide,
              "max": np.maximum, "min": np.minimum, "pow": np.power, "atan2": np.arctan2, "eq": np.equal,
              "ne": np.not_equal, "lt": np.less, "le": np.less_equal, "gt": np.greater, "ge": np.greater_equal,
              "and": np.logical_and, "or": np.logical_or}


def _is_const(x) -> bool:
    return not isinstance(x, jax.core.Tracer | jax.Array)


def _fold(name, xs, params, dtype):
    """Constant folding and identities (x*0, x*1, x+0, ...) on scalars; ``_NOFOLD`` if none applies.

    ``x*0 -> 0`` drops IEEE NaN propagation through that product only; a non-finite state still
    propagates through every other term of the equations of motion.
    """
    consts = [_is_const(x) for x in xs]
    if all(consts):
        with np.errstate(all="ignore"):
            if name in _NP_UNARY and len(xs) == 1:
                return np.asarray(_NP_UNARY[name](np.asarray(xs[0])), dtype=dtype)[()]
            if name in _NP_BINARY and len(xs) == 2:
                return np.asarray(_NP_BINARY[name](np.asarray(xs[0]), np.asarray(xs[1])), dtype=dtype)[()]
            if name == "integer_pow":
                return np.asarray(np.asarray(xs[0]) ** params["y"], dtype=dtype)[()]
            if name == "convert_element_type":
                return np.asarray(xs[0], dtype=params["new_dtype"])[()]
            if name == "select_n":
                return np.asarray(xs[1 + int(xs[0])], dtype=dtype)[()]
        return _NOFOLD
    if name == "select_n" and consts[0]:
        return xs[1 + int(xs[0])]
    if len(xs) != 2 and name != "integer_pow":
        return _NOFOLD
    if name == "integer_pow":
        if params["y"] == 1:
            return xs[0]
        return _NOFOLD
    a, b = xs
    ca, cb = consts

    def val(x):
        return float(np.asarray(x)) if np.asarray(x).dtype.kind in "fiub" else None

    if name == "mul":
        for c, other, is_c in ((a, b, ca), (b, a, cb)):
            if is_c:
                v = val(c)
                if v == 0.0:
                    return np.asarray(0, dtype=dtype)[()]
                if v == 1.0:
                    return other
    elif name in ("add", "add_any"):
        if ca and val(a) == 0.0:
            return b
        if cb and val(b) == 0.0:
            return a
    elif name == "sub":
        if cb and val(b) == 0.0:
            return a
    elif name == "div":
        if cb and val(b) == 1.0:
            return a
        if ca and val(a) == 0.0:
            return np.asarray(0, dtype=dtype)[()]
    return _NOFOLD


@functools.cache
def _binary_prims():
    """``add``/``mul`` primitives with the parameters ``jax.lax`` binds them with (traced once, on first use)."""
    eqns = jax.make_jaxpr(lambda x, y: (x + y, x * y))(1.0, 2.0).eqns
    return {e.primitive.name: (e.primitive, dict(e.params)) for e in eqns}


class _Builder:
    """Applies element-wise primitives to scalars with constant folding (:func:`_fold`) and common
    subexpression elimination: one output equation per distinct ``(primitive, params, operands)``.

    The autodiff equations of motion repeat themselves (``sin θ`` once per mass-matrix entry and
    per Jacobian term, products with structural zeros and ones from ``dot_general``\\ s of Hessians);
    folding and sharing them here shrinks the scalar program the integrator repeats at every stage."""

    _COMMUTATIVE = frozenset({"add", "add_any", "mul", "max", "min", "eq", "ne", "and", "or"})

    def __init__(self, rules, simplify: bool = True):
        self.rules = rules
        self.memo: dict | None = {} if simplify else None      # None: no sharing, plain contractions

    def contractions(self):
        """``add``/``mul`` for :func:`jaxlag.objarray.structural` (plain operators without ``simplify``)."""
        return {"add": self.binary("add"), "mul": self.binary("mul")} if self.memo is not None else {}

    @staticmethod
    def _key(x):
        if _is_const(x):
            a = np.asarray(x)
            return ("c", a.dtype.str, a.tobytes())
        return ("t", id(x))

    def apply(self, prim, raw, params, dtypes, out_dt):
        name = prim.name
        folded = _fold(name, raw, params, out_dt)
        if folded is not _NOFOLD:
            return folded
        try:
            pkey = tuple(sorted(params.items()))
            hash(pkey)
        except TypeError:
            pkey = None
        key = None
        if pkey is not None and self.memo is not None:
            ops = [self._key(x) for x in raw]
            if name in self._COMMUTATIVE and len(ops) == 2:
                ops = sorted(ops)
            key = (name, pkey, tuple(ops), str(out_dt))
            hit = self.memo.get(key)
            if hit is not None:
                return hit[0]
        xs = [_scalar(x, dt) for x, dt in zip(raw, dtypes, strict=True)]
        fn = self.rules.get(name)
        out = fn(*xs, **params) if fn is not None else prim.bind(*xs, **params)
        if key is not None:
            self.memo[key] = (out, raw)          # keep the operands alive: their ids are in the key
        return out

    def binary(self, name):
        """The folded, shared binary ``name`` (``add``/``mul``) for the structural contractions
        (``dot_general``, reductions), bound with the parameters ``jax.lax`` itself uses."""
        prim, params = _binary_prims()[name]

        def f(x, y):
            dts = [np.asarray(v).dtype if _is_const(v) else v.dtype for v in (x, y)]
            out_dt = next((v.dtype for v in (x, y) if not _is_const(v)), np.result_type(*dts))
            return self.apply(prim, [x, y], params, [out_dt, out_dt], out_dt)
        return f


def _eval(jaxpr, consts, args, builder: _Builder):
    env: dict = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _obj(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = _obj(c)
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        ins = [read(v) for v in eqn.invars]
        out_avals = [v.aval for v in eqn.outvars]
        outs = None
        if name in ELEMENTWISE and all(getattr(v.aval, "shape", None) in (out_avals[0].shape, ())
                                       for v in eqn.invars):
            dtypes = [v.aval.dtype for v in eqn.invars]
            shape = out_avals[0].shape
            res = np.empty(shape, dtype=object)
            out_dt = out_avals[0].dtype
            for idx in np.ndindex(*shape):
                raw = [a[idx] if a.ndim else a[()] for a in ins]
                res[idx] = builder.apply(eqn.primitive, raw, eqn.params, dtypes, out_dt)
            outs = [res]
        elif name in _CALLS and find_subjaxpr(eqn.params) is not None:
            sub, sub_consts = find_subjaxpr(eqn.params)
            outs = _eval(sub, sub_consts, ins, builder)
        else:
            outs = structural(name, ins, eqn.params, out_avals, fmax=jnp.maximum, fmin=jnp.minimum,
                              **builder.contractions())
        if outs is None:
            # fallback: the original primitive on re-assembled arrays
            arrs = [_arr(a, v.aval.dtype) for a, v in zip(ins, eqn.invars, strict=True)]
            # bind parameters, not jaxpr parameters (custom_jvp_call gets its functions back, as in eval_jaxpr)
            res = eqn.primitive.bind(*arrs, **eqn.primitive.get_bind_params(eqn.params))
            res = res if eqn.primitive.multiple_results else [res]
            outs = [_obj(r) for r in res]
        for v, o in zip(eqn.outvars, outs, strict=True):
            if not isinstance(v, jcore.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _fast_sin(x, **_):
    from . import fastmath

    return fastmath.sin(x)


def _fast_cos(x, **_):
    from . import fastmath

    return fastmath.cos(x)


#: Rules replacing float64 sin/cos by :mod:`jaxlag.fastmath` (≤ 1 ulp, vectorisable). Measured: faster
#: for batched simulations (vmap), slower for a single trajectory, where each call is a scalar.
FAST_TRIG = {"sin": _fast_sin, "cos": _fast_cos}


def _dead_code_removed(closed):
    """``closed`` without the equations whose results nothing uses (and that have no effects). The
    scalar translation of an autodiff program keeps every primal it computed on the way: for the
    cart-pendulum's vector field, the Lagrangian's value and the like were 56 of 160 equations, traced
    again at every replay and lowered at every site."""
    jaxpr = closed.jaxpr
    live = {v for v in jaxpr.outvars if not isinstance(v, jcore.Literal)}
    kept = []
    for eqn in reversed(jaxpr.eqns):
        if eqn.effects or any(v in live for v in eqn.outvars if not isinstance(v, jcore.DropVar)):
            kept.append(eqn)
            live.update(v for v in eqn.invars if not isinstance(v, jcore.Literal))
    if len(kept) == len(jaxpr.eqns):
        return closed
    return jcore.ClosedJaxpr(jaxpr.replace(eqns=kept[::-1]), closed.consts)


def scalarize(fun: Callable, rules: Mapping[str, Callable] | None = None, *, simplify: bool = True) -> Callable:
    """Return a function equal to ``fun`` whose program is scalar element-wise arithmetic.

    The scalarized program is built once per argument signature (tree structure, shapes, dtypes) and
    cached on the returned function; later calls with the same signature replay the cached jaxpr,
    inlined into the caller's trace (no call boundary, so XLA still fuses across it).

    ``simplify`` (default) folds the products and sums of ``dot_general`` and the reductions like every
    other element-wise operation, and shares repeated subexpressions (:class:`_Builder`). Measured on
    the cart-pendulum: 322 → 163 scalar equations, the fit's compile 3.3 → 2.3 s and its run 20 → 17 ms.
    ``simplify=False`` is the plain element-by-element translation (folding element-wise primitives
    only), kept for comparison.
    """
    rules = dict(rules or {})
    cache: dict = {}

    def build(flat, tree):
        closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)),
                                           return_shape=True)(*flat)
        leaves, out_tree = jax.tree_util.tree_flatten(out_shape)

        def scalar_program(*fl):
            outs = _eval(closed.jaxpr, closed.consts, [_obj(x) for x in fl], _Builder(rules, simplify))
            return [_arr(o, s.dtype) for o, s in zip(outs, leaves, strict=True)]

        program = _dead_code_removed(jax.make_jaxpr(scalar_program)(*flat))
        return program, out_tree

    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        flat = [jnp.asarray(x) for x in flat]
        key = (tree, tuple((x.shape, x.dtype, getattr(x, "weak_type", False)) for x in flat))
        hit = cache.get(key)
        if hit is None:
            avals = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in flat]
            hit = cache[key] = build(avals, tree)
        program, out_tree = hit
        outs = jax.core.eval_jaxpr(program.jaxpr, program.consts, *flat)
        return jax.tree_util.tree_unflatten(out_tree, outs)

    return wrapped
