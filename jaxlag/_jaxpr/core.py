"""The core evaluator: walk a jaxpr with array values held as object arrays of a target's scalars.

:func:`evaluate` reads each equation's operands from the environment, then

1. lets the target evaluate an equation whose operands are all constants itself, if it wants to
   (:meth:`Target.constant_equation`; the CasADi target lets JAX compute it);
2. inlines the bodies of :data:`~jaxlag._jaxpr.primitives.CALLS` (``jit``, ``closed_call``/``call``,
   ``remat2``), recursing with the same target;
3. hands :data:`~jaxlag._jaxpr.primitives.CUSTOM_DERIVATIVE` equations to
   :meth:`Target.custom_derivative` (keep them, or inline the primal body);
4. applies the rule of :data:`RULES` for the primitive (element-wise, structural, movement), which
   returns the outputs or ``None`` when it does not apply to these operands;
5. otherwise takes :meth:`Target.fallback` (the one place where an unsupported primitive goes).

A target supplies its constants (:meth:`Target.constant`), its scalar operation for element-wise
primitives (:meth:`Target.scalar`), the scalar ``add``/``mul``/``max``/``min`` of the contractions,
its test for constants (:meth:`Target.is_constant`), and the two policies above.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager

import numpy as np
from jax.extend import core as jcore

from .objarray import movement, structural
from .primitives import CALLS, CUSTOM_DERIVATIVE, ELEMENTWISE, MOVEMENT, STRUCTURAL, SUPPORTED

__all__ = ["Target", "evaluate", "RULES", "find_subjaxpr", "bind_default", "location", "primitive_names"]


def bind_default(eqn, *invals):
    """``eqn``'s primitive bound to ``invals`` with its *bind* parameters, as :func:`jax.core.eval_jaxpr`
    does (call-like primitives such as ``custom_jvp_call`` get their functions back from the jaxprs)."""
    out = eqn.primitive.bind(*invals, **eqn.primitive.get_bind_params(eqn.params))
    return out if eqn.primitive.multiple_results else [out]


def find_subjaxpr(params):
    """``(jaxpr, consts)`` of a call-like primitive's body, or ``None``."""
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        if key in params:
            j = params[key]
            if isinstance(j, jcore.ClosedJaxpr):
                return j.jaxpr, j.consts
            if isinstance(j, jcore.Jaxpr):
                return j, ()
    return None


def location(eqn) -> str:
    """``file:line (function)`` of an equation's user frame, or ``""`` (private JAX API, best effort)."""
    try:
        from jax._src import source_info_util

        return source_info_util.summarize(eqn.source_info).strip()
    except Exception:  # pragma: no cover - the location is a courtesy
        return ""


def primitive_names(closed) -> set[str]:
    """Names of all primitives in a (closed) jaxpr, recursing into the sub-jaxprs of equation params
    (rules held as Python callables, such as a ``custom_jvp``'s JVP rule, are not traced)."""
    jaxpr = closed.jaxpr if isinstance(closed, jcore.ClosedJaxpr) else closed
    names: set[str] = set()
    stack = [jaxpr]
    while stack:
        j = stack.pop()
        for eqn in j.eqns:
            names.add(eqn.primitive.name)
            stack.extend(jcore.jaxprs_in_params(eqn.params))
    return names


class Target:
    """What a target of the interpreter supplies (subclassed by the scalarizer and the CasADi target)."""

    #: scalar operations of the contractions (``dot_general``, ``reduce_*``)
    add: Callable
    mul: Callable
    max: Callable
    min: Callable

    def constant(self, value) -> np.ndarray:
        """An object array of constant scalars from a literal or a jaxpr constant."""
        raise NotImplementedError

    def is_constant(self, element) -> bool:
        """Whether an element of an object array is a constant (not a symbol or tracer)."""
        raise NotImplementedError

    def scalar(self, eqn, xs, in_dtypes, out_dtype):
        """The element-wise primitive of ``eqn`` applied to one scalar per operand."""
        raise NotImplementedError

    def constant_equation(self, eqn, ins) -> list | None:
        """Outputs of an equation the target evaluates before any rule (``None``: not taken)."""
        return None

    def custom_derivative(self, eqn, ins) -> list:
        """A ``custom_jvp_call``/``custom_vjp_call`` equation."""
        raise NotImplementedError

    def fallback(self, eqn, ins) -> list:
        """An equation no rule handles (an unsupported primitive, or a rule that does not apply)."""
        raise NotImplementedError

    @contextmanager
    def inside(self, eqn):
        """Context of the body of the call equation ``eqn`` (for error messages)."""
        yield


class CallTrackingTarget(Target):
    """A target that keeps the call equations enclosing the current one (``self.calls``) and their labels
    (``self.path``), so that its errors say where in the user's function a primitive sits (the CasADi and C
    targets)."""

    def __init__(self):
        self.path: list[str] = []
        self.calls: list = []

    @contextmanager
    def inside(self, eqn):
        name = eqn.primitive.name
        label = eqn.params.get("name", name)
        self.path.append(f"{name} {label!r}" if label != name else name)
        self.calls.append(eqn)
        try:
            yield
        finally:
            self.path.pop()
            self.calls.pop()


def _elementwise(target: Target, eqn, ins):
    out_aval = eqn.outvars[0].aval
    shape = out_aval.shape
    if not all(getattr(v.aval, "shape", None) in (shape, ()) for v in eqn.invars):
        # size-1 dimensions broadcast (``lax.mul`` of (n, 1) and (1, n), as in ``jnp.outer``)
        try:
            ins = [a if a.ndim == 0 else np.broadcast_to(a, shape) for a in ins]
        except ValueError:
            return None
    dtypes = [v.aval.dtype for v in eqn.invars]
    out_dt = out_aval.dtype
    res = np.empty(shape, dtype=object)
    for idx in np.ndindex(*shape):
        raw = [a[idx] if a.ndim else a[()] for a in ins]
        res[idx] = target.scalar(eqn, raw, dtypes, out_dt)
    return [res]


def _structural(target: Target, eqn, ins):
    return structural(
        eqn.primitive.name,
        ins,
        eqn.params,
        [v.aval for v in eqn.outvars],
        add=target.add,
        mul=target.mul,
        fmax=target.max,
        fmin=target.min,
    )


def _movement(target: Target, eqn, ins):
    return movement(eqn, ins, target.is_constant)


#: The rule of every supported primitive that is not a call: ``rule(target, eqn, ins) -> outs | None``.
RULES: dict[str, Callable] = {
    **{n: _elementwise for n in ELEMENTWISE},
    **{n: _structural for n in STRUCTURAL},
    **{n: _movement for n in MOVEMENT},
}
assert set(RULES) | CALLS | CUSTOM_DERIVATIVE == SUPPORTED


def evaluate(jaxpr, consts, args, target: Target) -> list:
    """Evaluate the open ``jaxpr`` (with ``consts`` for its constvars) on ``args`` (object arrays of the
    target's scalars); returns the list of output object arrays. See the module docstring."""
    env: dict = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return target.constant(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = target.constant(c)
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        ins = [read(v) for v in eqn.invars]
        outs = target.constant_equation(eqn, ins)
        if outs is None:
            if name in CALLS and (sub := find_subjaxpr(eqn.params)) is not None:
                with target.inside(eqn):
                    outs = evaluate(sub[0], sub[1], ins, target)
            elif name in CUSTOM_DERIVATIVE:
                outs = target.custom_derivative(eqn, ins)
            else:
                rule = RULES.get(name)
                outs = rule(target, eqn, ins) if rule is not None else None
        if outs is None:
            outs = target.fallback(eqn, ins)
        for v, o in zip(eqn.outvars, outs, strict=True):
            if not isinstance(v, jcore.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def dead_code_removed(closed):
    """``closed`` without the equations whose results nothing uses (and that have no effects)."""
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
