"""The CasADi target: array values as object arrays of ``casadi.SX`` scalars (or Python numbers for
constants), used by :func:`jaxlag.casadi.translate`.

Per-primitive rules: :data:`SCALAR_RULES` maps every element-wise primitive of
:data:`~jaxlag._jaxpr.primitives.ELEMENTWISE` to its CasADi expression ``rule(xs, params, in_dtypes,
out_dtype)``; structural and movement primitives are the shared object-array rules; calls are inlined
by the core, and so are the *primal* bodies of ``custom_jvp_call``/``custom_vjp_call`` (CasADi then
differentiates the primal expression; a custom rule that is not the derivative of its primal is not
reproduced). An equation whose operands are all constants is evaluated by JAX itself (any primitive).

Fallback: :class:`UnsupportedPrimitiveError` naming the primitive, the user function, the calls it is
nested in and its source line.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from .core import CallTrackingTarget, bind_default, location
from .primitives import ELEMENTWISE

__all__ = ["CasadiTarget", "UnsupportedPrimitiveError", "SCALAR_RULES", "const_objects", "is_symbolic", "operand"]


class UnsupportedPrimitiveError(NotImplementedError):
    """A jaxpr primitive that the CasADi translation does not handle.

    Attributes ``primitive`` (its name) and ``function`` (the label of the translated function).
    """

    def __init__(self, message: str, primitive: str, function: str):
        super().__init__(message)
        self.primitive = primitive
        self.function = function


class _Unsupported(Exception):
    """Raised by a scalar rule for operands it cannot express (the target adds the context)."""


def is_symbolic(x) -> bool:
    return isinstance(x, ca.SX)


def operand(x):
    """An operand for a CasADi operation: SX as is, numbers as floats."""
    return x if is_symbolic(x) else float(x)


def const_objects(x) -> np.ndarray:
    """Object array of Python numbers from any array-like constant."""
    arr = np.asarray(x)
    out = np.empty(arr.shape, dtype=object)
    for idx in np.ndindex(*arr.shape):
        out[idx] = arr[idx].item()
    return out


def _all_const(a: np.ndarray) -> bool:
    return not any(is_symbolic(e) for e in a.ravel())


# ---------------------------------------------------------------------- element-wise rules
def _trunc(x):
    return ca.if_else(x >= 0, ca.floor(x), ca.ceil(x))


def _unary(fn: Callable) -> Callable:
    return lambda xs, params, in_dtypes, out_dtype: fn(operand(xs[0]))


def _binary(fn: Callable) -> Callable:
    return lambda xs, params, in_dtypes, out_dtype: fn(operand(xs[0]), operand(xs[1]))


def _div(xs, params, in_dtypes, out_dtype):
    q = operand(xs[0]) / operand(xs[1])
    return _trunc(q) if np.issubdtype(out_dtype, np.integer) else q


def _logical(fn: Callable) -> Callable:
    def rule(xs, params, in_dtypes, out_dtype):
        if np.dtype(out_dtype) != np.bool_:
            raise _Unsupported(" (bitwise operations on integers)")
        return fn(*[operand(v) for v in xs])

    return rule


def _select_n(xs, params, in_dtypes, out_dtype):
    pred, cases = xs[0], xs[1:]
    if not is_symbolic(pred):
        return cases[int(pred)]
    if len(cases) == 2:
        return ca.if_else(pred, operand(cases[1]), operand(cases[0]))
    res = operand(cases[-1])
    for i in range(len(cases) - 2, -1, -1):
        res = ca.if_else(pred == i, operand(cases[i]), res)
    return res


def _convert(xs, params, in_dtypes, out_dtype):
    x, src = xs[0], np.dtype(in_dtypes[0])
    new = np.dtype(params["new_dtype"])
    if new == np.bool_:
        return x != 0
    if np.issubdtype(new, np.complexfloating):
        raise _Unsupported(" (complex numbers)")
    if np.issubdtype(new, np.integer) and not np.issubdtype(src, np.integer) and src != np.bool_:
        return _trunc(x)
    return x


def _integer_pow(xs, params, in_dtypes, out_dtype):
    y, x = int(params["y"]), xs[0]
    if y == 0:
        return ca.SX(1.0)
    if y == 1:
        return x
    if y == 2:
        return x * x
    if y == -1:
        return 1.0 / x
    return ca.constpow(x, float(y))


def _clamp(xs, params, in_dtypes, out_dtype):
    lo, x, hi = (operand(v) for v in xs)
    return ca.fmin(ca.fmax(x, lo), hi)


def _round(xs, params, in_dtypes, out_dtype):
    """``lax.round``: ties away from zero (``rounding_method`` 0) or to even (1), without ``x + 0.5``
    (which rounds 0.49999999999999994 up)."""
    x = operand(xs[0])
    if int(params["rounding_method"]) == 0:
        a = ca.fabs(x)
        fa = ca.floor(a)
        return ca.sign(x) * (fa + (a - fa >= 0.5))
    fl = ca.floor(x)
    frac = x - fl
    up = ca.logic_or(frac > 0.5, ca.logic_and(frac == 0.5, ca.fmod(fl, 2.0) != 0))
    return fl + up


#: The CasADi expression of every element-wise primitive: ``rule(xs, params, in_dtypes, out_dtype)``.
SCALAR_RULES: dict[str, Callable] = {
    **{
        k: _unary(f)
        for k, f in {
            "neg": lambda x: -x,
            "sin": ca.sin,
            "cos": ca.cos,
            "tan": ca.tan,
            "asin": ca.asin,
            "acos": ca.acos,
            "atan": ca.atan,
            "sinh": ca.sinh,
            "cosh": ca.cosh,
            "tanh": ca.tanh,
            "asinh": ca.asinh,
            "acosh": ca.acosh,
            "atanh": ca.atanh,
            "exp": ca.exp,
            "log": ca.log,
            "log1p": ca.log1p,
            "expm1": ca.expm1,
            "sqrt": ca.sqrt,
            "rsqrt": lambda x: 1.0 / ca.sqrt(x),
            "cbrt": lambda x: ca.sign(x) * ca.power(ca.fabs(x), 1.0 / 3.0),
            "exp2": lambda x: ca.exp(x * np.log(2.0)),
            "square": lambda x: x * x,
            "abs": ca.fabs,
            "sign": ca.sign,
            "floor": ca.floor,
            "ceil": ca.ceil,
            "erf": ca.erf,
            "erf_inv": ca.erfinv,
            "logistic": lambda x: 1.0 / (1.0 + ca.exp(-x)),
            "copy": lambda x: x,
            "is_finite": lambda x: ca.fabs(x) < np.inf,
        }.items()
    },
    **{
        k: _binary(f)
        for k, f in {
            "add": lambda a, b: a + b,
            "add_any": lambda a, b: a + b,
            "sub": lambda a, b: a - b,
            "mul": lambda a, b: a * b,
            "pow": ca.power,
            "atan2": ca.atan2,
            "max": ca.fmax,
            "min": ca.fmin,
            "rem": ca.fmod,
            "eq": lambda a, b: a == b,
            "ne": lambda a, b: a != b,
            "lt": lambda a, b: a < b,
            "le": lambda a, b: a <= b,
            "gt": lambda a, b: a > b,
            "ge": lambda a, b: a >= b,
        }.items()
    },
    "div": _div,
    "and": _logical(ca.logic_and),
    "or": _logical(ca.logic_or),
    "not": _logical(ca.logic_not),
    "xor": _logical(lambda a, b: a != b),
    "select_n": _select_n,
    "convert_element_type": _convert,
    "integer_pow": _integer_pow,
    "clamp": _clamp,
    "round": _round,
}
assert set(SCALAR_RULES) == ELEMENTWISE, set(SCALAR_RULES) ^ ELEMENTWISE


# ---------------------------------------------------------------------- the target
def _fmax(a, b):
    if is_symbolic(a) or is_symbolic(b):
        return ca.fmax(operand(a), operand(b))
    return max(a, b)


def _fmin(a, b):
    if is_symbolic(a) or is_symbolic(b):
        return ca.fmin(operand(a), operand(b))
    return min(a, b)


class CasadiTarget(CallTrackingTarget):
    """Translation of one user function, labelled ``label`` in error messages."""

    add = staticmethod(lambda a, b: a + b)
    mul = staticmethod(lambda a, b: a * b)
    max = staticmethod(_fmax)
    min = staticmethod(_fmin)
    constant = staticmethod(const_objects)
    is_constant = staticmethod(lambda e: not is_symbolic(e))

    def __init__(self, label: str):
        super().__init__()
        self.label = label

    def unsupported(self, eqn, why: str = "") -> UnsupportedPrimitiveError:
        name = eqn.primitive.name
        inside = f" (inside {' > '.join(self.path)})" if self.path else ""
        where = next((loc for loc in (location(e) for e in [eqn, *reversed(self.calls)]) if loc), "")
        where = f" at {where}" if where else ""
        msg = (
            f"primitive '{name}' in {self.label}{inside}{where} is not supported by the CasADi translation"
            f"{why}; rewrite it with supported operations (e.g. jnp.where instead of lax.cond, an explicit "
            "sum instead of cumsum); see jaxlag.casadi.SUPPORTED"
        )
        return UnsupportedPrimitiveError(msg, name, self.label)

    def constant_equation(self, eqn, ins):
        """Constants only: JAX evaluates it (any primitive, exact semantics)."""
        if not all(_all_const(a) for a in ins):
            return None
        vals = [
            np.asarray(a.tolist() if a.ndim else a[()], dtype=v.aval.dtype)
            for a, v in zip(ins, eqn.invars, strict=True)
        ]
        return [const_objects(r) for r in bind_default(eqn, *vals)]

    def scalar(self, eqn, xs, in_dtypes, out_dtype):
        if any(is_symbolic(x) for x in xs):
            try:
                return SCALAR_RULES[eqn.primitive.name](xs, eqn.params, in_dtypes, out_dtype)
            except _Unsupported as e:
                raise self.unsupported(eqn, str(e)) from None
        # a constant element of a partly symbolic array: JAX's own semantics
        vals = [np.asarray(x, dtype=dt) for x, dt in zip(xs, in_dtypes, strict=True)]
        return np.asarray(eqn.primitive.bind(*vals, **eqn.params)).item()

    def custom_derivative(self, eqn, ins):
        """The primal body, inlined (CasADi differentiates it)."""
        from .core import evaluate, find_subjaxpr

        jaxpr, consts = find_subjaxpr(eqn.params)
        with self.inside(eqn):
            return evaluate(jaxpr, consts, ins, self)

    def fallback(self, eqn, ins):
        raise self.unsupported(eqn)
