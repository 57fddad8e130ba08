"""Tests of jaxlag.fastmath (fast float64 sin/cos) and jaxlag.trace (jaxpr rewriting, fast_math)."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxlag import fastmath  # noqa: E402
from jaxlag.trace import (  # noqa: E402
    bind_default,
    eval_jaxpr_with,
    fast_math,
    inline_rules,
    primitive_names,
)

mpmath = pytest.importorskip("mpmath")

_sincos_jit = jax.jit(fastmath.sincos)


def _ulp_errors(x, got, fn):
    """|got - fn(x)| in units of the last place of the correctly rounded result (mpmath, 120 bits)."""
    with mpmath.workprec(120):
        out = np.empty(len(x))
        for i, (xi, gi) in enumerate(zip(np.asarray(x).tolist(), np.asarray(got).tolist(), strict=True)):
            ref = fn(mpmath.mpf(xi))
            r = float(ref)
            ulp = np.spacing(abs(r)) if r != 0.0 else 5e-324
            out[i] = float(abs(mpmath.mpf(gi) - ref)) / ulp
    return out


def _check_ulp(x, bound=1.0):
    x = np.asarray(x, dtype=np.float64)
    s, c = (np.asarray(v) for v in _sincos_jit(jnp.asarray(x)))
    es, ec = _ulp_errors(x, s, mpmath.sin), _ulp_errors(x, c, mpmath.cos)
    assert es.max() < bound, (es.max(), x[es.argmax()])
    assert ec.max() < bound, (ec.max(), x[ec.argmax()])
    # sin/cos alone give the same bits as sincos
    np.testing.assert_array_equal(np.asarray(jax.jit(fastmath.sin)(x)), s)
    np.testing.assert_array_equal(np.asarray(jax.jit(fastmath.cos)(x)), c)
    return es.max(), ec.max()


# --------------------------------------------------------------------------------------------------
# accuracy
# --------------------------------------------------------------------------------------------------
def test_ulp_random_points():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1e4, 1e4, 4000), rng.uniform(-10.0, 10.0, 2000),
                        rng.uniform(-fastmath.FAST_MAX, fastmath.FAST_MAX, 1000),
                        np.exp(rng.uniform(np.log(1e-12), np.log(1e4), 1000)) * rng.choice([-1, 1], 1000)])
    _check_ulp(x)


def test_ulp_near_multiples_of_pi_over_2():
    # the nearest doubles to k*pi/2 (hardest for the reduction: the result is tiny for sin at even
    # k, cos at odd k) and their neighbours, for every k up to 1e4 / (pi/2), plus random large k
    rng = np.random.default_rng(1)
    ks = np.concatenate([np.arange(1, 6367), rng.integers(6367, 2**20, 1000)])
    with mpmath.workprec(120):
        near = np.array([float(k * mpmath.pi / 2) for k in ks.tolist()])
    x = np.concatenate([near, -near[:2000], np.nextafter(near[:1500], np.inf),
                        np.nextafter(near[:1500], 0.0)])
    _check_ulp(x)


def test_dense_grid_within_one_ulp_of_numpy():
    # two faithfully rounded results (error < 1 ulp each) differ by at most one ulp
    x = np.linspace(-1e4, 1e4, 1_000_003)
    s, c = (np.asarray(v) for v in _sincos_jit(jnp.asarray(x)))
    for got, ref in ((s, np.sin(x)), (c, np.cos(x))):
        ulp = np.spacing(np.maximum(np.abs(got), np.abs(ref)))
        assert np.max(np.abs(got - ref) / ulp) <= 1.0


def test_special_values():
    x = jnp.array([0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-20, 2.0**-27, jnp.nan, jnp.inf, -jnp.inf])
    s, c = (np.asarray(v) for v in _sincos_jit(x))
    xs = np.asarray(x)
    np.testing.assert_array_equal(s[:7], xs[:7])
    assert np.signbit(s[1]) and not np.signbit(s[0]) and np.signbit(s[3])
    np.testing.assert_array_equal(c[:7], np.ones(7))
    assert np.all(np.isnan(s[7:])) and np.all(np.isnan(c[7:]))
    # eager (not jitted) calls, Python scalars
    assert float(fastmath.sin(0.0)) == 0.0 and float(fastmath.cos(0.0)) == 1.0
    assert np.signbit(float(fastmath.sin(-0.0)))


def test_beyond_fast_max_degrades_gracefully():
    rng = np.random.default_rng(3)
    x = np.exp(rng.uniform(np.log(fastmath.FAST_MAX), np.log(fastmath.NAN_FROM), 2000))
    x = np.concatenate([[2e6, -3.3e6, 1e7, 1e8, 1e10, 1e15, -np.nextafter(fastmath.NAN_FROM, 0)],
                        x * rng.choice([-1, 1], x.size)])
    s, c = (np.asarray(v) for v in _sincos_jit(jnp.asarray(x)))
    assert np.all(np.abs(s) <= 1.0) and np.all(np.abs(c) <= 1.0)
    # the guaranteed bound (without FMA contraction); with FMA the errors are far smaller
    np.testing.assert_array_less(np.abs(s - np.sin(x)), np.abs(x) * 2.0**-51)
    np.testing.assert_array_less(np.abs(c - np.cos(x)), np.abs(x) * 2.0**-51)
    big = np.array([fastmath.NAN_FROM, -fastmath.NAN_FROM, 1e16, 1e300, -1.7e308])
    assert all(np.all(np.isnan(np.asarray(v))) for v in _sincos_jit(jnp.asarray(big)))


def test_other_dtypes_pass_through_to_jnp():
    x32 = jnp.linspace(-5, 5, 101, dtype=jnp.float32)
    assert fastmath.sin(x32).dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(fastmath.sin(x32)), np.asarray(jnp.sin(x32)))
    np.testing.assert_array_equal(np.asarray(fastmath.cos(x32)), np.asarray(jnp.cos(x32)))
    xi = jnp.arange(5)
    np.testing.assert_allclose(np.asarray(fastmath.sin(xi)), np.asarray(jnp.sin(xi)))
    assert "sin" in primitive_names(jax.make_jaxpr(fastmath.sin)(x32))
    assert "sin" not in primitive_names(jax.make_jaxpr(fastmath.sin)(jnp.ones(3)))


# --------------------------------------------------------------------------------------------------
# derivatives of the fast functions
# --------------------------------------------------------------------------------------------------
def _nth(f, n):
    for _ in range(n):
        f = jax.grad(f)
    return f


def _derivative_suite(fn, x):
    """Orders 1-4 (vmapped grads), jacfwd, jacrev and hessian of ``fn`` at ``x``, as one program."""
    out = [jax.vmap(_nth(fn, n))(x) for n in range(1, 5)]
    out += [jax.jacfwd(fn)(x), jax.jacrev(fn)(x), jax.hessian(lambda v: fn(v).sum())(x)]
    return out


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_derivatives_match_jnp(name):
    fast, ref = getattr(fastmath, name), getattr(jnp, name)
    x = jnp.linspace(-20.0, 20.0, 37)
    got = jax.jit(lambda v: _derivative_suite(fast, v))(x)
    want = jax.jit(lambda v: _derivative_suite(ref, v))(x)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-15, atol=1e-15)
    # the derivative programs use the fast functions too
    assert not primitive_names(jax.make_jaxpr(lambda v: _derivative_suite(fast, v))(x)) & {"sin", "cos"}


def test_sincos_derivatives():
    x = jnp.linspace(-3.0, 3.0, 11)

    def f(v):
        s, c = fastmath.sincos(v)
        return jnp.sum(s * c + 2 * s - c**3)

    def g(v):
        return jnp.sum(jnp.sin(v) * jnp.cos(v) + 2 * jnp.sin(v) - jnp.cos(v) ** 3)

    both = jax.jit(lambda h, v: (jax.grad(h)(v), jax.hessian(h)(v)), static_argnums=0)
    for a, b in zip(both(f, x), both(g, x), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
    _, t = jax.jit(lambda v: jax.jvp(fastmath.sincos, (v,), (jnp.ones_like(v),)))(x)
    np.testing.assert_allclose(t[0], jnp.cos(x), rtol=1e-15)
    np.testing.assert_allclose(t[1], -jnp.sin(x), rtol=1e-15)


# --------------------------------------------------------------------------------------------------
# the interpreter and fast_math
# --------------------------------------------------------------------------------------------------
def _no_trig(closed):
    return not primitive_names(closed) & {"sin", "cos"}


@jax.jit
def _inner(x):
    return jnp.sin(x) * jnp.cos(2.0 * x)


@jax.custom_jvp
def _user_cj(x, n):
    return jnp.sin(x) * n


@_user_cj.defjvp
def _user_cj_jvp(primals, tangents):
    (x, n), (tx, _) = primals, tangents
    return _user_cj(x, n), jnp.cos(x) * n * tx


@jax.custom_vjp
def _user_cv(x):
    return jnp.cos(x)


_user_cv.defvjp(lambda x: (jnp.cos(x), jnp.sin(x)), lambda s, ct: (-s * ct,))


def _f_nested(x):
    y = _inner(x)
    y = jax.nn.softplus(y) + jnp.sinc(y) + jax.nn.relu(y) + _user_cj(y, 3)
    y = jax.lax.cond(x[0] > 0, jnp.sin, jnp.cos, y)
    y = jax.checkpoint(lambda z: jnp.sin(z) * z)(y)

    def body(c, xx):
        return c * 0.5 + jnp.sin(xx), jnp.cos(c) * xx

    c, ys = jax.lax.scan(body, 0.0, y)
    z = jax.lax.fori_loop(0, 3, lambda i, v: jnp.cos(v) + i, c)
    return c + ys.sum() + z + jnp.sum(jnp.cos(x) ** 2)


def _f_while(x):
    def body(s):
        return s[0] + 1, jnp.sin(s[1]) + 0.1 * jnp.cos(s[1])

    return jax.lax.while_loop(lambda s: s[0] < 4, body, (0, x))[1].sum()


_X = jnp.array([0.3, 1.2, -2.0])


def _close(a, b, rtol, atol=0.0):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)


def test_fast_math_values_and_no_trig_primitives():
    ff, fw = fast_math(_f_nested), fast_math(_f_while)  # values: see the next test
    _close(fast_math(_inner)(_X), _inner(_X), 1e-15)  # eager (un-jitted) use works too
    _close(jax.jit(fw)(_X), _f_while(_X), 1e-14)
    assert not _no_trig(jax.make_jaxpr(_f_nested)(_X))
    assert _no_trig(jax.make_jaxpr(ff)(_X))
    assert _no_trig(jax.make_jaxpr(fw)(_X))
    # the derivative programs (custom_jvp rules expanded) have no slow sin/cos either
    assert _no_trig(jax.make_jaxpr(jax.hessian(ff))(_X))
    # structure is kept: jit, cond, scan, checkpoint, custom_jvp are still there
    assert {"jit", "cond", "scan", "remat2", "custom_jvp_call"} <= primitive_names(jax.make_jaxpr(ff)(_X))
    assert "while" in primitive_names(jax.make_jaxpr(fw)(_X))


def test_fast_math_derivatives_and_vmap_match():
    xs = jnp.stack([_X, -_X, 0.1 * _X, 3.0 * _X])

    def suite(f):  # values and gradients, under jit and vmap
        return jax.jit(jax.vmap(jax.value_and_grad(f)))

    _close(suite(fast_math(_f_nested))(xs), suite(_f_nested)(xs), 1e-12, 1e-13)
    d = jax.jit(jax.jacfwd(jax.jacfwd(fast_math(_f_while))))(_X)  # while: forward mode only
    _close(d, jax.jit(jax.jacfwd(jax.jacfwd(_f_while)))(_X), 1e-12, 1e-13)


def test_custom_derivative_rules_are_kept():
    # relu'(0) = 0 and sinc's derivatives at 0 come from their custom_jvp rules, not from the body
    fns = (jax.nn.relu, jnp.sinc, lambda x: jnp.sinc(x) * jnp.cos(x), jax.nn.softplus,
           lambda x: _user_cj(x, 3))  # user custom_jvp with an integer argument (float0 tangent)

    def d12(x, wrap):
        out = []
        for f in map(wrap, fns):
            out += [jax.vmap(jax.grad(f))(x), jax.vmap(jax.grad(jax.grad(f)))(x)]
        return out

    x = jnp.array([0.0, 0.7, -1.3])
    _close(jax.jit(d12, static_argnums=1)(x, fast_math), jax.jit(d12, static_argnums=1)(x, lambda f: f),
           1e-14, 1e-15)
    # custom_vjp: primal and fwd rewritten, bwd kept
    h = lambda x: _user_cv(x).sum()  # noqa: E731
    _close(jax.jit(jax.grad(fast_math(h)))(_X), jax.grad(h)(_X), 1e-15)
    assert _no_trig(jax.make_jaxpr(jax.grad(fast_math(h)))(_X))


def test_lagrangian_hessian_matches():
    def L(q, qd, p):
        return 0.5 * p["m"] * qd @ qd + jnp.cos(q[0]) * qd[0] * qd[1] - p["g"] * jnp.sin(q[1])

    def second(L):
        def f(q, qd, p):
            return (jax.hessian(L, argnums=0)(q, qd, p), jax.hessian(L, argnums=1)(q, qd, p),
                    jax.jacfwd(jax.grad(L, argnums=1), argnums=0)(q, qd, p))  # as in the EoM
        return jax.jit(f)

    q, qd, p = jnp.array([0.3, -0.7]), jnp.array([1.1, 0.4]), {"m": 2.0, "g": 9.81}
    FL = fast_math(L)
    for got, want in zip(second(FL)(q, qd, p), second(L)(q, qd, p), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-300)
    assert _no_trig(jax.make_jaxpr(jax.hessian(FL, argnums=(0, 1)))(q, qd, p))
    # batched over states
    Q = jnp.stack([q, -q, 2 * q])
    vh = lambda L: jax.jit(jax.vmap(jax.hessian(L, argnums=0), (0, 0, None)))  # noqa: E731
    np.testing.assert_allclose(vh(FL)(Q, Q, p), vh(L)(Q, Q, p), rtol=1e-15, atol=1e-300)


def test_float32_left_alone_and_pytrees():
    x32 = _X.astype(jnp.float32)
    f = fast_math(lambda x: jnp.sin(x) + jnp.cos(x.astype(jnp.float64)))
    names = primitive_names(jax.make_jaxpr(f)(x32))
    assert "sin" in names and "cos" not in names

    def k(d, tag, *, scale):
        assert tag == "static"
        return {"a": jnp.sin(d["q"]) * scale, "b": [jnp.cos(d["p"])]}

    out = fast_math(k)({"q": _X, "p": 1.0}, "static", scale=2.0)
    np.testing.assert_allclose(out["a"], 2.0 * jnp.sin(_X), rtol=1e-15)
    np.testing.assert_allclose(out["b"][0], jnp.cos(1.0), rtol=1e-15)
    g = fast_math(lambda n, x: jnp.sin(x) * sum(range(n)), static_argnums=0)
    np.testing.assert_allclose(g(3, _X), 3 * jnp.sin(_X), rtol=1e-15)


def test_eval_jaxpr_with_generic_rules():
    closed = jax.make_jaxpr(_f_nested)(_X)
    want = jax.jit(_f_nested)(_X)
    # no rules: identity
    ident = jax.jit(lambda x: eval_jaxpr_with(closed.jaxpr, closed.consts, [x])[0])
    np.testing.assert_array_equal(ident(_X), want)
    np.testing.assert_array_equal(jax.jit(lambda x: eval_jaxpr_with(closed, (), [x])[0])(_X), want)
    # a rule by name sees every top-level mul; inline_rules descends into jit / custom_jvp bodies
    seen = []

    def mul_rule(a, b, **params):
        seen.append(1)
        return bind_default(jax.extend.core.primitives.mul_p, a, b, **params)

    out = jax.jit(lambda x: eval_jaxpr_with(closed, (), [x], inline_rules({"mul": mul_rule})))(_X)
    np.testing.assert_allclose(out[0], want, rtol=1e-14)
    assert len(seen) >= 5
    inl = jax.make_jaxpr(lambda x: eval_jaxpr_with(closed, (), [x], inline_rules()))(_X)
    names = primitive_names(inl)
    assert "jit" not in names and "custom_jvp_call" not in names and "remat2" not in names
