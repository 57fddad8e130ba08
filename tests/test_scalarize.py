"""``jaxlag.scalarize``: the scalar program equals the original function, and its simplification
(folding, shared subexpressions) shrinks the program without changing a value or a derivative.

References: the original (unscalarized) JAX function for every model of the registry, and the
hand-written cart-pendulum closed form of ``conftest.py``.
"""

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from jaxlag.scalarize import scalarize


def _point(system, seed):
    rng = np.random.default_rng(seed)
    n = system.n
    y = jnp.asarray(np.concatenate([rng.uniform(-1.0, 1.0, n), rng.uniform(-2.0, 2.0, n)]))
    u = jnp.asarray(rng.uniform(-1.0, 1.0, system.n_inputs))
    params = {k: jnp.asarray(float(v) * (1.0 + 0.1 * rng.uniform(-1.0, 1.0))) for k, v in system.defaults.items()}
    return y, params, u


def _counts(fun, *args):
    return collections.Counter(e.primitive.name for e in jax.make_jaxpr(fun)(*args).jaxpr.eqns)


@pytest.mark.parametrize("name", sorted(jaxlag.models.REGISTRY))
def test_simplified_rhs_equals_original(name):
    """Every registered model: the simplified scalar rhs and its Jacobians equal ``system.rhs``'s."""
    system = jaxlag.models.REGISTRY[name]()
    fast = scalarize(system.rhs)

    @jax.jit
    def both(y, params, u):
        jacs = [
            jax.jacfwd(lambda y_, p_, f=f: f(0.3, y_, p_, u), argnums=(0, 1))(y, params) for f in (fast, system.rhs)
        ]
        return fast(0.3, y, params, u), system.rhs(0.3, y, params, u), jacs

    for seed in range(3):
        y, params, u = _point(system, seed)
        out, ref, (jac, jref) = both(y, params, u)
        np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-13)
        for a, b in zip(jax.tree_util.tree_leaves(jac), jax.tree_util.tree_leaves(jref), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11)


def test_cart_rhs_matches_closed_form_and_shrinks(cart, closed_form):
    """The cart-pendulum's simplified program is the closed form's accelerations, evaluates sin θ and
    cos θ once each, and has fewer equations than the element-by-element translation."""
    y, params, u = _point(cart, 7)
    plain = scalarize(cart.rhs, simplify=False)
    fast = scalarize(cart.rhs)
    out = np.asarray(fast(0.0, y, params, u))
    p = {k: float(v) for k, v in params.items()}
    acc = closed_form.accelerations(np.asarray(y[:2]), np.asarray(y[2:]), p, np.asarray(u))
    np.testing.assert_allclose(out[2:], acc, rtol=1e-12)
    np.testing.assert_allclose(out, plain(0.0, y, params, u), rtol=1e-14, atol=1e-15)
    c_fast = _counts(fast, 0.0, y, params, u)
    c_plain = _counts(plain, 0.0, y, params, u)
    assert c_fast["sin"] == 1 and c_fast["cos"] == 1, c_fast
    assert c_plain["sin"] + c_plain["cos"] > 2, c_plain
    assert sum(c_fast.values()) < 0.7 * sum(c_plain.values()), (c_fast, c_plain)


def test_shared_subexpressions_are_not_merged_across_different_operations():
    """Sharing keys on primitive, parameters and operands: x², x³, sin x, cos x, x·y and x·2 stay
    distinct, while a repeated sin x (and y·x for x·y) is computed once."""

    def f(x, y):
        v = jnp.stack([x, y])
        return jnp.stack(
            [
                x**2,
                x**3,
                jnp.sin(x),
                jnp.cos(x),
                x * y,
                2.0 * x,
                jnp.sin(x) + jnp.sin(x),
                y * x,
                jnp.dot(v, v),
                jnp.sum(v * jnp.array([0.0, 1.0])),
            ]
        )

    x, y = jnp.asarray(0.7), jnp.asarray(-1.3)
    g = scalarize(f)
    np.testing.assert_allclose(g(x, y), f(x, y), rtol=1e-15)
    c = _counts(g, x, y)
    assert c["sin"] == 1 and c["cos"] == 1
    assert c["integer_pow"] == 2
    # x·y once (shared with y·x), x·x and y·y of the dot, 2·x; the product with the structural 0 folds
    assert c["mul"] == 4, c


def test_custom_jvp_calls_are_rebound():
    """custom_jvp functions (here jaxlag.fastmath's sin, which the fast-trig rules put into scalarized
    vector fields, whose Jacobians are scalarized again) stay custom_jvp_call equations; the scalarizer
    evaluates them by the original primitive with its bind parameters (the rule's functions). Checked
    against NumPy, and the custom derivative must survive (d/dx of sin(x)·x = cos(x)·x + sin(x))."""
    from jaxlag import fastmath

    f = lambda x: fastmath.sin(x) * x
    assert "custom_jvp_call" in str(jax.make_jaxpr(f)(jnp.array([0.3, 1.1])))  # nested in its jit
    x = np.array([0.3, 1.1, -2.0])
    g = scalarize(f)
    np.testing.assert_allclose(np.asarray(g(jnp.asarray(x))), np.sin(x) * x, rtol=1e-15, atol=1e-16)
    d = jax.vmap(jax.grad(lambda v: g(v[None])[0]))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(d), np.cos(x) * x + np.sin(x), rtol=1e-14)


def test_no_dead_equations_in_the_scalarized_program(cart):
    """The scalar translation of an autodiff program keeps primals that nothing uses (the Lagrangian's
    value inside its own derivatives); they are removed, so every equation of the replayed program feeds
    an output. A dead sin, computed and dropped by hand, must go too, with the result unchanged."""

    def f(x):
        _ = jnp.sin(x) * 3.0  # dead
        return x * 2.0 + jnp.cos(x)

    g = scalarize(f)
    x = jnp.array([0.3, -1.2])
    np.testing.assert_array_equal(np.asarray(g(x)), np.asarray(f(x)))
    names = [e.primitive.name for e in jax.make_jaxpr(g)(x).jaxpr.eqns]
    assert "sin" not in names and "cos" in names

    rhs = scalarize(cart.rhs)
    params = dict(cart.defaults)
    jaxpr = jax.make_jaxpr(rhs)(0.0, jnp.array([0.1, 0.2, 0.3, 0.4]), params, jnp.array([0.5, -0.2])).jaxpr
    used = {v for e in jaxpr.eqns for v in e.invars if not isinstance(v, jax.extend.core.Literal)}
    used |= set(jaxpr.outvars)
    dead = [e.primitive.name for e in jaxpr.eqns if not any(v in used for v in e.outvars)]
    assert not dead, dead
