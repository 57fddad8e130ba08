"""Tests of jaxlag.fastmath (fast float64 sin/cos) and of the fast-trig rules of the scalarizer
(``jaxlag.scalarize.FAST_TRIG``, the path of ``jaxlag.simulate(..., fast_math=True)``)."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxlag import fastmath  # noqa: E402
from jaxlag._jaxpr import primitive_names  # noqa: E402
from jaxlag.scalarize import FAST_TRIG, scalarize  # noqa: E402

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
    x = np.concatenate(
        [
            rng.uniform(-1e4, 1e4, 4000),
            rng.uniform(-10.0, 10.0, 2000),
            rng.uniform(-fastmath.FAST_MAX, fastmath.FAST_MAX, 1000),
            np.exp(rng.uniform(np.log(1e-12), np.log(1e4), 1000)) * rng.choice([-1, 1], 1000),
        ]
    )
    _check_ulp(x)


def test_ulp_near_multiples_of_pi_over_2():
    # the nearest doubles to k*pi/2 (hardest for the reduction: the result is tiny for sin at even
    # k, cos at odd k) and their neighbours, for every k up to 1e4 / (pi/2), plus random large k
    rng = np.random.default_rng(1)
    ks = np.concatenate([np.arange(1, 6367), rng.integers(6367, 2**20, 1000)])
    with mpmath.workprec(120):
        near = np.array([float(k * mpmath.pi / 2) for k in ks.tolist()])
    x = np.concatenate([near, -near[:2000], np.nextafter(near[:1500], np.inf), np.nextafter(near[:1500], 0.0)])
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
    x = np.concatenate(
        [[2e6, -3.3e6, 1e7, 1e8, 1e10, 1e15, -np.nextafter(fastmath.NAN_FROM, 0)], x * rng.choice([-1, 1], x.size)]
    )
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
# the fast-trig rules of the scalarizer
# --------------------------------------------------------------------------------------------------
def _no_trig(closed):
    return not primitive_names(closed) & {"sin", "cos"}


@jax.jit
def _inner(x):
    return jnp.sin(x) * jnp.cos(2.0 * x)


def _f(x):
    """sin/cos at top level, in a nested jit and in a checkpoint; a product that feeds both."""
    y = _inner(x)
    y = jax.checkpoint(lambda z: jnp.sin(z) * z)(y)
    return jnp.stack([jnp.sum(jnp.cos(x) ** 2 * y), jnp.sin(y[0] * x[1]) + jnp.cos(x[2])])


_X = jnp.array([0.3, 1.2, -2.0])


def test_fast_trig_values_derivatives_and_no_slow_trig():
    """scalarize(f, FAST_TRIG) equals f to an ulp-level tolerance, and so do its first and second
    derivatives (jacfwd, jacrev, jacfwd of jacfwd); neither the program nor its derivative programs
    call XLA's sin/cos (the fastmath custom_jvp rules use the fast functions again)."""
    g = scalarize(_f, FAST_TRIG)
    assert not _no_trig(jax.make_jaxpr(_f)(_X))
    assert _no_trig(jax.make_jaxpr(g)(_X))
    assert _no_trig(jax.make_jaxpr(jax.jacfwd(jax.jacfwd(g)))(_X))
    assert "custom_jvp_call" in primitive_names(jax.make_jaxpr(g)(_X))  # kept, not inlined

    def suite(h):
        return jax.jit(lambda x: (h(x), jax.jacfwd(h)(x), jax.jacrev(h)(x), jax.jacfwd(jax.jacfwd(h))(x)))

    xs = [_X, -_X, 0.1 * _X, 7.0 * _X]
    for x in xs:
        for got, want in zip(suite(g)(x), suite(_f)(x), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)


def test_fast_trig_on_a_vector_field_under_vmap(cart):
    """The cart-pendulum's rhs scalarized with FAST_TRIG (what ``simulate(fast_math=True)`` runs) equals
    ``cart.rhs`` under vmap, with its Jacobian, and calls no XLA sin/cos."""
    fast = scalarize(cart.rhs, FAST_TRIG)
    rng = np.random.default_rng(5)
    Y = jnp.asarray(rng.uniform(-3.0, 3.0, (16, 4)))
    u = jnp.array([0.4, -0.1])

    def both(f):
        return jax.jit(
            jax.vmap(lambda y: (f(0.0, y, cart.defaults, u), jax.jacfwd(lambda v: f(0.0, v, cart.defaults, u))(y)))
        )

    for got, want in zip(both(fast)(Y), both(cart.rhs)(Y), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    assert _no_trig(jax.make_jaxpr(lambda y: fast(0.0, y, cart.defaults, u))(Y[0]))


def test_fast_trig_guard_is_fastmaths():
    """One guard, fastmath's: float64 without an accuracy request is fast; float32 and an explicit
    ``accuracy=`` are bound as written (same values as jnp/lax)."""
    x32 = _X.astype(jnp.float32)
    g = scalarize(lambda x: jnp.sin(x) + jnp.cos(x.astype(jnp.float64)), FAST_TRIG)
    names = primitive_names(jax.make_jaxpr(g)(x32))
    assert "sin" in names and "cos" not in names
    np.testing.assert_allclose(g(x32), jnp.sin(x32) + jnp.cos(_X), rtol=1e-6)
    mode = jax.lax.AccuracyMode.HIGHEST
    h = scalarize(lambda x: jax.lax.sin(x, accuracy=mode) * jnp.cos(x), FAST_TRIG)
    jaxpr = jax.make_jaxpr(h)(_X)
    assert [e.params["accuracy"] for e in jaxpr.jaxpr.eqns if e.primitive.name == "sin"] == [mode] * 3
    assert "cos" not in primitive_names(jaxpr)
    np.testing.assert_allclose(h(_X), jnp.sin(_X) * jnp.cos(_X), rtol=1e-15)
    np.testing.assert_array_equal(fastmath.cos(_X, accuracy=mode), jax.lax.cos(_X, accuracy=mode))


def test_scalarize_rejects_rules_it_would_not_use():
    with pytest.raises(ValueError, match=r"rules for \['cumsum'\], which are not element-wise"):
        scalarize(jnp.cumsum, {"cumsum": lambda x, **_: x})
    with pytest.raises(TypeError, match=r"rules for \['sin'\] are not callable"):
        scalarize(jnp.sin, {"sin": 1.0})


def test_fast_math_batch_is_struct_of_arrays_without_libm_trig(cart):
    """``fast_math=True`` under ``vmap`` with per-trajectory parameters (the batch-estimation case): the
    compiled time loop carries the state as separate ``(B,)`` arrays (batch axis innermost, contiguous)
    and holds no XLA sin/cos (no libm calls), and the positions equal the plain-jnp path (autodiff EOM,
    not scalarized, libm trig) to 1e-12; the IEEE program keeps its sin/cos (the check can fail)."""
    import jaxlag
    from jaxlag.simulate import FAST_MATH_COMPILER_OPTIONS

    B, N = 8, 40
    rng = np.random.default_rng(11)
    ts = jnp.linspace(0.0, 0.4, N + 1)
    sig = jaxlag.Signal(ts, jnp.asarray(rng.uniform(-1.0, 1.0, (N + 1, cart.n_inputs))))
    params = {k: jnp.asarray(v * (1.0 + 0.1 * rng.uniform(-1.0, 1.0, B))) for k, v in cart.defaults.items()}
    q0 = jnp.asarray(rng.uniform(-1.0, 1.0, (B, 2)))
    qd0 = jnp.asarray(rng.uniform(-1.0, 1.0, (B, 2)))

    def compiled(fast, scalar=True):
        opts = FAST_MATH_COMPILER_OPTIONS if fast else None
        one = lambda p, q, v: jaxlag.simulate_core(cart, p, q, v, ts, sig, fast_math=fast, scalar=scalar).q
        return jax.jit(jax.vmap(one), compiler_options=opts).lower(params, q0, qd0).compile()

    fast, ieee, plain = compiled(True), compiled(False), compiled(False, scalar=False)
    ref = plain(params, q0, qd0)
    np.testing.assert_allclose(fast(params, q0, qd0), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ieee(params, q0, qd0), ref, rtol=0, atol=1e-12)
    loops = [ln for ln in fast.as_text().splitlines() if " while(" in ln and f"f64[{N},{B}]" in ln]
    assert loops, "no time loop with per-component (N, B) outputs in the fast program"
    assert all(f"f64[{B},4]" not in ln and f"f64[{B},2]" not in ln for ln in loops), loops
    assert not any(op in fast.as_text() for op in (" sine(", " cosine(")), "libm trig in the fast program"
    assert " sine(" in ieee.as_text() and " cosine(" in ieee.as_text()
    # the public front door takes the same path for one trajectory (same values)
    one = {k: float(v[0]) for k, v in params.items()}
    traj = jaxlag.simulate(system=cart, params=one, q0=q0[0], qd0=qd0[0], ts=ts, inputs=sig, fast_math=True)
    np.testing.assert_allclose(traj.q, ref[0], rtol=0, atol=1e-12)
