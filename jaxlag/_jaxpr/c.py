"""The C target: a scalarized jaxpr as C statements on lane vectors (``double v[L]``), for the batched kernels.

Every scalar of the program becomes one lane vector: ``L`` batch elements side by side, the batch
innermost and contiguous (struct of arrays). :func:`lane_function` walks a jaxpr with
:func:`~jaxlag._jaxpr.core.evaluate` and this target, and prints one C function
``static inline void NAME(const double *restrict in, double *restrict out)``, inputs and outputs rows of
``L`` lanes (``in[i * L + l]``). Statements run in ``#pragma omp simd`` loops over the lanes; a statement
that calls libm (``exp``, ``atan2``, ... and ``sin``/``cos`` with the IEEE rules) gets a loop of its own
(glibc's scalar functions are not vector functions without ``-ffast-math``, and one such call would keep
a whole loop scalar), and the arithmetic between calls is one vectorised loop. Values used only inside
their own loop are loop-local scalars; values that cross loops are lane arrays.

Per-primitive rules: :data:`C_RULES` (one C expression per element-wise primitive of
:data:`~jaxlag._jaxpr.primitives.ELEMENTWISE`, IEEE semantics: no ``-ffast-math``), or with
:data:`C_FAST_TRIG` sin/cos by :data:`FAST_TRIG_SOURCE` (:mod:`jaxlag.fastmath`'s algorithm, <= 1 ulp,
inline arithmetic that vectorises with the rest). Shared subexpressions by a memo; constants folded by
JAX; the scalarizer's identities folded (``x*0``, ``x*1``, ``x+0``). Structural and movement primitives
are the shared object-array rules; calls and custom derivatives are inlined (their primal bodies, as in
the CasADi target: the kernels differentiate before translating). Fallback: :class:`CUnsupportedError`
naming the primitive; ``identification.fit_batch(kernel="auto")`` takes the XLA path on it.

gcc 12 vectorises these loops only with flat ``restrict`` rows (2-D array parameters: "no vectype") and
with ``-fno-trapping-math`` (``floor``/``nearbyint`` otherwise stay scalar; the values are unchanged).
"""

from __future__ import annotations

import numpy as np

from .core import CallTrackingTarget, bind_default, evaluate, find_subjaxpr, location
from .primitives import ELEMENTWISE

__all__ = ["CUnsupportedError", "CTarget", "lane_function", "C_RULES", "C_FAST_TRIG", "FAST_TRIG_SOURCE"]


class CUnsupportedError(NotImplementedError):
    """A primitive (or an operand type) the C target does not translate: the kernel cannot be generated.

    Internal: ``identification.fit_batch(kernel="auto")`` catches it and takes the XLA path, reporting
    the reason; ``kernel="c"`` raises it as a ``ValueError``."""

    def __init__(self, message: str, primitive: str):
        super().__init__(message)
        self.primitive = primitive


class Sym:
    """A non-constant scalar: a C identifier, the statement that defines it (``None`` for an input)."""

    __slots__ = ("name", "stmt")
    ndim = 0  # an element behaves as a 0-d array where the object-array rules index one
    shape = ()

    def __init__(self, name: str, stmt=None):
        self.name = name
        self.stmt = stmt

    def __getitem__(self, idx):
        if idx != ():
            raise IndexError(f"scalar {self.name} indexed with {idx!r}")
        return self

    def __repr__(self):  # pragma: no cover - debugging
        return self.name


def _arr(a) -> np.ndarray:
    """An object array from a rule's output (some object-array rules hand back bare elements)."""
    if isinstance(a, np.ndarray):
        return a
    box = np.empty((), dtype=object)
    box[()] = a
    return box


def _lit(x) -> str:
    v = float(np.asarray(x, dtype=np.float64))
    if np.isnan(v):
        return "NAN"
    if np.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return f"({float.hex(v)})"


# one C expression per element-wise primitive: rule(args, params) -> (expression, calls libm)
def _u(fn: str, call: bool = True):
    return lambda a, p: (f"{fn}({a[0]})", call)


def _b(op: str):
    return lambda a, p: (f"({a[0]} {op} {a[1]})", False)


def _cmp(op: str):
    return lambda a, p: (f"(double)({a[0]} {op} {a[1]})", False)


def _ipow(a, p):
    y = int(p["y"])
    if y == 0:
        return "1.0", False
    # jax's lowering: binary exponentiation (acc *= x at each set bit, x *= x), then 1/acc for y < 0
    acc, x, n = None, a[0], abs(y)
    while n:
        if n & 1:
            acc = x if acc is None else f"({acc} * {x})"
        n >>= 1
        if n:
            x = f"({x} * {x})"
    return (acc if y > 0 else f"(1.0 / {acc})"), False


def _round(a, p):
    return (f"round({a[0]})" if int(p.get("rounding_method", 0)) == 0 else f"rint({a[0]})"), False


C_RULES = {
    "add": _b("+"),
    "add_any": _b("+"),
    "sub": _b("-"),
    "mul": _b("*"),
    "div": _b("/"),
    "neg": lambda a, p: (f"(-{a[0]})", False),
    "abs": _u("fabs", False),
    "sqrt": _u("sqrt", False),
    "rsqrt": lambda a, p: (f"(1.0 / sqrt({a[0]}))", False),
    "square": lambda a, p: (f"({a[0]} * {a[0]})", False),
    "integer_pow": _ipow,
    "floor": _u("floor", False),
    "ceil": _u("ceil", False),
    "round": _round,
    "copy": lambda a, p: (a[0], False),
    "max": lambda a, p: (f"(({a[0]} != {a[0]} || {a[0]} > {a[1]}) ? {a[0]} : {a[1]})", False),
    "min": lambda a, p: (f"(({a[0]} != {a[0]} || {a[0]} < {a[1]}) ? {a[0]} : {a[1]})", False),
    "clamp": lambda a, p: (f"fmin(fmax({a[1]}, {a[0]}), {a[2]})", False),
    "sign": lambda a, p: (f"(double)(({a[0]} > 0.0) - ({a[0]} < 0.0))", False),
    "lt": _cmp("<"),
    "le": _cmp("<="),
    "gt": _cmp(">"),
    "ge": _cmp(">="),
    "eq": _cmp("=="),
    "ne": _cmp("!="),
    "and": lambda a, p: (f"(double)(({a[0]} != 0.0) && ({a[1]} != 0.0))", False),
    "or": lambda a, p: (f"(double)(({a[0]} != 0.0) || ({a[1]} != 0.0))", False),
    "xor": lambda a, p: (f"(double)(({a[0]} != 0.0) != ({a[1]} != 0.0))", False),
    "not": lambda a, p: (f"(double)({a[0]} == 0.0)", False),
    "is_finite": lambda a, p: (f"(double)isfinite({a[0]})", False),
    "select_n": lambda a, p: (f"(({a[0]} != 0.0) ? {a[2]} : {a[1]})", False) if len(a) == 3 else None,
    "sin": _u("sin"),
    "cos": _u("cos"),
    "tan": _u("tan"),
    "asin": _u("asin"),
    "acos": _u("acos"),
    "atan": _u("atan"),
    "sinh": _u("sinh"),
    "cosh": _u("cosh"),
    "tanh": _u("tanh"),
    "asinh": _u("asinh"),
    "acosh": _u("acosh"),
    "atanh": _u("atanh"),
    "exp": _u("exp"),
    "exp2": _u("exp2"),
    "expm1": _u("expm1"),
    "log": _u("log"),
    "log1p": _u("log1p"),
    "cbrt": _u("cbrt"),
    "erf": _u("erf"),
    "logistic": lambda a, p: (f"(1.0 / (1.0 + exp(-{a[0]})))", True),
    "atan2": lambda a, p: (f"atan2({a[0]}, {a[1]})", True),
    "pow": lambda a, p: (f"pow({a[0]}, {a[1]})", True),
    "rem": lambda a, p: (f"fmod({a[0]}, {a[1]})", True),
}
#: The fast-trig rule table of the C target: float64 sin/cos by :data:`FAST_TRIG_SOURCE` (the algorithm of
#: :mod:`jaxlag.fastmath`, <= 1 ulp; inline arithmetic, so the lane loops around it vectorise).
C_FAST_TRIG = {"sin": _u("jl_sin", False), "cos": _u("jl_cos", False)}

#: C source of ``jl_sin``/``jl_cos``: :func:`jaxlag.fastmath.sin`/``cos`` operation by operation
#: (fdlibm's Cody-Waite reduction by pi/2 in double-double and its degree-13/14 kernels; nan from 2**50).
FAST_TRIG_SOURCE = r"""
#define JL_INLINE static inline __attribute__((always_inline))
JL_INLINE void jl_sincos(double x, double *so, double *co) {
    const double n = rint(x * 0x1.45f306dc9c883p-1); /* rint: nearbyint does not vectorise */
    const double a = x - n * 0x1.921fb54400000p+0;
    double b = -(n * 0x1.0b4611a600000p-34), s = a + b, e1 = b - (s - a);
    double b2 = -(n * 0x1.3198a2e000000p-69), s2 = s + b2, e2 = b2 - (s2 - s);
    const double t = (e1 - n * 0x1.b839a252049c1p-104) + e2;
    const double rh = s2 + t, rl = t - (rh - s2);
    const double z = rh * rh, w = z * z;
    const double r = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04 + z * 2.75573137070700676789e-06)
        + z * w * (-2.50507602534068634195e-08 + z * 1.58969099521155010221e-10);
    const double v = z * rh;
    const double ks = rh - ((z * (0.5 * rl - v * r) - rl) - v * -1.66666666666666324348e-01);
    const double rc = z * (4.16666666666666019037e-02
                           + z * (-1.38888888888741095749e-03 + z * 2.48015872894767294178e-05))
        + w * w * (-2.75573143513906633035e-07 + z * (2.08757232129817482790e-09 + z * -1.13596475577881948265e-11));
    const double hz = 0.5 * z, wc = 1.0 - hz;
    const double kc = wc + (((1.0 - wc) - hz) + (z * rc - rh * rl));
    const double q = n - 4.0 * floor(n * 0.25);
    const int odd = (q == 1.0) | (q == 3.0);
    const int hopeless = fabs(x) >= 0x1p50;
    const double sgs = hopeless ? NAN : (q >= 2.0 ? -1.0 : 1.0);
    const double sgc = hopeless ? NAN : ((q == 1.0) | (q == 2.0) ? -1.0 : 1.0);
    const double sv = (odd ? kc : ks) / sgs;
    *co = (odd ? ks : kc) / sgc;
    *so = fabs(x) < 0x1p-26 ? x : sv;
}
JL_INLINE double jl_sin(double x) { double s, c; jl_sincos(x, &s, &c); return s; }
JL_INLINE double jl_cos(double x) { double s, c; jl_sincos(x, &s, &c); return c; }
"""

# erf_inv (no libm function) and convert_element_type (handled in CTarget.scalar) are the element-wise
# primitives without an entry; every other name of the one list has one
assert set(C_RULES) <= ELEMENTWISE and ELEMENTWISE - set(C_RULES) == {"erf_inv", "convert_element_type"}

_FLOAT_OK = (np.dtype(np.float64), np.dtype(np.bool_))


class CTarget(CallTrackingTarget):
    """Walks a jaxpr into a list of C statements (``self.stmts``: ``(Sym, expression, calls_libm)``)."""

    def __init__(self, label: str, rules=None):
        super().__init__()
        self.label = label
        self.rules = {**C_RULES, **(rules or {})}
        self.stmts: list = []
        self.memo: dict = {}
        self.add = lambda a, b: self._emit("add", [a, b], {})
        self.mul = lambda a, b: self._emit("mul", [a, b], {})
        self.max = lambda a, b: self._emit("max", [a, b], {})
        self.min = lambda a, b: self._emit("min", [a, b], {})

    # ------------------------------------------------------------------ the Target interface
    @staticmethod
    def constant(value) -> np.ndarray:
        arr = np.asarray(value)
        out = np.empty(arr.shape, dtype=object)
        for idx in np.ndindex(*arr.shape):
            out[idx] = arr[idx]
        return out

    @staticmethod
    def is_constant(element) -> bool:
        return not isinstance(element, Sym)

    def unsupported(self, eqn, why: str = "") -> CUnsupportedError:
        name = eqn.primitive.name
        inside = f" (inside {' > '.join(self.path)})" if self.path else ""
        where = next((loc for loc in (location(e) for e in [eqn, *reversed(self.calls)]) if loc), "")
        where = f" at {where}" if where else ""
        return CUnsupportedError(
            f"primitive '{name}' in {self.label}{inside}{where} is not supported by the C kernel generator{why}",
            name,
        )

    def constant_equation(self, eqn, ins):
        ins = [_arr(a) for a in ins]
        if any(isinstance(e, Sym) for a in ins for e in a.ravel()):
            return None
        vals = [
            np.asarray(a.tolist() if a.ndim else a[()], dtype=v.aval.dtype)
            for a, v in zip(ins, eqn.invars, strict=True)
        ]
        return [self.constant(r) for r in bind_default(eqn, *vals)]

    def scalar(self, eqn, xs, in_dtypes, out_dtype):
        name = eqn.primitive.name
        if any(np.dtype(d) not in _FLOAT_OK for d in (*in_dtypes, out_dtype)):
            raise self.unsupported(eqn, f" (operands of type {sorted({str(np.dtype(d)) for d in in_dtypes})})")
        if not any(isinstance(x, Sym) for x in xs):  # a constant element of a partly symbolic array
            vals = [np.asarray(x, dtype=dt) for x, dt in zip(xs, in_dtypes, strict=True)]
            return np.asarray(eqn.primitive.bind(*vals, **eqn.params))[()]
        if name == "convert_element_type":
            if np.dtype(eqn.params["new_dtype"]) == np.bool_ and np.dtype(in_dtypes[0]) != np.bool_:
                return self._emit("ne", [xs[0], 0.0], {})
            return xs[0]  # float64 <-> bool as 0.0/1.0 lanes: the value is unchanged
        if name not in self.rules:
            raise self.unsupported(eqn)
        out = self._emit(name, list(xs), eqn.params)
        if out is None:
            raise self.unsupported(eqn)
        return out

    def custom_derivative(self, eqn, ins):
        """The primal body, inlined (the kernels differentiate before they translate)."""
        jaxpr, consts = find_subjaxpr(eqn.params)
        with self.inside(eqn):
            return evaluate(jaxpr, consts, ins, self)

    def fallback(self, eqn, ins):
        raise self.unsupported(eqn)

    # ------------------------------------------------------------------ statements
    def _emit(self, name, xs, params):
        c = [not isinstance(x, Sym) for x in xs]
        if name in ("mul", "add", "sub", "div") and len(xs) == 2:  # identities (the scalarizer's own folds)
            v = [float(x) if ci else None for x, ci in zip(xs, c, strict=True)]
            if name == "mul" and 0.0 in v:  # as the scalarizer (_fold): x*0 -> 0
                return np.float64(0.0)
            if name == "mul" and 1.0 in v:
                return xs[1 - v.index(1.0)]
            if name == "add" and 0.0 in v and (v[0] == 0.0) != (v[1] == 0.0):
                return xs[1 - v.index(0.0)]
            if name == "sub" and v[1] == 0.0:
                return xs[0]
            if name == "div" and v[1] == 1.0:
                return xs[0]
        if all(c):  # the contractions' constant terms (scalar() folds every other constant)
            a, b = (np.float64(x) for x in xs)
            return {"add": a + b, "mul": a * b, "max": np.maximum(a, b), "min": np.minimum(a, b)}[name]
        try:
            pkey = tuple(sorted((k, str(v)) for k, v in params.items()))
        except TypeError:  # pragma: no cover
            pkey = None
        ops = tuple(("s", x.name) if isinstance(x, Sym) else ("c", _lit(x)) for x in xs)
        key = (name, pkey, ops)
        hit = self.memo.get(key) if pkey is not None else None
        if hit is not None:
            return hit
        args = [x.name if isinstance(x, Sym) else _lit(x) for x in xs]
        rule = self.rules[name](args, params)
        if rule is None:
            return None
        expr, call = rule
        sym = Sym(f"v{len(self.stmts)}")
        sym.stmt = (expr, call, [x for x in xs if isinstance(x, Sym)])
        self.stmts.append(sym)
        if pkey is not None:
            self.memo[key] = sym
        return sym


def lane_function(closed, name: str, label: str | None = None, rules=None) -> str:
    """C source of ``static inline void name(const double *restrict in, double *restrict out)`` for a closed jaxpr whose
    inputs and outputs are float64 scalars (shape ``()``) or small arrays of them (flattened in order).

    ``rules``: element-wise rules by primitive name in place of :data:`C_RULES`' (e.g. :data:`C_FAST_TRIG`,
    which needs :data:`FAST_TRIG_SOURCE` before the function).

    Raises:
        CUnsupportedError: a primitive or operand type the C target does not translate.
    """
    jaxpr = closed.jaxpr
    target = CTarget(label or name, rules)
    args, n_in = [], 0
    for v in jaxpr.invars:
        shape = v.aval.shape
        if np.dtype(v.aval.dtype) != np.float64:
            raise CUnsupportedError(f"{target.label}: input of type {v.aval.dtype}; the C kernels take float64", "")
        a = np.empty(shape, dtype=object)
        for idx in np.ndindex(*shape):
            a[idx] = Sym(f"in[{n_in} * L + l]")
            n_in += 1
        args.append(a)
    outs = evaluate(jaxpr, closed.consts, args, target)
    flat = [e for o in outs for e in _arr(o).ravel()]
    stmts = target.stmts
    # loops: runs of arithmetic statements, every libm call its own loop
    group: dict[str, int] = {}
    g = 0
    groups: list[list] = [[]]
    for s in stmts:
        call = s.stmt[1]
        if call and groups[-1]:
            groups.append([])
            g += 1
        groups[-1].append(s)
        group[s.name] = g
        if call:
            groups.append([])
            g += 1
    # a value used in another loop than its own, or as an output, is a lane array
    crossing = set()
    for s in stmts:
        for x in s.stmt[2]:
            if x.stmt is not None and group[x.name] != group[s.name]:
                crossing.add(x.name)
    for e in flat:
        if isinstance(e, Sym) and e.stmt is not None:
            crossing.add(e.name)

    # flat restrict pointers: with 2-D array parameters gcc 12 vectorised none of these loops ("no vectype")
    lines = [f"static inline void {name}(const double *restrict in, double *restrict out) {{"]
    if crossing:
        names = sorted(crossing, key=lambda n: int(n[1:]))
        for i in range(0, len(names), 16):
            lines.append("    double " + ", ".join(f"{n}[L]" for n in names[i : i + 16]) + ";")

    def subst(expr: str, deps) -> str:
        # identifiers of lane arrays are read with [l]; inputs are already "in[i * L + l]"
        out = expr
        for x in sorted({d.name for d in deps if d.stmt is not None and d.name in crossing}, key=len, reverse=True):
            out = _replace_ident(out, x, f"{x}[l]")
        return out

    for grp in groups:
        if not grp:
            continue
        lines.append('    _Pragma("omp simd") for (int l = 0; l < L; ++l) {')
        for s in grp:
            expr = subst(s.stmt[0], s.stmt[2])
            if s.name in crossing:
                lines.append(f"        {s.name}[l] = {expr};")
            else:
                lines.append(f"        const double {s.name} = {expr};")
        lines.append("    }")
    lines.append('    _Pragma("omp simd") for (int l = 0; l < L; ++l) {')
    for i, e in enumerate(flat):
        if isinstance(e, Sym):
            val = f"{e.name}[l]" if e.stmt is not None else e.name
        else:
            val = _lit(e)
        lines.append(f"        out[{i} * L + l] = {val};")
    lines.append("    }")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _replace_ident(text: str, ident: str, new: str) -> str:
    """Replace whole identifiers ``ident`` (``v12`` but not ``v123``) in ``text``."""
    import re

    return re.sub(rf"\b{ident}\b", new, text)
