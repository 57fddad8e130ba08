"""A small, reusable jaxpr interpreter, and :func:`fast_math` built on it.

Contract
--------
``eval_jaxpr_with(jaxpr, consts, args, rules)`` evaluates a jaxpr equation by equation. ``rules``
maps a primitive (a :class:`jax.extend.core.Primitive`, or its name as a string) to a callable
``rule(*invals, **params)`` that must return what ``primitive.bind(*invals, **params)`` would (a
list for primitives with ``multiple_results``). Primitives without a rule are bound unchanged
(:func:`bind_default`, exactly as :func:`jax.core.eval_jaxpr` does), so the interpreter is the
identity when ``rules`` is empty and it composes with every JAX transformation of the caller: run it
on tracers and ``jit``/``vmap``/``grad``/``jacfwd`` see ordinary primitives.

The interpreter itself never looks inside sub-jaxprs: that is what rules are for. Two rule-table
builders are provided, both closing over the final table so that they recurse with the same rules:

* :func:`jax_rules` (used by :func:`transform` and :func:`fast_math`) keeps JAX's structure: a
  ``jit`` stays a ``jit`` (bound with its rewritten jaxpr), ``cond``/``scan``/``while`` are rebuilt
  with ``lax.switch``/``lax.scan``/``lax.while_loop`` around rewritten bodies, ``checkpoint``
  (``remat2``) stays a checkpoint, a ``custom_jvp_call`` becomes a new :func:`jax.custom_jvp` whose
  primal *and* JVP rule are rewritten, and a ``custom_vjp_call`` keeps its ``bwd`` but has its primal
  and ``fwd`` rewritten.
* :func:`inline_rules` is for targets that cannot represent those constructs (a later CasADi
  translation interprets the same jaxprs into CasADi symbols): it inlines the bodies of ``jit``,
  ``closed_call``/``call``, ``checkpoint`` and the *primal* bodies of ``custom_jvp_call`` /
  ``custom_vjp_call`` (their custom derivative rules are dropped: the target differentiates the
  body itself). ``cond``/``scan``/``while`` are left to the target's own rules.

``transform(fn, rules)`` turns this into a function transformation: pytree arguments are flattened
with :mod:`jax.tree_util`, ``fn`` is traced with :func:`jax.make_jaxpr` on the flat array leaves
(non-array leaves such as strings or callables, and ``static_argnums``, are closed over as static),
the jaxpr is evaluated with ``jax_rules(rules)``, and the output pytree is rebuilt. The result has
``fn``'s signature and is itself jit-, vmap-, grad-, jacfwd- and hessian-able. It re-traces ``fn`` on
every call, like any Python function called under a trace; wrap it in :func:`jax.jit` for eager use.

fast_math
---------
``fast_math(fn)`` is ``transform(fn, FAST_MATH_RULES)``: every float64 ``sin``/``cos`` primitive,
including those inside nested ``jit``, ``custom_jvp``/``custom_vjp`` functions, ``cond``, ``scan``,
``while``/``fori_loop`` and ``checkpoint``, is replaced by :func:`jaxlag.fastmath.sin` /
:func:`jaxlag.fastmath.cos` (accurate to < 1 ulp for ``|x| <= fastmath.FAST_MAX``, see
:mod:`jaxlag.fastmath`). Their derivatives are again the fast functions, so ``jax.hessian(fast_math(L))``
is as fast as it can be and agrees with ``jax.hessian(L)`` to rounding. Left alone: float32 and other
dtypes, ``sin``/``cos`` with an explicit ``accuracy=`` request, other primitives (``tan``, ``exp``, ...),
and the bodies of higher-order primitives not listed above (``shard_map``, ``pmap``, ...), which are
bound unchanged.

Custom derivatives under fast_math
----------------------------------
* ``custom_jvp`` (``jax.nn.relu``, ``jax.nn.softplus``, ``jnp.sinc``, ``jnp.logaddexp``, user
  functions): the *original* JVP rule is kept, not replaced by autodiff of the body (which would
  change derivatives at kinks and break ``jnp.sinc`` at 0). The rewritten rule is
  ``fast_math(lambda p, t: jax.jvp(original, p, t))``, so the rule's own sin/cos are fast too, and
  higher derivatives differentiate that rewritten rule exactly as JAX differentiates the original.
* ``custom_vjp``: primal and ``fwd`` are rewritten; ``bwd`` (an opaque Python callable) runs as
  written. Like the original, the result supports reverse mode only.

Primitive names in jax 0.10.2 (``jax.extend.core.primitives``): ``jit`` (``jit_p``; was ``pjit``),
``closed_call``, ``call``, ``remat2`` (``remat_p``, from :func:`jax.checkpoint`), ``custom_jvp_call``,
``custom_vjp_call``, ``cond`` (also from ``lax.switch``), ``scan`` (also ``fori_loop`` with static
trip count), ``while`` (``while_loop``, ``fori_loop`` with traced bounds), ``sin``, ``cos``.

Example
-------
>>> import jax, jax.numpy as jnp
>>> jax.config.update("jax_enable_x64", True)
>>> from jaxlag.trace import fast_math
>>> L = lambda q, qd: 0.5 * qd @ qd + jnp.cos(q[0]) * qd[0] * qd[1]
>>> q, qd = jnp.array([0.3, -0.2]), jnp.array([1.0, 2.0])
>>> H = jax.hessian(fast_math(L), argnums=1)(q, qd)
>>> bool(jnp.allclose(H, jax.hessian(L, argnums=1)(q, qd), rtol=1e-15, atol=0))
True
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np
from jax import lax
from jax.extend import linear_util as lu
from jax.extend import source_info_util
from jax.extend.core import ClosedJaxpr, Jaxpr, Literal, Primitive, jaxprs_in_params
from jax.extend.core import primitives as P

from . import fastmath

__all__ = ["eval_jaxpr_with", "bind_default", "jax_rules", "inline_rules", "rewrite_closed_jaxpr",
           "transform", "fast_math", "FAST_MATH_RULES", "primitive_names"]

Rule = Callable[..., Any]


# --------------------------------------------------------------------------------------------------
# the interpreter
# --------------------------------------------------------------------------------------------------
def bind_default(prim: Primitive, *invals, **params):
    """Bind ``prim`` to ``invals`` with the params found in a jaxpr equation (as ``eval_jaxpr`` does).

    Call-like primitives (``custom_jvp_call``, ``closed_call``, ...) store sub-jaxprs in their params
    and need :meth:`Primitive.get_bind_params` to turn them back into functions first.
    """
    bind_params = prim.get_bind_params(params)
    if isinstance(bind_params, tuple):  # older jax: (subfuns, params)
        subfuns, bind_params = bind_params
        return prim.bind(*subfuns, *invals, **bind_params)
    return prim.bind(*invals, **bind_params)


def _lookup(rules: Mapping, prim: Primitive) -> Rule | None:
    rule = rules.get(prim)
    if rule is None:
        rule = rules.get(prim.name)
    return rule


def eval_jaxpr_with(jaxpr: Jaxpr | ClosedJaxpr, consts, args, rules: Mapping | None = None) -> list:
    """Evaluate ``jaxpr`` on ``args`` (flat), replacing primitives that have a rule in ``rules``.

    ``jaxpr`` may be an open :class:`~jax.extend.core.Jaxpr` with its ``consts`` (for its
    ``constvars``) or a :class:`~jax.extend.core.ClosedJaxpr` (then pass ``consts=()``). Values can be
    arrays, tracers, or any objects the rules understand (e.g. CasADi symbols). Returns the flat list
    of outputs.
    """
    if isinstance(jaxpr, ClosedJaxpr):
        if len(consts):
            raise ValueError("pass consts=() with a ClosedJaxpr (it carries its own consts)")
        consts, jaxpr = jaxpr.consts, jaxpr.jaxpr
    rules = {} if rules is None else rules
    if len(consts) != len(jaxpr.constvars) or len(args) != len(jaxpr.invars):
        raise TypeError(f"jaxpr expects {len(jaxpr.constvars)} consts and {len(jaxpr.invars)} args, "
                        f"got {len(consts)} and {len(args)}")
    env: dict = {}

    def read(v):
        return v.val if isinstance(v, Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts, strict=True):
        env[v] = x
    for v, x in zip(jaxpr.invars, args, strict=True):
        env[v] = x
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        rule = _lookup(rules, eqn.primitive)
        name_stack = source_info_util.current_name_stack() + eqn.source_info.name_stack
        with source_info_util.user_context(eqn.source_info.traceback, name_stack=name_stack), \
                eqn.ctx.manager:
            if rule is None:
                out = bind_default(eqn.primitive, *invals, **eqn.params)
            else:
                out = rule(*invals, **eqn.params)
        if eqn.primitive.multiple_results:
            out = list(out)
            if len(out) != len(eqn.outvars):
                raise TypeError(f"rule for {eqn.primitive.name} returned {len(out)} values, "
                                f"expected {len(eqn.outvars)}")
            for v, x in zip(eqn.outvars, out, strict=True):
                env[v] = x  # DropVars are written too, harmlessly
        else:
            env[eqn.outvars[0]] = out
    return [read(v) for v in jaxpr.outvars]


# --------------------------------------------------------------------------------------------------
# tracing helpers
# --------------------------------------------------------------------------------------------------
def _is_float0(x) -> bool:
    return getattr(x, "dtype", None) == jax.dtypes.float0


def _trace_flat(fn: Callable, args) -> tuple[ClosedJaxpr, list, Callable]:
    """``make_jaxpr`` of ``fn(*args) -> flat list``, keeping float0 inputs/outputs out of the jaxpr.

    Returns ``(closed_jaxpr, traced_args, assemble)`` where ``assemble(jaxpr_outputs)`` re-inserts the
    float0 outputs (symbolic-zero tangents of integer values, constant by construction).
    """
    is_dyn = [not _is_float0(a) for a in args]
    dyn = [a for a, d in zip(args, is_dyn, strict=True) if d]
    out_info: dict = {}

    def flat_fn(*dyn_args):
        it = iter(dyn_args)
        full = [next(it) if d else a for a, d in zip(args, is_dyn, strict=True)]
        outs = list(fn(*full))
        out_info["float0"] = [o if _is_float0(o) else None for o in outs]
        return [o for o in outs if not _is_float0(o)]

    closed = jax.make_jaxpr(flat_fn)(*dyn)
    f0 = out_info["float0"]

    def assemble(outs):
        it = iter(outs)
        return [next(it) if z is None else z for z in f0]

    return closed, dyn, assemble


def _sds(aval):
    return jax.ShapeDtypeStruct(aval.shape, aval.dtype, weak_type=getattr(aval, "weak_type", False))


class _RuleTable(dict):
    """A rule dict that can carry a cache of rewritten sub-jaxprs (keyed weakly on the original)."""

    __hash__ = object.__hash__

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def rewrite_closed_jaxpr(closed: ClosedJaxpr, rules: Mapping) -> ClosedJaxpr:
    """Re-trace ``closed`` through :func:`eval_jaxpr_with` with ``rules``; same input avals.

    Results are cached per (jaxpr, rule table) when ``rules`` comes from :func:`jax_rules` and the
    jaxpr has no tracer consts, so re-binding a rewritten ``jit`` reuses its compiled executable.
    """
    cache = getattr(rules, "cache", None)
    cacheable = cache is not None and not any(isinstance(c, jax.core.Tracer) for c in closed.consts)
    if cacheable:
        hit = cache.get(closed)
        if hit is not None:
            return hit
    new = jax.make_jaxpr(lambda *a: eval_jaxpr_with(closed.jaxpr, closed.consts, a, rules))(
        *[_sds(a) for a in closed.in_avals])
    if cacheable:
        cache[closed] = new
    return new


# --------------------------------------------------------------------------------------------------
# structure-preserving rules for JAX's higher-order primitives
# --------------------------------------------------------------------------------------------------
def _jit_rule(rules, *invals, jaxpr: ClosedJaxpr, **params):
    try:
        new = rewrite_closed_jaxpr(jaxpr, rules)
    except Exception:  # e.g. avals ShapeDtypeStruct cannot express (tokens, refs): inline the body
        return eval_jaxpr_with(jaxpr, (), invals, rules)
    return bind_default(P.jit_p, *invals, jaxpr=new, **params)


def _closed_call_rule(rules, *invals, call_jaxpr, **params):
    del params  # closed_call/call only carry their body: inline it
    return eval_jaxpr_with(call_jaxpr, (), invals, rules)


def _remat_rule(rules, *invals, jaxpr: Jaxpr, prevent_cse, differentiated, policy, **params):
    new = rewrite_closed_jaxpr(ClosedJaxpr(jaxpr, ()), rules)
    if not new.consts:
        return bind_default(P.remat_p, *invals, jaxpr=new.jaxpr, prevent_cse=prevent_cse,
                            differentiated=differentiated, policy=policy, **params)

    def body(*xs):
        return eval_jaxpr_with(jaxpr, (), xs, rules)

    return jax.checkpoint(body, prevent_cse=prevent_cse, policy=policy)(*invals)


def _cond_rule(rules, index, *ops, branches, **params):
    del params
    fns = [functools.partial(lambda br, *xs: eval_jaxpr_with(br, (), xs, rules), br) for br in branches]
    return list(lax.switch(index, fns, *ops))


def _scan_rule(rules, *invals, jaxpr: ClosedJaxpr, num_consts, num_carry, length, reverse, unroll,
               **params):
    del params
    consts = list(invals[:num_consts])
    init = list(invals[num_consts:num_consts + num_carry])
    xs = list(invals[num_consts + num_carry:])

    def body(carry, x):
        out = eval_jaxpr_with(jaxpr, (), [*consts, *carry, *x], rules)
        return out[:num_carry], out[num_carry:]

    carry, ys = lax.scan(body, init, xs, length=length, reverse=reverse, unroll=unroll)
    return [*carry, *ys]


def _while_rule(rules, *invals, cond_jaxpr, cond_nconsts, body_jaxpr, body_nconsts, **params):
    del params
    cconsts = list(invals[:cond_nconsts])
    bconsts = list(invals[cond_nconsts:cond_nconsts + body_nconsts])
    init = list(invals[cond_nconsts + body_nconsts:])

    def cond_fun(carry):
        return eval_jaxpr_with(cond_jaxpr, (), [*cconsts, *carry], rules)[0]

    def body_fun(carry):
        return eval_jaxpr_with(body_jaxpr, (), [*bconsts, *carry], rules)

    return list(lax.while_loop(cond_fun, body_fun, init))


def _custom_jvp_rule(rules, *invals, call_jaxpr: ClosedJaxpr, jvp_jaxpr_fun, num_consts,
                     symbolic_zeros, **params):
    orig_params = dict(call_jaxpr=call_jaxpr, jvp_jaxpr_fun=jvp_jaxpr_fun, num_consts=num_consts,
                       symbolic_zeros=symbolic_zeros, **params)
    n_in = len(invals)
    n_out = len(call_jaxpr.out_avals)

    def original(*xs):
        return bind_default(P.custom_jvp_call_p, *xs, **orig_params)

    @jax.custom_jvp
    def f(*xs):
        return eval_jaxpr_with(call_jaxpr, (), xs, rules)

    @f.defjvp
    def f_jvp(primals, tangents):
        def jvp_flat(*pt):
            po, to = jax.jvp(original, list(pt[:n_in]), list(pt[n_in:]))
            return [*po, *to]

        closed, dyn, assemble = _trace_flat(jvp_flat, [*primals, *tangents])
        out = assemble(eval_jaxpr_with(closed.jaxpr, closed.consts, dyn, rules))
        return list(out[:n_out]), list(out[n_out:])

    return list(f(*invals))


def _custom_vjp_rule(rules, *invals, call_jaxpr: ClosedJaxpr, fwd_jaxpr_thunk, **params):
    new_call = rewrite_closed_jaxpr(call_jaxpr, rules)

    def fwd_thunk(*zeros):
        jaxpr, consts = fwd_jaxpr_thunk.call_wrapped(*zeros)
        new = rewrite_closed_jaxpr(ClosedJaxpr(jaxpr, consts), rules)
        return new.jaxpr, new.consts

    new_thunk = lu.wrap_init(fwd_thunk, debug_info=fwd_jaxpr_thunk.debug_info)
    return bind_default(P.custom_vjp_call_p, *invals, call_jaxpr=new_call, fwd_jaxpr_thunk=new_thunk,
                        **params)


_JAX_STRUCTURAL = {
    P.jit_p: _jit_rule,
    P.closed_call_p: _closed_call_rule,
    P.call_p: _closed_call_rule,
    P.remat_p: _remat_rule,
    P.cond_p: _cond_rule,
    P.scan_p: _scan_rule,
    P.while_p: _while_rule,
    P.custom_jvp_call_p: _custom_jvp_rule,
    P.custom_vjp_call_p: _custom_vjp_rule,
}


def _inline_call(rules, *invals, jaxpr=None, call_jaxpr=None, **params):
    del params
    body = call_jaxpr if jaxpr is None else jaxpr
    return eval_jaxpr_with(body, (), invals, rules)


_INLINE = {
    P.jit_p: _inline_call,
    P.closed_call_p: _inline_call,
    P.call_p: _inline_call,
    P.remat_p: _inline_call,
    P.custom_jvp_call_p: _inline_call,
    P.custom_vjp_call_p: _inline_call,
}


def _complete(rules: Mapping | None, structural: Mapping) -> _RuleTable:
    table = _RuleTable(rules or {})
    for prim, rule in structural.items():
        if prim not in table and prim.name not in table:
            table[prim] = functools.partial(rule, table)
    return table


def jax_rules(rules: Mapping | None = None) -> Mapping:
    """``rules`` plus structure-preserving, recursing rules for JAX's higher-order primitives.

    User rules win: a primitive (or its name) already in ``rules`` is not overridden.
    """
    return _complete(rules, _JAX_STRUCTURAL)


def inline_rules(rules: Mapping | None = None) -> Mapping:
    """``rules`` plus rules that inline ``jit``/``closed_call``/``call``/``checkpoint`` bodies and the
    primal bodies of ``custom_jvp_call``/``custom_vjp_call`` (dropping their derivative rules).

    For non-JAX targets; ``cond``/``scan``/``while`` must be supplied by the caller.
    """
    return _complete(rules, _INLINE)


# --------------------------------------------------------------------------------------------------
# the function transformation
# --------------------------------------------------------------------------------------------------
def _is_traceable_leaf(x) -> bool:
    return isinstance(x, (jax.Array, np.ndarray, np.generic, float, int, complex, bool))


def transform(fn: Callable, rules: Mapping, *, static_argnums: int | tuple[int, ...] = ()) -> Callable:
    """Function transformation: evaluate ``fn``'s jaxpr with ``jax_rules(rules)``.

    ``static_argnums`` are passed through untraced (like :func:`jax.jit`'s), as are pytree leaves
    that are not arrays or Python/NumPy scalars.
    """
    table = jax_rules(rules)
    static = (static_argnums,) if isinstance(static_argnums, int) else tuple(static_argnums)

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        nargs = len(args)
        static_pos = {i % nargs for i in static} if nargs else set()
        dyn_args = [a for i, a in enumerate(args) if i not in static_pos]
        leaves, treedef = jax.tree_util.tree_flatten((dyn_args, kwargs))
        is_dyn = [_is_traceable_leaf(x) for x in leaves]
        dyn_leaves = [x for x, d in zip(leaves, is_dyn, strict=True) if d]
        out_tree: list = []

        def flat_fn(*dyn):
            it = iter(dyn)
            full = [next(it) if d else x for x, d in zip(leaves, is_dyn, strict=True)]
            dargs, kw = jax.tree_util.tree_unflatten(treedef, full)
            dit = iter(dargs)
            call_args = [args[i] if i in static_pos else next(dit) for i in range(nargs)]
            out = fn(*call_args, **kw)
            flat, tree = jax.tree_util.tree_flatten(out)
            out_tree.append(tree)
            return flat

        closed = jax.make_jaxpr(flat_fn)(*dyn_leaves)
        outs = eval_jaxpr_with(closed.jaxpr, closed.consts, dyn_leaves, table)
        return jax.tree_util.tree_unflatten(out_tree[0], outs)

    return wrapped


# --------------------------------------------------------------------------------------------------
# fast_math
# --------------------------------------------------------------------------------------------------
def _is_f64(x) -> bool:
    return np.dtype(jax.typeof(x).dtype) == np.float64


def _fast_sin_rule(x, *, accuracy=None, **params):
    if accuracy is None and _is_f64(x):
        return fastmath.sin(x)
    return bind_default(P.sin_p, x, accuracy=accuracy, **params)


def _fast_cos_rule(x, *, accuracy=None, **params):
    if accuracy is None and _is_f64(x):
        return fastmath.cos(x)
    return bind_default(P.cos_p, x, accuracy=accuracy, **params)


#: Leaf rules of :func:`fast_math` (float64 ``sin``/``cos`` -> :mod:`jaxlag.fastmath`).
FAST_MATH_RULES: dict = {P.sin_p: _fast_sin_rule, P.cos_p: _fast_cos_rule}


def fast_math(fn: Callable, *, static_argnums: int | tuple[int, ...] = ()) -> Callable:
    """``fn`` with float64 ``sin``/``cos`` replaced by :mod:`jaxlag.fastmath` (see module docstring)."""
    return transform(fn, FAST_MATH_RULES, static_argnums=static_argnums)


def primitive_names(closed: ClosedJaxpr | Jaxpr) -> set[str]:
    """Names of all primitives in a jaxpr, recursing into sub-jaxprs found in equation params.

    (Rules held as Python callables, such as a ``custom_jvp``'s JVP rule, are not traced.)
    """
    jaxpr = closed.jaxpr if isinstance(closed, ClosedJaxpr) else closed
    names: set[str] = set()
    stack = [jaxpr]
    while stack:
        j = stack.pop()
        for eqn in j.eqns:
            names.add(eqn.primitive.name)
            stack.extend(jaxprs_in_params(eqn.params))
    return names
