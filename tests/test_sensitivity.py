"""The custom forward sensitivities of the RK4 path (jaxlag.sensitivity) against independent references:
the analytic derivative of the discrete RK4 map of a linear ODE, central finite differences, and JAX's
own differentiation of a plain ``lax.scan`` written here."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from jaxlag import integrators as _int
from jaxlag.sensitivity import linear_recurrence, rk4_path
from jaxlag.simulate import scalar_rhs


def plain_scan(rhs, substeps, params, y0, t0s, t1s, U):
    """Reference: RK4 in an ordinary scan (what simulate did before the custom derivative)."""

    def body(y, xs):
        t0, t1, Ui = xs
        y = _int.rk4_advance(lambda t, y_, u: rhs(t, y_, params, u), t0, t1, y, substeps, Ui)
        return y, y

    return jax.lax.scan(body, y0, (t0s, t1s, U))[1]


def stage_inputs(u_fn, ts, substeps):
    t_st, t_ref = _int.stage_times(ts, substeps)
    return jax.vmap(u_fn)(t_st.ravel(), t_ref.ravel()).reshape(ts.shape[0] - 1, -1)


@pytest.fixture(scope="module")
def cart_case():
    cart = jaxlag.models.cart_pendulum()
    rhs = scalar_rhs(cart, False)
    ts = jnp.linspace(0.0, 2.0, 201)
    sig = jaxlag.Signal(ts, jnp.stack([jaxlag.multisine(ts, 2.0), 0.3 * jnp.cos(3.0 * ts)], axis=1))
    y0 = jnp.array([0.05, 0.4, -0.1, 0.2])
    free = ("m1", "m2", "k", "b")
    fixed = {k: v for k, v in cart.defaults.items() if k not in free}
    theta = jnp.array([cart.defaults[k] for k in free])

    def make(path_fn, substeps):
        U = stage_inputs(sig.evaluate, ts, substeps)

        def f(th, y0_):
            params = dict(fixed, **dict(zip(free, th, strict=True)))
            return path_fn(params, y0_, ts[:-1], ts[1:], U)

        return f

    return {"rhs": rhs, "ts": ts, "sig": sig, "y0": y0, "theta": theta, "make": make}


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


LAYOUTS = ("loop", "fused")  # the two layouts of the RK4 step Jacobians (jaxlag.sensitivity._step_jacobians)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize(("substeps", "second_order"), [(1, 2), (3, 2), (1, 0)])
def test_primal_bitwise_and_jacobian_matches_scan_differentiation(cart_case, substeps, second_order, layout):
    """``second_order=2``: the cart-pendulum's structure, as jaxlag declares it; 0: every row formed."""
    c = cart_case
    custom = c["make"](rk4_path(c["rhs"], substeps, second_order=second_order, step_jacobians=layout), substeps)
    ref = c["make"](lambda *a: plain_scan(c["rhs"], substeps, *a), substeps)
    th, y0 = c["theta"], c["y0"]
    assert np.array_equal(np.asarray(jax.jit(custom)(th, y0)), np.asarray(jax.jit(ref)(th, y0)))
    Jc = jax.jit(jax.jacfwd(custom, argnums=(0, 1)))(th, y0)
    Jr = jax.jit(jax.jacfwd(ref, argnums=(0, 1)))(th, y0)
    for a, b in zip(Jc, Jr, strict=True):
        assert _rel(a, b) <= 1e-11


def test_jacobian_against_central_differences(cart_case):
    c = cart_case
    f = jax.jit(c["make"](rk4_path(c["rhs"], 1), 1))
    th, y0 = c["theta"], c["y0"]
    J = jax.jit(jax.jacfwd(lambda th_: f(th_, y0)))(th)
    for i in range(th.shape[0]):
        eps = 1e-6 * float(th[i])
        e = jnp.zeros_like(th).at[i].set(eps)
        fd = (f(th + e, y0) - f(th - e, y0)) / (2 * eps)
        assert _rel(J[..., i], fd) <= 1e-7, i


def test_reverse_mode_equals_forward_mode_and_differences(cart_case):
    c = cart_case
    f = c["make"](rk4_path(c["rhs"], 1), 1)
    w = jnp.sin(jnp.arange(200 * 4, dtype=jnp.float64)).reshape(200, 4)
    loss = lambda th, y0: jnp.sum(w * f(th, y0) ** 2)
    th, y0 = c["theta"], c["y0"]
    g_rev = jax.jit(jax.grad(loss, argnums=(0, 1)))(th, y0)
    g_fwd = jax.jit(jax.jacfwd(loss, argnums=(0, 1)))(th, y0)
    for a, b in zip(g_rev, g_fwd, strict=True):
        assert _rel(a, b) <= 1e-12
    eps = 1e-6
    e = jnp.zeros(4).at[2].set(eps)
    fd = (loss(th, y0 + e) - loss(th, y0 - e)) / (2 * eps)
    assert abs(float(g_rev[1][2]) - float(fd)) <= 1e-7 * abs(float(fd))


@pytest.mark.parametrize("layout", LAYOUTS)
def test_data_tangents_inputs_and_times(cart_case, layout):
    """Derivatives with respect to the input samples and the sample times (rare, but exact)."""
    c = cart_case
    rhs, ts, y0 = c["rhs"], c["ts"], c["y0"]
    params = jaxlag.models.cart_pendulum().defaults
    path = rk4_path(rhs, 2, second_order=2, step_jacobians=layout)

    def through(fn, scale, shift):
        t = ts * (1.0 + shift)
        U = stage_inputs(c["sig"].evaluate, ts, 2) * scale
        return fn(params, y0, t[:-1], t[1:], U)[-1]

    ref = lambda *a: plain_scan(rhs, 2, *a)
    # both tangents (input scale, time shift) in one program each for the custom path and the reference
    Jcs = jax.jit(jax.jacfwd(lambda s, h: through(path, s, h), argnums=(0, 1)))(1.0, 0.0)
    Jrs = jax.jit(jax.jacfwd(lambda s, h: through(ref, s, h), argnums=(0, 1)))(1.0, 0.0)
    for Jc, Jr in zip(Jcs, Jrs, strict=True):
        assert _rel(Jc, Jr) <= 1e-11
        assert float(jnp.max(jnp.abs(Jc))) > 1e-3  # non-vacuous: the data do matter


@pytest.mark.parametrize("layout", LAYOUTS)
def test_analytic_discrete_derivative_of_linear_ode(layout):
    """y' = -a y: RK4 gives y_N = R(-a h)^N exactly, R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 (a first-order
    system: every row of the step Jacobian comes from the field Jacobian)."""
    path = rk4_path(lambda t, y, p, u: -p["a"] * y, 1, step_jacobians=layout)
    N, h, a = 50, 0.1, 1.7
    ts = jnp.arange(N + 1) * h
    yN = lambda a_: path({"a": a_}, jnp.ones(1), ts[:-1], ts[1:], jnp.zeros((N, 0)))[-1, 0]
    z = -a * h
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    dR = 1 + z + z**2 / 2 + z**3 / 6
    exact = N * R ** (N - 1) * dR * (-h)
    assert abs(float(jax.grad(yN)(a)) - exact) <= 1e-14 * abs(exact)
    assert abs(float(jax.jacfwd(yN)(a)) - exact) <= 1e-14 * abs(exact)
    # second derivative: the rule's own derivative differentiates the primal scan
    d2R = 1 + z + z**2 / 2
    exact2 = h**2 * (N * (N - 1) * R ** (N - 2) * dR**2 + N * R ** (N - 1) * d2R)
    assert abs(float(jax.hessian(yN)(a)) - exact2) <= 1e-12 * abs(exact2)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_vmap_over_initial_states_double_pendulum(layout):
    dp = jaxlag.models.double_pendulum()
    rhs = scalar_rhs(dp, False)
    path = rk4_path(rhs, 1, second_order=2, step_jacobians=layout)
    ts = jnp.linspace(0.0, 1.0, 101)
    U = jnp.zeros((100, 3 * dp.n_inputs))  # unforced
    y0s = jnp.array([[0.3, -0.2, 0.0, 0.1], [1.0, 0.5, -0.3, 0.0], [2.0, 2.5, 0.0, 0.0]])
    f = lambda y0: path(dp.defaults, y0, ts[:-1], ts[1:], U)
    Jb = jax.jit(jax.vmap(jax.jacfwd(f)))(y0s)
    for i in range(3):
        Jr = jax.jacfwd(lambda y0: plain_scan(rhs, 1, dp.defaults, y0, ts[:-1], ts[1:], U))(y0s[i])
        assert _rel(Jb[i], Jr) <= 1e-11


def test_step_jacobians_layout_is_checked():
    with pytest.raises(ValueError, match="step_jacobians must be 'loop' or 'fused'"):
        rk4_path(lambda t, y, p, u: y, 1, step_jacobians="unrolled")


def test_linear_recurrence_against_loop():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(30, 3, 3)) * 0.5
    c = rng.normal(size=(30, 3))
    x = rng.normal(size=3)
    xs = np.asarray(linear_recurrence(jnp.asarray(A), jnp.asarray(c), jnp.asarray(x)))
    ref = []
    for i in range(30):
        x = A[i] @ x + c[i]
        ref.append(x)
    np.testing.assert_allclose(xs, np.array(ref), rtol=1e-13, atol=1e-13)


def test_simulate_uses_the_custom_path_without_retrace(cart_case):
    """Differentiating simulate twice with new values traces once."""
    cart = jaxlag.models.cart_pendulum()
    ts = cart_case["ts"]
    traces = []

    @jax.jit
    def loss(k, q0):
        traces.append(1)
        p = dict(cart.defaults, k=k)
        tr = jaxlag.simulate_core(cart, p, q0, jnp.zeros(2), ts, cart_case["sig"])
        return jnp.sum(tr.q**2)

    g = jax.grad(loss)
    jax.block_until_ready(g(20.0, jnp.array([0.1, 0.2])))
    jax.block_until_ready(g(21.0, jnp.array([0.2, 0.1])))
    assert len(traces) == 1


def test_constant_jacobian_entries_silverbox_matches_finite_differences():
    """The silverbox's acceleration is affine in 'offset' (∂a/∂offset a constant): the scalarized field
    Jacobian then has an output that is a folded constant, not an expression. The derivatives through
    the custom path must match central differences for all five parameters at once."""
    from jaxlag.models import silverbox

    sbox = silverbox()
    ts = jnp.linspace(0.0, 0.02, 21)
    u = jnp.asarray(np.sin(np.linspace(0.0, 3.0, 21)))[:, None]

    def loss(p):
        tr = jaxlag.simulate_core(sbox, p, jnp.array([0.01]), jnp.zeros(1), ts, jaxlag.Signal(ts, u), substeps=2)
        return tr.q[:, 0]

    p = {k: jnp.asarray(float(v) * 1.1 + 0.1) for k, v in sbox.defaults.items()}
    J = jax.jacfwd(loss)(p)
    for k in p:
        # relative steps; the offset's is relative to the force it adds to (gain·u ~ 1e5)
        eps = 1e-6 * (abs(float(p[k])) if k != "offset" else float(p["gain"]))
        fd = (loss({**p, k: p[k] + eps}) - loss({**p, k: p[k] - eps})) / (2 * eps)
        np.testing.assert_allclose(
            np.asarray(J[k]), np.asarray(fd), rtol=1e-5, atol=1e-9 * float(jnp.max(jnp.abs(fd))), err_msg=k
        )
