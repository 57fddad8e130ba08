"""The scalarizer's target: array values as object arrays of JAX scalars, element-wise primitives bound
scalar by scalar with constant folding and shared subexpressions (:class:`ScalarTarget`).

Per-primitive rules: every element-wise primitive is bound with its own ``bind`` (or with the rule
given for its name, e.g. :data:`~jaxlag._jaxpr.fast_trig.FAST_TRIG`), after :func:`_fold` (constants
and identities, with the NumPy tables ``_NP_UNARY``/``_NP_BINARY``); structural and movement primitives
are the shared object-array rules; calls are inlined by the core.

Custom derivatives are *kept*: a ``custom_jvp_call``/``custom_vjp_call`` is bound as it is on the
re-assembled arrays, so its custom rule survives. Fallback (any other primitive, or a rule that does
not apply, e.g. a gather with traced indices): the original primitive bound on re-assembled arrays,
exact in values and derivatives.
"""

from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np

from .core import Target, bind_default

__all__ = ["ScalarTarget", "to_objects", "to_array"]


def to_objects(x) -> np.ndarray:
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


def to_array(a: np.ndarray, dtype):
    """Re-assemble an object array of scalars into one JAX array."""
    if not isinstance(a, np.ndarray):  # a bare element (e.g. a folded constant) is a 0-d array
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

_NP_UNARY = {
    "neg": np.negative,
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "exp": np.exp,
    "log": np.log,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "sign": np.sign,
    "square": np.square,
    "not": np.logical_not,
    "tanh": np.tanh,
    "sinh": np.sinh,
    "cosh": np.cosh,
    "log1p": np.log1p,
    "expm1": np.expm1,
    "copy": lambda x: x,
}
_NP_BINARY = {
    "add": np.add,
    "add_any": np.add,
    "sub": np.subtract,
    "mul": np.multiply,
    "div": np.divide,
    "max": np.maximum,
    "min": np.minimum,
    "pow": np.power,
    "atan2": np.arctan2,
    "eq": np.equal,
    "ne": np.not_equal,
    "lt": np.less,
    "le": np.less_equal,
    "gt": np.greater,
    "ge": np.greater_equal,
    "and": np.logical_and,
    "or": np.logical_or,
}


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


class ScalarTarget(Target):
    """Applies element-wise primitives to scalars with constant folding (:func:`_fold`) and common
    subexpression elimination: one output equation per distinct ``(primitive, params, operands)``.

    The autodiff equations of motion repeat themselves (``sin θ`` once per mass-matrix entry and
    per Jacobian term, products with structural zeros and ones from ``dot_general``\\ s of Hessians);
    folding and sharing them here shrinks the scalar program the integrator repeats at every stage."""

    _COMMUTATIVE = frozenset({"add", "add_any", "mul", "max", "min", "eq", "ne", "and", "or"})

    def __init__(self, rules, simplify: bool = True):
        self.rules = rules
        self.memo: dict | None = {} if simplify else None  # None: no sharing, plain contractions
        # the contractions' add/mul: folded and shared, or plain operators without ``simplify``
        self.add = self.binary("add") if simplify else operator.add
        self.mul = self.binary("mul") if simplify else operator.mul
        self.max = jnp.maximum
        self.min = jnp.minimum

    # ------------------------------------------------------------------ the Target interface
    constant = staticmethod(lambda value: to_objects(value))
    is_constant = staticmethod(lambda element: _is_const(element))

    def scalar(self, eqn, xs, in_dtypes, out_dtype):
        return self.apply(eqn.primitive, xs, eqn.params, in_dtypes, out_dtype)

    def custom_derivative(self, eqn, ins):
        """Kept: bound as it is, so the custom rule survives (``jnp.sinc``, ``relu`` at 0, fastmath)."""
        return self.fallback(eqn, ins)

    def fallback(self, eqn, ins):
        """The original primitive on re-assembled arrays."""
        arrs = [to_array(a, v.aval.dtype) for a, v in zip(ins, eqn.invars, strict=True)]
        return [to_objects(r) for r in bind_default(eqn, *arrs)]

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
            self.memo[key] = (out, raw)  # keep the operands alive: their ids are in the key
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
