"""Conformance of the one jaxpr interpreter (``jaxlag._jaxpr``): every supported primitive, and the fallback,
through both targets (the scalarizer and the CasADi translation) against plain ``jax.numpy``.

For each name of ``jaxlag._jaxpr.SUPPORTED`` a case below is a small function whose jaxpr contains that
primitive (checked). Values must agree with the plain JAX function to 1e-13, first derivatives too
(``jax.jacfwd`` of the scalarized function against ``jax.jacfwd`` of the original; for CasADi
``casadi.jacobian`` against ``jax.jacfwd``; reverse mode for ``custom_vjp``, which JAX differentiates in
reverse mode only). The case table is checked against the list, so a primitive added to the list without
a case fails here. The reference is always the original function evaluated by JAX.
"""

import re
from pathlib import Path

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend.core import primitives as P

import jaxlag.casadi as jc
import jaxlag.scalarize as js
from jaxlag._jaxpr import CALLS, CUSTOM_DERIVATIVE, ELEMENTWISE, MOVEMENT, STRUCTURAL, SUPPORTED, primitive_names
from jaxlag._jaxpr.casadi import SCALAR_RULES, CasadiTarget
from jaxlag._jaxpr.scalar import ScalarTarget
from jaxlag.casadi import UnsupportedPrimitiveError, sx_elements, to_sx, translate
from jaxlag.scalarize import scalarize

RTOL = 1e-13
DTOL = 1e-12  # first derivatives (one more rounding step than the values)
rng = np.random.default_rng(20240615)
POINTS = [rng.uniform(0.1, 0.9, 4) for _ in range(3)]


def _w(x):
    return jnp.where(x > 0, 1.0, 0.0)


@jax.custom_jvp
def _logcosh(x):
    return jnp.log(jnp.cosh(x))


_logcosh.defjvp(lambda p, t: (_logcosh(p[0]), jnp.tanh(p[0]) * t[0]))


@jax.custom_vjp
def _squares(v):
    return v * v


_squares.defvjp(lambda v: (v * v, v), lambda v, g: (2.0 * g * v,))


def _bind_call(prim, fn, x, open_jaxpr=False):
    closed = jax.make_jaxpr(fn)(x)
    body = closed.jaxpr if open_jaxpr else closed
    return prim.bind(x, **prim.get_bind_params({"call_jaxpr": body}))[0]


_AWAY = jax.lax.RoundingMethod.AWAY_FROM_ZERO

# name -> (function of x: f64[4], points or None for POINTS)
CASES = {
    # ----------------------------------------------------------------- element-wise
    "abs": (lambda x: jnp.abs(x - 0.5), None),
    "acos": (lambda x: jnp.arccos(x), None),
    "acosh": (lambda x: jnp.arccosh(1.0 + x), None),
    "add": (lambda x: x + 2.0 * x[::-1], None),
    "add_any": (jax.grad(lambda v: jnp.sum(jnp.sin(v) * v)), None),
    "and": (lambda x: jnp.where((x > 0.3) & (x < 0.7), x, -x), None),
    "asin": (lambda x: jnp.arcsin(x), None),
    "asinh": (lambda x: jnp.arcsinh(x), None),
    "atan": (lambda x: jnp.arctan(x), None),
    "atan2": (lambda x: jnp.arctan2(x, x[::-1] - 0.5), None),
    "atanh": (lambda x: jnp.arctanh(x - 0.2), None),
    "cbrt": (lambda x: jnp.cbrt(x - 0.5), None),
    "ceil": (lambda x: jnp.ceil(4.0 * x) * x, None),
    "clamp": (lambda x: jax.lax.clamp(0.3, x, 0.6) * x, None),
    "convert_element_type": (
        lambda x: (7.0 * x - 3.0).astype(jnp.int32).astype(jnp.float64) * x + (x > 0.5).astype(jnp.float64),
        None,
    ),
    "copy": (lambda x: jnp.copy(x) * x, None),
    "cos": (lambda x: jnp.cos(3.0 * x), None),
    "cosh": (lambda x: jnp.cosh(x), None),
    "div": (lambda x: x / (1.0 + x[::-1]) + (jnp.int32(17) // (1 + (5 * x).astype(jnp.int32))) * x, None),
    "eq": (lambda x: jnp.where(jnp.floor(3.0 * x) == 1.0, x, 2.0 * x), None),
    "erf": (lambda x: jax.lax.erf(x), None),
    "erf_inv": (lambda x: jax.lax.erf_inv(x - 0.5), None),
    "exp": (lambda x: jnp.exp(x), None),
    "exp2": (lambda x: jnp.exp2(x), None),
    "expm1": (lambda x: jnp.expm1(x - 0.5), None),
    "floor": (lambda x: jnp.floor(4.0 * x) * x, None),
    "ge": (lambda x: jnp.where(x >= 0.5, x, x**2), None),
    "gt": (lambda x: jnp.where(x > 0.5, x, x**2), None),
    "integer_pow": (lambda x: x**3 + x**-2 + x**2, None),
    "is_finite": (lambda x: jnp.where(jnp.isfinite(jnp.log(x - 0.5)), x, -x), None),
    "le": (lambda x: jnp.where(x <= 0.5, x, x**2), None),
    "log": (lambda x: jnp.log(x), None),
    "log1p": (lambda x: jnp.log1p(x), None),
    "logistic": (lambda x: jax.nn.sigmoid(3.0 * x), None),
    "lt": (lambda x: jnp.where(x < 0.5, x, x**2), None),
    "max": (lambda x: jnp.maximum(x, x[::-1]), None),
    "min": (lambda x: jnp.minimum(x, x[::-1]), None),
    "mul": (lambda x: x * x[::-1], None),
    "ne": (lambda x: jnp.where(jnp.floor(3.0 * x) != 1.0, x, 2.0 * x), None),
    "neg": (lambda x: -x * x[0], None),
    "not": (lambda x: jnp.where(~(x > 0.5), x, 2.0 * x), None),
    "or": (lambda x: jnp.where((x < 0.3) | (x > 0.7), x, -x), None),
    "pow": (lambda x: x ** x[::-1], None),
    "rem": (lambda x: jax.lax.rem(x, 0.3) + jax.lax.rem((10 * x).astype(jnp.int32), jnp.int32(3)) * x, None),
    "round": (
        lambda x: jnp.round(4.0 * x - 1.0) * x + jax.lax.round(4.0 * x - 1.0, _AWAY),
        [np.array([0.125, 0.375, 0.625, 0.875]), *POINTS],
    ),  # ties: -0.5, 0.5, 1.5, 2.5
    "rsqrt": (lambda x: jax.lax.rsqrt(x), None),
    "select_n": (lambda x: jax.lax.select_n((5 * x).astype(jnp.int32) % 3, x, 2 * x, x**2), None),
    "sign": (lambda x: jnp.sign(x - 0.5) * x, None),
    "sin": (lambda x: jnp.sin(3.0 * x), None),
    "sinh": (lambda x: jnp.sinh(x), None),
    "sqrt": (lambda x: jnp.sqrt(x), None),
    "square": (lambda x: jnp.square(x - 0.2), None),
    "sub": (lambda x: x - 2.0 * x[::-1], None),
    "tan": (lambda x: jnp.tan(x), None),
    "tanh": (lambda x: jnp.tanh(x), None),
    "xor": (lambda x: jnp.where(jnp.logical_xor(x > 0.5, x[::-1] > 0.3), x, -x), None),
    # ----------------------------------------------------------------- structural
    "slice": (lambda x: x[1:3] * x[::2], None),
    "squeeze": (lambda x: x[1] * x, None),
    "reshape": (lambda x: jnp.reshape(x, (2, 2)) @ x[:2], None),
    "broadcast_in_dim": (lambda x: jnp.broadcast_to(x[:, None], (4, 3)) * jnp.arange(1.0, 4.0)[None, :], None),
    "transpose": (lambda x: jnp.reshape(x, (2, 2)).T * x[None, :2], None),
    "concatenate": (lambda x: jnp.concatenate([x, x[:2] ** 2]), None),
    "pad": (lambda x: jnp.pad(x, (1, 2)) + jax.lax.pad(x[:3], 0.5, [(1, 1, 1)])[:7], None),
    "rev": (lambda x: jnp.flip(x) * x, None),
    "split": (lambda x: jnp.concatenate([a * 2.0 for a in jnp.split(x, [1])]), None),
    "stack": (lambda x: jnp.stack([x, x**2], axis=1), None),
    "unstack": (lambda x: jnp.stack(jnp.unstack(jnp.reshape(x, (2, 2)))[::-1]), None),
    "iota": (lambda x: jnp.arange(4.0) * x, None),
    "dot_general": (lambda x: jnp.einsum("ij,j->i", jnp.outer(x, x[::-1]), x), None),
    "reduce_sum": (lambda x: jnp.sum(jnp.reshape(x, (2, 2)), axis=0) * x[:2], None),
    "reduce_prod": (lambda x: jnp.prod(jnp.reshape(x, (2, 2)), axis=1), None),
    "reduce_max": (lambda x: jnp.max(jnp.reshape(x, (2, 2)), axis=0), None),
    "reduce_min": (lambda x: jnp.min(jnp.reshape(x, (2, 2)), axis=1), None),
    # ----------------------------------------------------------------- movement with constant indices
    "gather": (lambda x: x[np.array([2, 0, 3])] * x[1:], None),
    "dynamic_slice": (lambda x: jax.lax.dynamic_slice(x, (1,), (2,)) * x[:2], None),
    "dynamic_update_slice": (lambda x: jax.lax.dynamic_update_slice(x, x[:2] ** 2, (1,)), None),
    "scatter": (lambda x: x.at[1].set(x[2] * 3.0), None),
    # ----------------------------------------------------------------- calls (inlined)
    "jit": (lambda x: jax.jit(lambda v: jnp.sin(v) * v)(x), None),
    "closed_call": (lambda x: _bind_call(P.closed_call_p, lambda v: jnp.sin(v) * v, x), None),
    "call": (lambda x: _bind_call(P.call_p, lambda v: jnp.cos(v) * v, x, open_jaxpr=True), None),
    "remat2": (lambda x: jax.checkpoint(lambda v: jnp.sin(v) * v)(x), None),
    # ----------------------------------------------------------------- custom derivatives
    "custom_jvp_call": (lambda x: _logcosh(2.0 * x) * x, None),
    "custom_vjp_call": (lambda x: _squares(x) * x[::-1], None),
}


def _record(monkeypatch, cls, method):
    """Names of the equations that reach ``cls.method`` (monkeypatched wrapper)."""
    seen = []
    orig = getattr(cls, method)

    def wrapper(self, eqn, ins):
        out = orig(self, eqn, ins)
        if method != "constant_equation" or out is None:
            seen.append(eqn.primitive.name)
        return out

    monkeypatch.setattr(cls, method, wrapper)
    return seen


def _jac(f, name):
    return (jax.jacrev if name == "custom_vjp_call" else jax.jacfwd)(f)


# ---------------------------------------------------------------------- the list is the single source
def test_the_case_table_is_the_supported_list():
    """A primitive added to SUPPORTED without a case here (or a stale case) fails."""
    assert set(CASES) == set(SUPPORTED), {
        "without a case": sorted(set(SUPPORTED) - set(CASES)),
        "not supported": sorted(set(CASES) - set(SUPPORTED)),
    }
    assert SUPPORTED == ELEMENTWISE | STRUCTURAL | MOVEMENT | CALLS | CUSTOM_DERIVATIVE
    classes = [ELEMENTWISE, STRUCTURAL, MOVEMENT, CALLS, CUSTOM_DERIVATIVE]
    assert sum(len(c) for c in classes) == len(SUPPORTED)  # disjoint


def test_every_user_reads_the_one_list():
    """(That each name is a real primitive is checked by its case: the case's jaxpr must contain it.)"""
    assert jc.SUPPORTED is SUPPORTED
    assert js.ELEMENTWISE is ELEMENTWISE
    assert set(SCALAR_RULES) == ELEMENTWISE  # CasADi's element-wise table


def test_the_maintainer_note_lists_exactly_the_supported_primitives():
    """``jaxlag/_jaxpr/README.md`` lists the primitives by class; it must not drift from the list."""
    text = (Path(jc.__file__).parent / "_jaxpr" / "README.md").read_text()
    section = text.split("## Supported primitives", 1)[1].split("\n## ", 1)[0]
    listed = {}
    for line in section.splitlines():
        m = re.match(r"- \*\*([\w -]+)\*\*: (.*)", line.strip())
        if m:
            listed[m.group(1)] = set(re.findall(r"`([\w-]+)`", m.group(2)))
    assert listed == {
        "element-wise": ELEMENTWISE,
        "structural": STRUCTURAL,
        "movement": MOVEMENT,
        "calls": CALLS,
        "custom derivatives": CUSTOM_DERIVATIVE,
    }


# ---------------------------------------------------------------------- every primitive, both targets
@pytest.mark.parametrize("name", sorted(SUPPORTED))
def test_primitive_through_the_scalarizer(name, monkeypatch):
    fn, points = CASES[name]
    f = lambda x: jnp.ravel(fn(x))  # noqa: E731
    assert name in primitive_names(jax.make_jaxpr(f)(jnp.asarray(POINTS[0]))), f"the case does not use {name}"
    fell_back = _record(monkeypatch, ScalarTarget, "fallback")
    g = scalarize(f)
    for x in points or POINTS:
        x = jnp.asarray(x)
        np.testing.assert_allclose(g(x), f(x), rtol=RTOL, atol=RTOL)
        np.testing.assert_allclose(_jac(g, name)(x), _jac(f, name)(x), rtol=DTOL, atol=DTOL)
    # handled by its rule: no fallback, except custom derivatives, which are kept (bound as they are)
    assert set(fell_back) == ({name} if name in CUSTOM_DERIVATIVE else set()), fell_back
    program = primitive_names(jax.make_jaxpr(g)(jnp.asarray(POINTS[0])))
    if name in ELEMENTWISE or name in CUSTOM_DERIVATIVE:
        assert name in program, program  # bound scalar by scalar / kept
    elif name in CALLS:
        assert name not in program, program  # inlined


@pytest.mark.parametrize("name", sorted(SUPPORTED))
def test_primitive_through_casadi(name, monkeypatch):
    fn, points = CASES[name]
    f = lambda x: jnp.ravel(fn(x))  # noqa: E731
    symbolic = _record(monkeypatch, CasadiTarget, "constant_equation")
    xs = ca.SX.sym("x", 4)
    out = to_sx(translate(f, sx_elements(xs), label=f"case {name}"))
    fx = ca.Function("f", [xs], [out])
    jx = ca.Function("jf", [xs], [ca.jacobian(out, xs)])
    if name != "iota":  # iota has no operands: always constant
        assert name in symbolic, f"{name} was only met with constant operands"
    for x in points or POINTS:
        want = np.asarray(f(jnp.asarray(x)))
        np.testing.assert_allclose(np.asarray(fx(x)).ravel(), want, rtol=RTOL, atol=RTOL)
        np.testing.assert_allclose(np.asarray(jx(x)), np.asarray(_jac(f, name)(jnp.asarray(x))), rtol=DTOL, atol=DTOL)


# ---------------------------------------------------------------------- the fallback
def _cumsum(x):
    return jnp.cumsum(x) * x


def _cond(x):
    return jax.lax.cond(x[0] > 0.5, lambda v: jnp.sin(v), lambda v: v**2, x)


def _traced_gather(x):
    return x[jnp.clip((4 * x).astype(jnp.int32), 0, 3)] * x


def _while(x):
    return jax.lax.fori_loop(0, jnp.int32(3) + (x[0] > 2.0), lambda i, v: jnp.sin(v) + v, x)


FALLBACK = {"cumsum": _cumsum, "cond": _cond, "gather": _traced_gather, "while": _while}


@pytest.mark.parametrize("name", sorted(FALLBACK))
def test_fallback_scalarizer_binds_the_original_primitive(name, monkeypatch):
    """The scalarizer's fallback binds the primitive on re-assembled arrays: exact values and
    derivatives, and the primitive stays in the scalar program (for a gather: its indices are traced)."""
    f = FALLBACK[name]
    fell_back = _record(monkeypatch, ScalarTarget, "fallback")
    g = scalarize(f)
    for x in POINTS:
        x = jnp.asarray(x)
        np.testing.assert_allclose(g(x), f(x), rtol=RTOL, atol=RTOL)
        np.testing.assert_allclose(jax.jacfwd(g)(x), jax.jacfwd(f)(x), rtol=DTOL, atol=DTOL)
    assert name in fell_back
    assert name in primitive_names(jax.make_jaxpr(g)(jnp.asarray(POINTS[0])))


@pytest.mark.parametrize("name", sorted(FALLBACK))
def test_fallback_casadi_raises_naming_primitive_and_line(name):
    f = FALLBACK[name]
    with pytest.raises(UnsupportedPrimitiveError) as info:
        translate(f, sx_elements(ca.SX.sym("x", 4)), label=f"fallback {name}")
    err = info.value
    assert err.primitive == name and err.function == f"fallback {name}"
    msg = str(err)
    assert f"primitive '{name}' in fallback {name}" in msg and "not supported by the CasADi translation" in msg
    assert re.search(r"test_jaxpr_conformance\.py:\d+", msg), msg  # the user's source line
    assert isinstance(err, NotImplementedError)


# ---------------------------------------------------------------------- custom_jvp kept by the scalarizer
@jax.custom_jvp
def _clipped_identity(x):
    return x


_clipped_identity.defjvp(lambda p, t: (p[0], jnp.clip(t[0], -0.1, 0.1)))  # not the body's derivative


def test_scalarizer_keeps_custom_jvp_rules():
    """A custom rule that is *not* the derivative of its body: the scalarized function's derivatives
    follow the rule (as the original's do), so the custom_jvp_call was kept, not inlined."""
    f = lambda x: _clipped_identity(x) * 2.0 + jnp.sinc(x - x[0])  # noqa: E731
    g = scalarize(f)
    x = jnp.asarray(POINTS[0])
    J = jax.jacfwd(g)(x)
    np.testing.assert_allclose(J, jax.jacfwd(f)(x), rtol=DTOL, atol=DTOL)
    assert "custom_jvp_call" in primitive_names(jax.make_jaxpr(g)(x))
    # the body's derivative would be 2 on the diagonal; the rule clips the unit tangent to 0.1
    assert abs(J[1, 1] - (0.2 + jax.grad(jnp.sinc)(x[1] - x[0]))) < 1e-12
