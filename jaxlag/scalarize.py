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

from collections.abc import Callable, Mapping
from functools import reduce

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

__all__ = ["scalarize", "scalarize_objects", "ELEMENTWISE", "FAST_TRIG"]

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


def _find_subjaxpr(params):
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        if key in params:
            j = params[key]
            if isinstance(j, jcore.ClosedJaxpr):
                return j.jaxpr, j.consts
            if isinstance(j, jcore.Jaxpr):
                return j, ()
    return None


def _dot_general(a, b, dimension_numbers, **_):
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [i for i in range(a.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(b.ndim) if i not in rc and i not in rb]
    A = np.transpose(a, list(lb) + lf + list(lc))
    Bm = np.transpose(b, list(rb) + list(rc) + rf)
    bs = [a.shape[i] for i in lb]
    nb = int(np.prod(bs)) if bs else 1
    fa = [a.shape[i] for i in lf]
    fb = [b.shape[i] for i in rf]
    nc = int(np.prod([a.shape[i] for i in lc])) if lc else 1
    A = A.reshape(nb, int(np.prod(fa)) if fa else 1, nc)
    Bm = Bm.reshape(nb, nc, int(np.prod(fb)) if fb else 1)
    out = np.empty((nb, A.shape[1], Bm.shape[2]), dtype=object)
    for i in range(nb):
        for j in range(A.shape[1]):
            for k in range(Bm.shape[2]):
                terms = [A[i, j, c] * Bm[i, c, k] for c in range(nc)]
                out[i, j, k] = reduce(lambda x, y: x + y, terms) if terms else 0.0
    return out.reshape(tuple(bs) + tuple(fa) + tuple(fb))


def _pad(x, padval, padding_config):
    for axis, (lo, hi, interior) in enumerate(padding_config):
        n = x.shape[axis]
        if interior > 0 and n > 1:
            size = n + (n - 1) * interior
            shape = list(x.shape)
            shape[axis] = size
            y = np.empty(shape, dtype=object)
            y[...] = padval
            idx = [slice(None)] * x.ndim
            idx[axis] = slice(0, size, interior + 1)
            y[tuple(idx)] = x
            x = y
        for amount, at_start in ((lo, True), (hi, False)):
            if amount > 0:
                shape = list(x.shape)
                shape[axis] = amount
                block = np.empty(shape, dtype=object)
                block[...] = padval
                x = np.concatenate([block, x] if at_start else [x, block], axis=axis)
            elif amount < 0:
                idx = [slice(None)] * x.ndim
                idx[axis] = slice(-amount, None) if at_start else slice(0, x.shape[axis] + amount)
                x = x[tuple(idx)]
    return x


def _reduce(x, axes, op):
    axes = tuple(axes)
    if not axes:
        return x
    moved = np.moveaxis(x, axes, tuple(range(x.ndim - len(axes), x.ndim)))
    keep = moved.shape[: x.ndim - len(axes)]
    flat = moved.reshape(keep + (-1,))
    out = np.empty(keep, dtype=object)
    for idx in np.ndindex(*keep):
        out[idx] = reduce(op, list(flat[idx]))
    return out


def _structural(name, ins, params, out_avals):
    x = ins[0] if ins else None
    if name == "slice":
        strides = params.get("strides") or (1,) * x.ndim
        return [x[tuple(slice(s, l, st) for s, l, st in zip(params["start_indices"], params["limit_indices"],
                                                                 strides, strict=True))]]
    if name == "squeeze":
        return [np.squeeze(x, axis=tuple(params["dimensions"]))]
    if name == "reshape":
        if params.get("dimensions") not in (None, ()):
            return None
        return [np.reshape(x, params["new_sizes"])]
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        tmp = [1] * len(shape)
        for i, d in enumerate(dims):
            tmp[d] = x.shape[i]
        return [np.broadcast_to(np.reshape(x, tmp), shape).copy()]
    if name == "transpose":
        return [np.transpose(x, params["permutation"])]
    if name == "concatenate":
        return [np.concatenate(ins, axis=params["dimension"])]
    if name == "pad":
        return [_pad(x, ins[1][()], params["padding_config"])]
    if name == "rev":
        return [np.flip(x, axis=tuple(params["dimensions"]))]
    if name == "split":
        cuts = np.cumsum(params["sizes"])[:-1]
        return list(np.split(x, cuts, axis=params["axis"]))
    if name == "stack":
        return [np.stack(ins, axis=params.get("axis", 0))]
    if name == "unstack":
        ax = params.get("axis", 0)
        return [np.take(x, i, axis=ax) for i in range(x.shape[ax])]
    if name == "iota":
        aval = out_avals[0]
        vals = np.broadcast_to(
            np.reshape(np.arange(aval.shape[params["dimension"]]),
                       [-1 if i == params["dimension"] else 1 for i in range(len(aval.shape))]), aval.shape)
        return [_obj(vals.astype(aval.dtype))]
    if name == "dot_general":
        return [_dot_general(ins[0], ins[1], params["dimension_numbers"])]
    if name == "reduce_sum":
        return [_reduce(x, params["axes"], lambda a, b: a + b)]
    if name == "reduce_max":
        return [_reduce(x, params["axes"], jnp.maximum)]
    if name == "reduce_min":
        return [_reduce(x, params["axes"], jnp.minimum)]
    if name == "reduce_prod":
        return [_reduce(x, params["axes"], lambda a, b: a * b)]
    return None


def _eval(jaxpr, consts, args, rules):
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
            fn = rules.get(name)
            shape = out_avals[0].shape
            res = np.empty(shape, dtype=object)
            out_dt = out_avals[0].dtype
            for idx in np.ndindex(*shape):
                raw = [a[idx] if a.ndim else a[()] for a in ins]
                folded = _fold(name, raw, eqn.params, out_dt)
                if folded is not _NOFOLD:
                    res[idx] = folded
                    continue
                xs = [_scalar(x, dt) for x, dt in zip(raw, dtypes, strict=True)]
                res[idx] = fn(*xs, **eqn.params) if fn is not None else eqn.primitive.bind(*xs, **eqn.params)
            outs = [res]
        elif name in _CALLS and _find_subjaxpr(eqn.params) is not None:
            sub, sub_consts = _find_subjaxpr(eqn.params)
            outs = _eval(sub, sub_consts, ins, rules)
        else:
            outs = _structural(name, ins, eqn.params, out_avals)
        if outs is None:
            # fallback: the original primitive on re-assembled arrays
            arrs = [_arr(a, v.aval.dtype) for a, v in zip(ins, eqn.invars, strict=True)]
            res = eqn.primitive.bind(*arrs, **eqn.params)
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


def scalarize(fun: Callable, rules: Mapping[str, Callable] | None = None) -> Callable:
    """Return a function equal to ``fun`` whose program is scalar element-wise arithmetic."""
    rules = dict(rules or {})

    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        flat = [jnp.asarray(x) for x in flat]
        closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)),
                                           return_shape=True)(*flat)
        outs = _eval(closed.jaxpr, closed.consts, [_obj(x) for x in flat], rules)
        leaves, out_tree = jax.tree_util.tree_flatten(out_shape)
        return jax.tree_util.tree_unflatten(
            out_tree, [_arr(o, s.dtype) for o, s in zip(outs, leaves, strict=True)])

    return wrapped


def scalarize_objects(fun: Callable, rules: Mapping[str, Callable] | None = None) -> Callable:
    """Like :func:`scalarize`, but arguments and results are NumPy object arrays of JAX scalars.

    Leaves given as object arrays are used as they are (no slicing); other leaves are split into
    scalars. Results are returned as object arrays, so a caller that keeps its state as scalars (an
    integrator carrying a tuple of state components) never stacks or slices.
    """
    rules = dict(rules or {})

    def aval(x):
        if isinstance(x, np.ndarray) and x.dtype == object:
            el = next((e for e in x.ravel() if not _is_const(e)), None)
            dt = el.dtype if el is not None else jnp.result_type(float)
            return jax.ShapeDtypeStruct(x.shape, dt)
        x = jnp.asarray(x)
        return jax.ShapeDtypeStruct(x.shape, x.dtype)

    def wrapped(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        avals = [aval(x) for x in flat]
        closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)),
                                           return_shape=True)(*avals)
        ins = [x if isinstance(x, np.ndarray) and x.dtype == object else _obj(jnp.asarray(x)) for x in flat]
        outs = _eval(closed.jaxpr, closed.consts, ins, rules)
        _, out_tree = jax.tree_util.tree_flatten(out_shape)
        return jax.tree_util.tree_unflatten(out_tree, outs)

    return wrapped
