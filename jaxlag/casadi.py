"""CasADi as a second engine: the user's JAX functions translated to CasADi SX, derivatives by CasADi.

Why
---
The equations of motion of a :class:`~jaxlag.LagrangianSystem` are derived by JAX's autodiff. This
module gives an independent derivation of the same equations: it translates the *user* functions
(kinetic and potential energy or Lagrangian, dissipation, point forces, direct generalized forces)
into CasADi ``SX`` expressions by interpreting their jaxprs, and then differentiates them with
CasADi's own AD. JAX's derivatives are never translated. Agreement of the two engines is therefore
a strong check of both, and the CasADi side brings CasADi's tools along: C code generation, and
IPOPT for estimation (:mod:`identification.ipopt`).

Translation
-----------
:func:`translate` traces ``fun`` with :func:`jax.make_jaxpr` and re-evaluates the jaxpr with every array
value held as a NumPy *object array of scalars* (``casadi.SX`` scalars, or plain Python numbers for
constants), like :mod:`jaxlag.scalarize` does with JAX scalars:

* element-wise primitives become CasADi scalar operations: arithmetic (``add sub mul div neg
  integer_pow pow square sqrt rsqrt exp log log1p expm1``), trigonometric and hyperbolic functions and
  their inverses, ``atan2 abs sign max min rem floor ceil erf logistic clamp``, comparisons and
  ``and``/``or``/``not`` (0/1 expressions), ``select_n`` (``casadi.if_else``), ``convert_element_type``
  and ``copy``;
* structural primitives (``slice squeeze reshape broadcast_in_dim expand_dims transpose concatenate
  pad rev split stack unstack iota``) are index bookkeeping on the object arrays, ``dot_general`` and
  ``reduce_sum``/``reduce_max``/``reduce_min``/``reduce_prod`` explicit sums, products and ``fmax``/``fmin``;
* pure data movement with constant indices (``gather``, ``dynamic_slice``, ``dynamic_update_slice``,
  ``scatter``) is resolved by running the primitive on element ids;
* nested ``jit``/``pjit``/``closed_call``/``remat`` bodies are inlined, and for ``custom_jvp_call`` /
  ``custom_vjp_call`` the primal body is translated (CasADi then differentiates the primal
  expression; a custom rule that is not the derivative of its primal is not reproduced);
* an equation whose inputs are all constants is evaluated by JAX itself (any primitive);
* anything else (``cumsum``, ``cond``, ``while``, ``scan``, ``sort``, linear algebra, ...) raises
  :class:`UnsupportedPrimitiveError` (a ``NotImplementedError``) naming the primitive, the user
  function and, where known, the source line.

Model
-----
:class:`CasadiModel` builds, from the translated ``L``, ``D``, points ``r_j``, forces ``F_j`` and direct
``Q_direct``, with CasADi's AD:

* ``L(q, qd, p)``, ``mass_matrix(q, qd, p) = casadi.hessian(L, qd)``, ``energy(q, qd, p)``;
* ``generalized_forces(t, q, qd, p, u) = Σ_j jacobian(r_j, q)ᵀ F_j + Q_direct - gradient(D, qd)``;
* ``forcing = ∂L/∂q - jacobian(∂L/∂q̇, q) q̇ + Q`` and ``accelerations = solve(M, forcing)``;
* ``rhs(t, x, p, u) = (q̇, q̈)`` for ``x = (q, q̇)``.

Each is a ``casadi.Function``; the parameter argument ``p`` is a vector in ``params_names`` order
(default ``system.parameter_names``). :meth:`CasadiModel.evaluate` takes NumPy arguments (and a params
dict) and returns NumPy arrays. :func:`export_c` writes C source of the right-hand side through
``casadi.CodeGenerator``.

C compilation (CasADi ``jit``)
-------------------------------
CasADi's ``jit`` with the ``shell`` compiler writes its build files (``jit_tmp*.c``,
``tmp_casadi_compiler_shell*.o``/``.so``) into the current working directory by default, and leaves
them there when its objects outlive the interpreter or the process is killed. :func:`jit_options`
and :func:`with_jit_directory` point them at :func:`jit_directory`, a private temporary directory of
this process (removed at exit), through the shell compiler's ``directory`` option; CasADi's own
clean-up is switched off so that nothing is removed twice. One case needs more: an ``nlpsol`` with
``jit=True`` writes the generated C of its functions to the working directory whatever the options
say (CasADi 3.8: its code generator is given the bare file name); :func:`build_jit` moves that file
into the directory as soon as the build returns, so it is in the working directory only while the
C compiler runs (a process killed during that compile can still leave it behind).

Example
-------
>>> import numpy as np, jaxlag
>>> from jaxlag.casadi import CasadiModel
>>> cart = jaxlag.models.cart_pendulum()
>>> cm = CasadiModel(cart)
>>> qdd = cm.evaluate("accelerations", 0.0, [0.1, 0.2], [0.0, 0.0], cart.defaults, [1.0, 0.0])
>>> bool(np.allclose(qdd, cart.accelerations(0.0, np.array([0.1, 0.2]), np.zeros(2), cart.defaults,
...                                          np.array([1.0, 0.0])), rtol=1e-12))
True
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence

import casadi as ca
import jax
import numpy as np
from jax.extend import core as jcore

from .objarray import find_subjaxpr, structural

__all__ = ["CasadiModel", "translate", "export_c", "UnsupportedPrimitiveError", "SUPPORTED", "sx_elements",
           "sx_scalar", "to_sx", "jit_directory", "jit_options", "with_jit_directory", "build_jit"]


class UnsupportedPrimitiveError(NotImplementedError):
    """A jaxpr primitive that the CasADi translation does not handle."""

    def __init__(self, message: str, primitive: str, function: str):
        super().__init__(message)
        self.primitive = primitive
        self.function = function


# ---------------------------------------------------------------------- element-wise rules
def _trunc(x):
    return ca.if_else(x >= 0, ca.floor(x), ca.ceil(x))


_UNARY: dict[str, Callable] = {
    "neg": lambda x: -x,
    "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos, "atan": ca.atan,
    "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh, "asinh": ca.asinh, "acosh": ca.acosh, "atanh": ca.atanh,
    "exp": ca.exp, "log": ca.log, "log1p": ca.log1p, "expm1": ca.expm1, "sqrt": ca.sqrt,
    "rsqrt": lambda x: 1.0 / ca.sqrt(x),
    "cbrt": lambda x: ca.sign(x) * ca.power(ca.fabs(x), 1.0 / 3.0),
    "exp2": lambda x: ca.exp(x * np.log(2.0)),
    "square": lambda x: x * x,
    "abs": ca.fabs, "sign": ca.sign, "floor": ca.floor, "ceil": ca.ceil,
    "erf": ca.erf, "erf_inv": ca.erfinv,
    "logistic": lambda x: 1.0 / (1.0 + ca.exp(-x)),
    "copy": lambda x: x, "copy_p": lambda x: x,
}

_BINARY: dict[str, Callable] = {
    "add": lambda a, b: a + b, "add_any": lambda a, b: a + b, "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b, "div": lambda a, b: a / b, "pow": ca.power, "atan2": ca.atan2,
    "max": ca.fmax, "min": ca.fmin, "rem": ca.fmod,
    "eq": lambda a, b: a == b, "ne": lambda a, b: a != b, "lt": lambda a, b: a < b,
    "le": lambda a, b: a <= b, "gt": lambda a, b: a > b, "ge": lambda a, b: a >= b,
}

_LOGICAL = {"and": ca.logic_and, "or": ca.logic_or, "not": ca.logic_not}

_ELEMENTWISE = (set(_UNARY) | set(_BINARY) | set(_LOGICAL)
                | {"integer_pow", "select_n", "convert_element_type", "clamp"})

_STRUCTURAL = {"slice", "squeeze", "reshape", "broadcast_in_dim", "expand_dims", "transpose", "concatenate",
               "pad", "rev", "split", "stack", "unstack", "iota", "dot_general", "reduce_sum", "reduce_max",
               "reduce_min", "reduce_prod"}

_MOVEMENT = {"gather": (0,), "dynamic_slice": (0,), "dynamic_update_slice": (0, 1), "scatter": (0, 2)}

_CALLS = ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call",
          "custom_vjp_call", "custom_vjp_call_jaxpr")

SUPPORTED = frozenset(_ELEMENTWISE | _STRUCTURAL | set(_MOVEMENT) | set(_CALLS))
"""Names of the jaxpr primitives the translation handles (any primitive works on constants)."""


def _is_sym(x) -> bool:
    return isinstance(x, ca.SX)


def _num(x):
    """A Python number from a NumPy scalar/0-d array."""
    return np.asarray(x).item()


def _const_obj(x) -> np.ndarray:
    """Object array of Python numbers from any array-like constant."""
    arr = np.asarray(x)
    out = np.empty(arr.shape, dtype=object)
    for idx in np.ndindex(*arr.shape):
        out[idx] = arr[idx].item()
    return out


def _all_const(a: np.ndarray) -> bool:
    return not any(_is_sym(e) for e in a.ravel())


def _f(x):
    """An operand for a CasADi operation: SX as is, numbers as floats."""
    return x if _is_sym(x) else float(x)


def _location(eqn) -> str:
    """``file:line (function)`` of an equation's user frame, or ``""`` (private JAX API, best effort)."""
    try:
        from jax._src import source_info_util

        return source_info_util.summarize(eqn.source_info).strip()
    except Exception:  # pragma: no cover - the location is a courtesy
        return ""


class _Context:
    def __init__(self, label: str):
        self.label = label
        self.path: list[str] = []
        self.calls: list = []           # the call equations enclosing the current one

    def unsupported(self, eqn, why: str = "") -> UnsupportedPrimitiveError:
        name = eqn.primitive.name
        inside = f" (inside {' > '.join(self.path)})" if self.path else ""
        where = next((loc for loc in (_location(e) for e in [eqn, *reversed(self.calls)]) if loc), "")
        where = f" at {where}" if where else ""
        msg = (f"primitive '{name}' in {self.label}{inside}{where} is not supported by the CasADi translation"
               f"{why}; rewrite it with supported operations (e.g. jnp.where instead of lax.cond, an explicit "
               "sum instead of cumsum); see jaxlag.casadi.SUPPORTED")
        return UnsupportedPrimitiveError(msg, name, self.label)


def _scalar_op(eqn, xs, in_dtypes, out_dtype, ctx):
    """Apply the element-wise primitive of ``eqn`` to scalars ``xs`` (at least one symbolic)."""
    name, params = eqn.primitive.name, eqn.params
    out_int = np.issubdtype(out_dtype, np.integer)
    if name == "select_n":
        pred, cases = xs[0], xs[1:]
        if not _is_sym(pred):
            return cases[int(pred)]
        if len(cases) == 2:
            return ca.if_else(pred, _f(cases[1]), _f(cases[0]))
        res = _f(cases[-1])
        for i in range(len(cases) - 2, -1, -1):
            res = ca.if_else(pred == i, _f(cases[i]), res)
        return res
    if name == "convert_element_type":
        x = xs[0]
        new = np.dtype(params["new_dtype"])
        if new == np.bool_:
            return x != 0
        if np.issubdtype(new, np.integer) and not np.issubdtype(in_dtypes[0], np.integer) \
                and in_dtypes[0] != np.bool_:
            return _trunc(x)
        if np.issubdtype(new, np.complexfloating):
            raise ctx.unsupported(eqn, " (complex numbers)")
        return x
    if name == "integer_pow":
        y = int(params["y"])
        x = xs[0]
        if y == 0:
            return ca.SX(1.0)
        if y == 1:
            return x
        if y == 2:
            return x * x
        if y == -1:
            return 1.0 / x
        return ca.constpow(x, float(y))
    if name == "clamp":
        lo, x, hi = (_f(v) for v in xs)
        return ca.fmin(ca.fmax(x, lo), hi)
    if name in _LOGICAL:
        if out_dtype != np.bool_:
            raise ctx.unsupported(eqn, " (bitwise operations on integers)")
        return _LOGICAL[name](*[_f(v) for v in xs])
    if name in _UNARY:
        return _UNARY[name](_f(xs[0]))
    if name in _BINARY:
        a, b = _f(xs[0]), _f(xs[1])
        if out_int and name == "div":
            return _trunc(a / b)
        return _BINARY[name](a, b)
    raise ctx.unsupported(eqn)  # pragma: no cover - guarded by _ELEMENTWISE


def _elementwise(eqn, ins, ctx):
    out_aval = eqn.outvars[0].aval
    shape = tuple(out_aval.shape)
    in_dtypes = [np.dtype(v.aval.dtype) for v in eqn.invars]
    out_dtype = np.dtype(out_aval.dtype)
    arrs = [np.broadcast_to(a, shape) for a in ins]
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(*shape):
        xs = [a[idx] for a in arrs]
        if any(_is_sym(x) for x in xs):
            out[idx] = _scalar_op(eqn, xs, in_dtypes, out_dtype, ctx)
        else:   # a constant element of a partly symbolic array: JAX's own semantics
            vals = [np.asarray(x, dtype=dt) for x, dt in zip(xs, in_dtypes, strict=True)]
            out[idx] = _num(eqn.primitive.bind(*vals, **eqn.params))
    return [out]


# ---------------------------------------------------------------------- structural rules
def _add(a, b):
    return a + b


def _fmax(a, b):
    if _is_sym(a) or _is_sym(b):
        return ca.fmax(_f(a), _f(b))
    return max(a, b)


def _fmin(a, b):
    if _is_sym(a) or _is_sym(b):
        return ca.fmin(_f(a), _f(b))
    return min(a, b)


def _structural(eqn, ins):
    return structural(eqn.primitive.name, ins, eqn.params, add=_add, fmax=_fmax, fmin=_fmin)


def _movement(eqn, ins):
    """Data movement with constant indices: run the primitive on element ids (exact in float64)."""
    data_pos = _MOVEMENT[eqn.primitive.name]
    if eqn.primitive.name == "scatter" and eqn.params.get("update_jaxpr") is not None:
        return None
    if any(not _all_const(a) for i, a in enumerate(ins) if i not in data_pos):
        return None
    if any(not np.issubdtype(np.dtype(eqn.invars[i].aval.dtype), np.floating) for i in data_pos):
        return None
    pool, args, offset = [], [], 0
    for i, a in enumerate(ins):
        if i in data_pos:
            ids = np.arange(offset, offset + a.size, dtype=np.float64).reshape(a.shape)
            offset += a.size
            pool.extend(a.ravel())
            args.append(ids)
        else:
            args.append(np.asarray(a.tolist() if a.ndim else a[()], dtype=eqn.invars[i].aval.dtype))
    res = np.asarray(eqn.primitive.bind(*args, **eqn.params))
    out = np.empty(res.shape, dtype=object)
    for idx in np.ndindex(*res.shape):
        v = float(res[idx])
        k = int(v) if np.isfinite(v) and v == int(v) and 0 <= v < offset else None
        out[idx] = pool[k] if k is not None else v          # not an id: a fill value
    return [out]


def _eval(jaxpr, consts, args, ctx: _Context):
    env: dict = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _const_obj(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = _const_obj(c)
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        ins = [read(v) for v in eqn.invars]
        outs = None
        if all(_all_const(a) for a in ins):
            # constants only: let JAX evaluate it (any primitive, exact semantics)
            vals = [np.asarray(a.tolist() if a.ndim else a[()], dtype=v.aval.dtype)
                    for a, v in zip(ins, eqn.invars, strict=True)]
            res = eqn.primitive.bind(*vals, **eqn.params)
            res = res if eqn.primitive.multiple_results else [res]
            outs = [_const_obj(r) for r in res]
        elif name in _ELEMENTWISE:
            outs = _elementwise(eqn, ins, ctx)
        elif name in _CALLS and find_subjaxpr(eqn.params) is not None:
            sub, sub_consts = find_subjaxpr(eqn.params)
            label = eqn.params.get("name", name)
            ctx.path.append(f"{name} {label!r}" if label != name else name)
            ctx.calls.append(eqn)
            try:
                outs = _eval(sub, sub_consts, ins, ctx)
            finally:
                ctx.path.pop()
                ctx.calls.pop()
        elif name in _STRUCTURAL:
            outs = _structural(eqn, ins)
        elif name in _MOVEMENT:
            outs = _movement(eqn, ins)
        if outs is None:
            raise ctx.unsupported(eqn)
        for v, o in zip(eqn.outvars, outs, strict=True):
            if not isinstance(v, jcore.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


# ---------------------------------------------------------------------- public translation
def sx_elements(x: ca.SX, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """An object array of SX scalars from a CasADi column vector (``shape`` default ``(numel,)``)."""
    x = ca.SX(x)
    k = x.numel()
    out = np.empty((k,), dtype=object)
    flat = ca.vec(x)
    for i in range(k):
        out[i] = flat[i]
    return out.reshape((k,) if shape is None else shape)


def sx_scalar(x) -> np.ndarray:
    """A 0-d object array holding one SX scalar (NumPy would otherwise try to iterate it)."""
    out = np.empty((), dtype=object)
    out[()] = ca.SX(x)
    return out


def to_sx(a: np.ndarray) -> ca.SX:
    """An object array of scalars back to CasADi: a scalar, a column vector (1-D) or a matrix (2-D)."""
    a = np.asarray(a, dtype=object)
    if a.ndim == 0:
        return ca.SX(_f(a[()]))
    if a.ndim == 1:
        return ca.vertcat(*[ca.SX(_f(e)) for e in a]) if a.size else ca.SX(0, 1)
    if a.ndim == 2:
        return ca.vertcat(*[ca.horzcat(*[ca.SX(_f(e)) for e in row]) for row in a]) if a.size \
            else ca.SX(*a.shape)
    raise ValueError(f"to_sx handles 0-, 1- and 2-D arrays; got shape {a.shape}")


def _aval(x):
    if isinstance(x, ca.SX | ca.MX | ca.DM):
        raise TypeError("translate takes object arrays of SX scalars as symbolic leaves: wrap a CasADi vector "
                        "with jaxlag.casadi.sx_elements(x) (shape (n,)) or sx_scalar(x) (shape ())")
    if isinstance(x, np.ndarray) and x.dtype == object:
        return jax.ShapeDtypeStruct(x.shape, np.float64)
    a = np.asarray(x)
    dt = np.float64 if a.dtype.kind in "fc" or a.dtype == object else a.dtype
    return jax.ShapeDtypeStruct(a.shape, dt)


def translate(fun: Callable, *args, label: str | None = None):
    """Evaluate the JAX function ``fun`` on symbolic arguments, returning object arrays of CasADi SX.

    ``args`` are pytrees whose leaves are object arrays of ``casadi.SX`` scalars (see
    :func:`sx_elements`, :func:`sx_scalar`) or numbers/arrays (constants). Every leaf is traced as
    float64 of its shape. The result has ``fun``'s pytree structure with object-array leaves.
    ``label`` names the function in error messages (default: its ``__name__``).
    """
    label = label or getattr(fun, "__name__", "function")
    flat, tree = jax.tree_util.tree_flatten(args)
    avals = [_aval(x) for x in flat]
    closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)),
                                       return_shape=True)(*avals)
    ins = [x if isinstance(x, np.ndarray) and x.dtype == object else _const_obj(x) for x in flat]
    outs = _eval(closed.jaxpr, closed.consts, ins, _Context(label))
    _, out_tree = jax.tree_util.tree_flatten(out_shape)
    return jax.tree_util.tree_unflatten(out_tree, outs)


# ---------------------------------------------------------------------- the model
_SIGNATURES = {
    "L": ("q", "qd", "p"),
    "mass_matrix": ("q", "qd", "p"),
    "energy": ("q", "qd", "p"),
    "generalized_forces": ("t", "q", "qd", "p", "u"),
    "forcing": ("t", "q", "qd", "p", "u"),
    "accelerations": ("t", "q", "qd", "p", "u"),
    "rhs": ("t", "x", "p", "u"),
}


class CasadiModel:
    """CasADi functions of a :class:`~jaxlag.LagrangianSystem`, derived by CasADi's AD.

    Attributes ``L``, ``mass_matrix``, ``energy`` (``(q, qd, p)``), ``generalized_forces``, ``forcing``,
    ``accelerations`` (``(t, q, qd, p, u)``) and ``rhs`` (``(t, x, p, u)``, ``x = (q, qd)``) are
    ``casadi.Function`` objects; ``p`` is the parameter vector in :attr:`params_names` order. The SX
    expressions are in :attr:`expressions` (symbols :attr:`t`, :attr:`q`, :attr:`qd`, :attr:`p`,
    :attr:`u`, :attr:`x`); :attr:`timings` holds the translation and derivation times in seconds.
    """

    def __init__(self, system, params_names: Sequence[str] | None = None):
        self.system = system
        names = tuple(system.parameter_names) if params_names is None else tuple(params_names)
        missing = [k for k in system.parameter_names if k not in names]
        if missing:
            raise ValueError(f"{system.name}: params_names lacks {missing}; the system's parameters are "
                             f"{list(system.parameter_names)}")
        self.params_names = names
        n, m = system.n, system.n_inputs
        self.n, self.n_inputs = n, m
        t0 = time.perf_counter()
        self.t = ca.SX.sym("t")
        self.q = ca.SX.sym("q", n)
        self.qd = ca.SX.sym("qd", n)
        self.p = ca.SX.sym("p", len(names))
        self.u = ca.SX.sym("u", m)
        self.x = ca.vertcat(self.q, self.qd)
        t_, q_, qd_, u_ = sx_scalar(self.t), sx_elements(self.q), sx_elements(self.qd), sx_elements(self.u)
        P = {k: sx_scalar(self.p[i]) for i, k in enumerate(names)}

        def tr(fn, label, *args):
            try:
                out = translate(fn, *args, label=label)
            except UnsupportedPrimitiveError as e:
                raise UnsupportedPrimitiveError(f"{system.name}: {e}", e.primitive, e.function) from None
            except KeyError as e:
                raise KeyError(f"{system.name}: {label} reads parameter {e} that is not in params_names "
                               f"{list(names)}") from None
            return to_sx(out)

        s = system
        if s.lagrangian is not None:
            L = tr(s.lagrangian, "lagrangian(q, qd, params)", q_, qd_, P)
        else:
            L = tr(s.kinetic, "kinetic(q, qd, params)", q_, qd_, P)
            if s.potential is not None:
                L = L - tr(s.potential, "potential(q, params)", q_, P)
        D = tr(s.dissipation, "dissipation(q, qd, params)", q_, qd_, P) if s.dissipation is not None else None
        points = []
        for i, f in enumerate(s.forces):
            r = tr(f.point, f"forces[{i}].point(q, params) ({f.name})", q_, P)
            F = tr(f.force, f"forces[{i}].force(t, q, qd, params, u) ({f.name})", t_, q_, qd_, P, u_)
            points.append((r, F))
        Qd = (tr(s.generalized_forces, "generalized_forces(t, q, qd, params, u)", t_, q_, qd_, P, u_)
              if s.generalized_forces is not None else None)
        t1 = time.perf_counter()

        q, qd = self.q, self.qd
        M, dL_dqd = ca.hessian(L, qd)
        dL_dq = ca.gradient(L, q)
        Q = ca.SX.zeros(n)
        for r, F in points:
            Q = Q + ca.mtimes(ca.jacobian(r, q).T, F)
        if Qd is not None:
            Q = Q + Qd
        if D is not None:
            Q = Q - ca.gradient(D, qd)
        coriolis = ca.mtimes(ca.jacobian(dL_dqd, q), qd)
        f = dL_dq - coriolis + Q
        qdd = ca.solve(M, f)
        E = ca.dot(qd, dL_dqd) - L
        self.expressions = {"L": L, "mass_matrix": M, "energy": E, "generalized_forces": Q, "forcing": f,
                            "accelerations": qdd, "rhs": ca.vertcat(qd, qdd), "dissipation": D,
                            "points": points, "direct_forces": Qd}
        sym = {"t": self.t, "q": q, "qd": qd, "p": self.p, "u": self.u}
        fns = {}
        for key, sig in _SIGNATURES.items():
            if key == "rhs":
                continue
            fns[key] = ca.Function(key, [sym[a] for a in sig], [self.expressions[key]], list(sig), [key])
        acc = fns["accelerations"]
        xs = ca.SX.sym("x", 2 * n)
        rhs_expr = ca.vertcat(xs[n:], acc(self.t, xs[:n], xs[n:], self.p, self.u))
        fns["rhs"] = ca.Function("rhs", [self.t, xs, self.p, self.u], [rhs_expr], ["t", "x", "p", "u"], ["xdot"])
        self._rhs_x = xs
        self._rhs_expr = rhs_expr
        self.functions = fns
        for key, fn in fns.items():
            setattr(self, key, fn)
        t2 = time.perf_counter()
        self.timings = {"translate_s": t1 - t0, "derive_s": t2 - t1, "total_s": t2 - t0}

    # ------------------------------------------------------------------ helpers
    @property
    def time_dependent(self) -> bool:
        """Whether the right-hand side depends on ``t`` (a time-dependent force)."""
        return bool(ca.depends_on(self._rhs_expr, self.t))

    def param_vector(self, params) -> np.ndarray:
        """Parameter vector in :attr:`params_names` order from a dict (or a sequence, checked)."""
        if isinstance(params, Mapping):
            missing = [k for k in self.params_names if k not in params]
            if missing:
                raise KeyError(f"{self.system.name}: params lack {missing}; the parameters are "
                               f"{list(self.params_names)}")
            return np.array([float(params[k]) for k in self.params_names])
        v = np.asarray(params, dtype=float).ravel()
        if v.shape != (len(self.params_names),):
            raise ValueError(f"params vector must have {len(self.params_names)} entries "
                             f"{list(self.params_names)}; got {v.shape}")
        return v

    def evaluate(self, name: str, *args):
        """Evaluate function ``name`` at NumPy arguments (params as a dict or a vector).

        ``L`` and ``energy`` return a float, ``mass_matrix`` an ``(n, n)`` array, the others 1-D arrays.
        ``u`` may be omitted (zero inputs).
        """
        if name not in _SIGNATURES:
            raise KeyError(f"unknown function {name!r}; choose one of {list(_SIGNATURES)}")
        sig = _SIGNATURES[name]
        if len(args) == len(sig) - 1 and sig[-1] == "u":
            args = (*args, np.zeros(self.n_inputs))
        if len(args) != len(sig):
            raise TypeError(f"{name} takes arguments {sig}; got {len(args)} values")
        vals = []
        for a, v in zip(sig, args, strict=True):
            if a == "p":
                vals.append(self.param_vector(v))
            else:
                vals.append(np.asarray(v, dtype=float).reshape(-1))
        out = np.asarray(self.functions[name](*vals).full())
        if name in ("L", "energy"):
            return float(out[0, 0])
        if name == "mass_matrix":
            return out
        return out.ravel()


# ---------------------------------------------------------------------- C export
def export_c(system, path, name: str = "rhs", *, with_time: bool = False, header: bool = False,
             model: CasadiModel | None = None, options: Mapping | None = None):
    """Write C source of the first-order right-hand side through ``casadi.CodeGenerator``.

    The generated function ``name`` has inputs ``x`` (state ``(q, qd)``, ``2n``), ``p`` (parameters in
    ``system.parameter_names`` order) and ``u`` (``n_inputs``), and output ``xdot`` (``2n``); with
    ``with_time=True`` a scalar ``t`` comes first (required when a force depends on time). It follows
    CasADi's C API (``int name(const casadi_real** arg, casadi_real** res, casadi_int* iw,
    casadi_real* w, int mem)`` plus ``name_work``/``name_n_in``/...), with no dependency on CasADi.
    ``header=True`` also writes ``<stem>.h``. Returns the path of the ``.c`` file.
    """
    model = model or CasadiModel(system)
    path = os.fspath(path)
    if not path.endswith(".c"):
        path = path + ".c"
    if model.time_dependent and not with_time:
        raise ValueError(f"{system.name}: the right-hand side depends on time t (a time-dependent force); "
                         "pass with_time=True to export name(t, x, p, u)")
    n = system.n
    x = ca.SX.sym("x", 2 * n)
    t = ca.SX.sym("t")
    xdot = model.rhs(t, x, model.p, model.u)
    if with_time:
        fn = ca.Function(name, [t, x, model.p, model.u], [xdot], ["t", "x", "p", "u"], ["xdot"])
    else:
        fn = ca.Function(name, [x, model.p, model.u], [ca.substitute(xdot, t, 0.0)], ["x", "p", "u"], ["xdot"])
    d, base = os.path.split(os.path.abspath(path))
    opts = {"with_header": bool(header)}
    opts.update(options or {})
    cg = ca.CodeGenerator(base, opts)
    cg.add(fn)
    cg.generate(d + os.sep)
    return path


# ---------------------------------------------------------------------- C compilation (CasADi jit)
_JIT_DIR: str | None = None


def jit_directory() -> str:
    """The private temporary directory of this process for CasADi's JIT build files (created on first use,
    removed with its contents at interpreter exit)."""
    global _JIT_DIR
    if _JIT_DIR is None or not os.path.isdir(_JIT_DIR):
        _JIT_DIR = tempfile.mkdtemp(prefix="jaxlag-casadi-jit-")
        atexit.register(shutil.rmtree, _JIT_DIR, True)
    return _JIT_DIR


def with_jit_directory(options: Mapping | None) -> dict:
    """A copy of CasADi ``Function``/``nlpsol`` options in which a ``jit`` build with the ``shell`` compiler
    writes its files into :func:`jit_directory` (``jit_options["directory"]``, unless given) and CasADi's own
    removal of them is off (``jit_cleanup``, ``jit_options["cleanup"]``; the directory is removed at exit).
    Options without ``jit`` or with another compiler are returned unchanged (copied)."""
    opts = dict(options or {})
    if not opts.get("jit") or opts.get("compiler", "clang") != "shell":
        return opts
    jo = dict(opts.get("jit_options") or {})
    if "directory" not in jo:
        jo["directory"] = jit_directory() + os.sep
        jo.setdefault("cleanup", False)
        opts.setdefault("jit_cleanup", False)
    opts["jit_options"] = jo
    return opts


def jit_options(flags: Sequence[str] = ("-O1",), **options) -> dict:
    """Options that compile a CasADi ``Function`` (or an ``nlpsol``'s functions, with :func:`build_jit`) to C
    with the system compiler (``compiler="shell"``, ``flags``), the build files in :func:`jit_directory`."""
    base = {"jit": True, "compiler": "shell", "jit_temp_suffix": True,
            "jit_options": {"flags": list(flags), "verbose": False}}
    base.update(options)
    return with_jit_directory(base)


def build_jit(build: Callable[[dict], ca.Function], options: Mapping | None) -> ca.Function:
    """``build(with_jit_directory(options))``, then move the generated C that an ``nlpsol`` wrote to the working
    directory into :func:`jit_directory` (see the module docstring). For example
    ``build_jit(lambda o: casadi.nlpsol("s", "ipopt", nlp, o), jit_options())``."""
    opts = with_jit_directory(options)
    jo = opts.get("jit_options") or {}
    d = jo.get("directory") if opts.get("jit") else None
    if not d or not os.path.isdir(d):
        return build(opts)
    cwd = os.getcwd()
    before = set(os.listdir(d))
    try:
        return build(opts)
    finally:
        # CasADi reserves each name in the directory (mkstemps), then writes an nlpsol's code under the same
        # name in the working directory: move every such file to its reserved place
        for name in sorted(set(os.listdir(d)) - before):
            stray = os.path.join(cwd, name)
            if name.endswith(".c") and os.path.isfile(stray) and not os.path.samefile(cwd, d):
                os.replace(stray, os.path.join(d, name))
