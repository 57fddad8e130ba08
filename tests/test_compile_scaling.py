"""Compile-time scaling with the number of degrees of freedom (issue 19, item 6), pinned by program sizes,
not timings: the scalarized vector field of an N-link chain, one copy of it in the RK4 loop of a large
model (the stage loop), and one reverse sweep per loop iteration for its field Jacobians (the row loop).
Values against independent references: JAX differentiating a plain ``lax.scan`` of RK4 steps written here.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core as jcore

from benchmarks.dof_scaling import chain
from jaxlag import integrators as _int
from jaxlag import sensitivity as sens
from jaxlag.simulate import scalar_rhs


def _eqns(closed) -> int:
    """All equations of a jaxpr, sub-jaxprs included."""
    stack, total = [closed.jaxpr], 0
    while stack:
        j = stack.pop()
        total += len(j.eqns)
        for e in j.eqns:
            stack.extend(jcore.jaxprs_in_params(e.params))
    return total


def _loop_bodies(closed) -> list[int]:
    """Equation counts of every scan body (sub-jaxprs included), largest first."""
    out, stack = [], [closed.jaxpr]
    while stack:
        j = stack.pop()
        for e in j.eqns:
            subs = list(jcore.jaxprs_in_params(e.params))
            if e.primitive.name == "scan":
                out += [_eqns(jcore.ClosedJaxpr(s, ())) for s in subs]
            stack.extend(subs)
    return sorted(out, reverse=True)


def _case(n, substeps=2, T=0.4, rate=50.0):
    s = chain(n)
    free = tuple(f"m{i}" for i in range(1, n + 1)) + tuple(f"b{i}" for i in range(1, n + 1))
    fixed = {k: v for k, v in s.defaults.items() if k not in free}
    ts = jnp.linspace(0.0, T, round(T * rate) + 1)
    u = jnp.stack([0.2 * jnp.sin((i + 1) * 3.0 * ts) for i in range(n)], axis=1)
    sig = __import__("jaxlag").Signal(ts, u)
    t_st, t_ref = _int.stage_times(ts, substeps)
    U = jax.vmap(sig.evaluate)(t_st.ravel(), t_ref.ravel()).reshape(ts.shape[0] - 1, -1)
    y0 = jnp.concatenate([jnp.linspace(0.3, -0.2, n), jnp.linspace(-0.5, 0.4, n)])
    theta = jnp.asarray([s.defaults[k] for k in free])
    return s, free, fixed, ts, U, y0, theta


@pytest.fixture(scope="module")
def chain4():
    return _case(4)


def _paths(s, free, fixed, ts, U, substeps):
    rhs = scalar_rhs(s, False)
    path = sens.rk4_path(rhs, substeps, jac_rhs=scalar_rhs(s, True), second_order=s.n)

    def custom(th, y0):
        return path(dict(fixed, **dict(zip(free, th, strict=True))), y0, ts[:-1], ts[1:], U)

    def plain(th, y0):  # the reference: RK4 steps in an ordinary scan, differentiated by JAX
        params = dict(fixed, **dict(zip(free, th, strict=True)))

        def body(y, xs):
            t0, t1, Ui = xs
            y = _int.rk4_advance(lambda t, y_, u: s.rhs(t, y_, params, u), t0, t1, y, substeps, Ui)
            return y, y

        return jax.lax.scan(body, y0, (ts[:-1], ts[1:], U))[1]

    return custom, plain


def test_scalarized_chain_sizes_grow_about_quadratically():
    """Equations of the scalarized vector field of the N-link chain (pinned: measured 65, 193, 353, 545;
    a growth beyond ~N² would show here first)."""
    sizes = {}
    for n in (1, 2, 4):
        s = chain(n)
        p = {k: jnp.asarray(v) for k, v in s.defaults.items()}
        sizes[n] = len(jax.make_jaxpr(scalar_rhs(s))(0.0, jnp.full(2 * n, 0.1), p, jnp.zeros(n)).jaxpr.eqns)
    assert sizes[4] <= 560, sizes
    assert sizes[4] / sizes[2] <= 2.0**2.0, sizes  # (4/2)^2


def test_large_field_is_one_copy_per_loop_and_one_row_per_iteration(chain4):
    """The 4-link chain (545 equations, substeps=2): the recorded RK4 loop holds the vector field once,
    not 4·substeps = 8 times, and the field-Jacobian loop one reverse sweep (pinned sizes)."""
    s, free, fixed, ts, U, y0, theta = chain4
    p = {k: jnp.asarray(v) for k, v in s.defaults.items()}
    n_rhs = len(jax.make_jaxpr(scalar_rhs(s))(0.0, y0, p, jnp.zeros(4)).jaxpr.eqns)
    custom, _ = _paths(s, free, fixed, ts, U, 2)
    jx = jax.make_jaxpr(jax.jacfwd(custom))(theta, y0)
    bodies = _loop_bodies(jx)
    assert sens._use_stage_loop(scalar_rhs(s), p, y0, ts[:-1], U, 2)
    assert sens._use_row_loop(scalar_rhs(s, True), p, y0, ts[:-1], U, 2)
    # the largest bodies: the Jacobian row (one reverse sweep: pinned, 2 274 at this commit, against 4 500
    # for all four rows in one body), then the recorded primal loop with one copy of the rhs (8 unrolled)
    assert bodies[0] <= 2400, (bodies[:4], n_rhs)
    assert n_rhs <= bodies[1] < 2 * n_rhs, (bodies[:4], n_rhs)
    assert _eqns(jx) <= 3350, _eqns(jx)  # pinned: 3 189 at this commit


def test_stage_and_row_loops_match_the_plain_scan(chain4):
    """Values and derivatives of the looped path equal JAX's differentiation of a plain RK4 scan."""
    s, free, fixed, ts, U, y0, theta = chain4
    custom, plain = _paths(s, free, fixed, ts, U, 2)
    np.testing.assert_allclose(jax.jit(custom)(theta, y0), jax.jit(plain)(theta, y0), rtol=1e-13, atol=1e-13)
    Jc = jax.jit(jax.jacfwd(custom, argnums=(0, 1)))(theta, y0)
    Jr = jax.jit(jax.jacfwd(plain, argnums=(0, 1)))(theta, y0)
    for a, b in zip(Jc, Jr, strict=True):
        assert float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b))) <= 1e-11


def test_small_fields_keep_the_unrolled_program():
    """The cart-pendulum (104 equations) stays below both thresholds: its programs are unchanged."""
    import jaxlag

    cart = jaxlag.models.cart_pendulum()
    p = {k: jnp.asarray(v) for k, v in cart.defaults.items()}
    y0, ts, U = jnp.zeros(4), jnp.linspace(0.0, 1.0, 11), jnp.zeros((10, 6))
    assert len(jax.make_jaxpr(scalar_rhs(cart))(0.0, y0, p, jnp.zeros(2)).jaxpr.eqns) == 104
    assert not sens._use_stage_loop(scalar_rhs(cart), p, y0, ts[:-1], U, 1)
    assert not sens._use_row_loop(scalar_rhs(cart, True), p, y0, ts[:-1], U, 1)
