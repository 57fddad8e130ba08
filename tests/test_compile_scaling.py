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


def _paths(s, free, fixed, ts, U, substeps, reference_field=None):
    """The looped path and its reference, an ordinary scan of RK4 steps over ``reference_field`` (default the
    system's own ``rhs``) differentiated by JAX."""
    rhs = scalar_rhs(s, False)
    field = s.rhs if reference_field is None else reference_field
    path = sens.rk4_path(rhs, substeps, jac_rhs=scalar_rhs(s, True), second_order=s.n)

    def custom(th, y0):
        return path(dict(fixed, **dict(zip(free, th, strict=True))), y0, ts[:-1], ts[1:], U)

    def plain(th, y0):  # the reference: RK4 steps in an ordinary scan, differentiated by JAX
        params = dict(fixed, **dict(zip(free, th, strict=True)))

        def body(y, xs):
            t0, t1, Ui = xs
            y = _int.rk4_advance(lambda t, y_, u: field(t, y_, params, u), t0, t1, y, substeps, Ui)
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


def test_stage_and_row_loops_match_the_plain_scan(monkeypatch):
    """Values and derivatives of the looped path equal JAX's differentiation of a plain RK4 scan. The 2-link
    chain (193 equations) with both thresholds lowered below its size takes the same looped path as a large
    field, at a fraction of the 4-link chain's compile time (the paths' arithmetic does not depend on size)."""
    monkeypatch.setattr(sens, "STAGE_LOOP_MIN_EQUATIONS", 100)
    monkeypatch.setattr(sens, "ROW_LOOP_MIN_EQUATIONS", 50)
    s, free, fixed, ts, U, y0, theta = _case(2)
    p = {k: jnp.asarray(v) for k, v in s.defaults.items()}
    assert sens._use_stage_loop(scalar_rhs(s), p, y0, ts[:-1], U, 2)
    assert sens._use_row_loop(scalar_rhs(s, True), p, y0, ts[:-1], U, 2)
    # the reference differentiates a plain scan of the same scalarized field (so that it isolates the loops'
    # bookkeeping; the scalarizer has its own conformance tests): 4x cheaper to compile than the autodiff EOM
    custom, plain = _paths(s, free, fixed, ts, U, 2, reference_field=scalar_rhs(s, False))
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


def test_scalarizer_builds_once_for_weak_and_strong_operands():
    """A weak-typed call (Python floats, e.g. a system's defaults under jit) reuses the program built for
    strongly typed operands of the same shape and dtype (the field-size probe of the stage loop), instead
    of scalarizing the field again."""
    from jaxlag.scalarize import scalarize

    traces = []
    f = scalarize(lambda x, p: (traces.append(1), x * p["a"] + jnp.sin(x))[1])
    spec = jax.ShapeDtypeStruct((), jnp.float64)
    jax.make_jaxpr(f)(spec, {"a": spec})
    out = jax.jit(f)(1.0, {"a": 2.0})  # weak-typed tracers
    assert len(traces) == 1
    np.testing.assert_allclose(float(out), 2.0 + np.sin(1.0), rtol=1e-15)


def test_check_state_mass_matrix_on_the_host_compiles_nothing():
    """LagrangianSystem.check_state (run by simulate on concrete inputs) evaluates the mass matrix by
    constant folding (jaxlag.scalarize.evaluate_on_host), not by an XLA program: equal to the double
    pendulum's closed form, and no program of the mass matrix is compiled."""
    from jaxlag.scalarize import evaluate_on_host

    s = chain(2)
    p = dict(s.defaults)
    q = np.array([0.3, -0.7])
    names = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda ev, d, **k: names.append(k.get("fun_name", "")) if ev.endswith("backend_compile_duration") else None
    )
    M = evaluate_on_host(s.mass_matrix, q, np.zeros(2), p)
    s.check_state(q, np.zeros(2), p)
    m1, m2, l1, c1, c2, I1, I2 = (p[k] for k in ("m1", "m2", "l1", "c1", "c2", "I1", "I2"))
    c = np.cos(q[1])
    ref = np.array(
        [
            [I1 + m1 * c1**2 + I2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * c), I2 + m2 * (c2**2 + l1 * c2 * c)],
            [I2 + m2 * (c2**2 + l1 * c2 * c), I2 + m2 * c2**2],
        ]
    )
    np.testing.assert_allclose(M, ref, rtol=1e-14, atol=1e-15)
    assert not [n for n in names if "mass_matrix" in n], names
    with pytest.raises(TypeError, match="tracer"):
        jax.jit(lambda x: evaluate_on_host(jnp.sin, x))(1.0)


def test_equation_error_compiles_the_inverse_dynamics_once():
    """fit_equation_error (affine residual: the linear path) compiles one program holding the inverse
    dynamics (the residual and its Jacobian together, for the start, the affinity check and the
    solution), and recovers the parameters of noise-free data of a 2-link chain."""
    import identification as idf
    from identification.equation_error import equation_error_data, fit_equation_error

    s = chain(2)
    p = dict(s.defaults)
    free = ["m1", "m2", "b1", "b2"]
    ts = np.linspace(0.0, 2.0, 201)
    u = np.stack([0.3 * np.sin(3.0 * ts), 0.2 * np.cos(2.0 * ts)], axis=1)
    exp = idf.synthetic_experiment(s, p, duration=2.0, rate=100.0, noise=0.0, inputs=u, substeps=4)
    q = np.stack([np.asarray(exp.observations[c]) for c in s.coordinates], axis=1)
    U = np.stack([np.asarray(exp.inputs[k]) for k in s.inputs], axis=1)
    d = equation_error_data(s, t=np.asarray(exp.t), q=q, u=U, window=21, order=6)
    big = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda ev, dur, **k: big.append(k.get("fun_name", "")) if ev.endswith("jaxpr_trace_duration") else None
    )
    res = fit_equation_error(s, d, guess={k: p[k] * 1.2 for k in free}, fixed={k: p[k] for k in p if k not in free})
    assert res.method == "linear"
    traced = [n for n in big if n in ("r_and_jac", "r_phys", "<lambda>")]
    assert traced == ["r_and_jac"], big
    for k in free:
        assert abs(res.params[k] / p[k] - 1.0) < 1e-3, (k, res.params[k], p[k])


@pytest.fixture(scope="module")
def arm6():
    from pathlib import Path

    from jaxlag import bodies

    return bodies.from_urdf((Path(__file__).parent / "robots" / "arm6.urdf").read_text(), coulomb=False)


def test_arm6_scalarized_field_size(arm6):
    """The 6-DOF spatial test arm's scalarized vector field (pinned: 4 206 equations at this commit, 4 541
    before its quarter-turn joint frames were made exact, 7 670 traced before scalarization)."""
    p = {k: jnp.asarray(v) for k, v in arm6.defaults.items()}
    n = len(jax.make_jaxpr(scalar_rhs(arm6))(0.0, jnp.full(12, 0.1), p, jnp.zeros(6)).jaxpr.eqns)
    assert n <= 4300, n
