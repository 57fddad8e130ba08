"""``jaxlag.simulate`` against scipy (solve_ivp on the hand-written closed form), convergence orders,
energy behaviour, vmap, derivatives (vs central finite differences), tracing and failure reporting.

Compile time dominates this module (a cart-pendulum program costs 1-10 s of XLA compile on two cores),
so the grids and solver options are deliberately shared between tests: each distinct (system, solver,
substeps, tolerances, number of samples, input kind) is one compile, while parameter values, initial
states and the sample *times* are runtime data. The convergence-order tests use that: they halve the
step by changing the spacing of a fixed-length grid (longer horizon, errors read on the first 2 s),
so they reuse the energy tests' programs instead of compiling four new ones each.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import simpson

import jaxlag
from jaxlag.simulate import _simulate_jit

# grid A: the multisine comparison (5 s at 100 Hz)
Q0_A, QD0_A = np.array([0.05, 0.2]), np.zeros(2)
# grid B: free motion, 2 s at 10 Hz (convergence, vmap, derivatives, divergence)
TS_B = np.linspace(0.0, 2.0, 21)
Y0_B = np.array([0.1, 1.0, 0.0, 0.5])
# grid C: 1000 RK4 steps (energy; RK4 order) and grid D: 10000 midpoint steps (energy; midpoint order)
N_C = 1001
N_D = 10001


def _state(traj):
    return np.concatenate([np.asarray(traj.q), np.asarray(traj.qd)], axis=1)


def _sim(system, params, y0, ts, **kw):
    n = system.n
    return jaxlag.simulate(
        system=system, params=params, q0=jnp.asarray(y0[:n]), qd0=jnp.asarray(y0[n:]), ts=jnp.asarray(ts), **kw
    )


# ---------------------------------------------------------------------------------------- scipy reference
@pytest.fixture(scope="module")
def forced(cart, closed_form, ivp):
    """Default parameters, multisine F1 (F2 = 0), reference by DOP853 restarted at every sample."""
    p = cart.defaults
    ts = np.linspace(0.0, 5.0, 501)
    F1 = np.asarray(jaxlag.multisine(ts, amplitude=2.0))
    u = np.stack([F1, np.zeros_like(F1)], axis=1)
    f = closed_form.ode(p, F1=lambda t: np.interp(t, ts, F1))
    y0 = np.concatenate([Q0_A, QD0_A])
    ref = ivp.piecewise(lambda t, y, i: f(t, y), ts, y0, rtol=1e-12, atol=1e-12)
    return {"p": p, "ts": ts, "u": u, "y0": y0, "ref": ref}


def test_reference_is_driven(forced, closed_form, ivp):
    """The comparison is not vacuous: the input moves the cart well away from the free response."""
    free = ivp.piecewise(lambda t, y, i: closed_form.ode(forced["p"])(t, y), forced["ts"][:101], forced["y0"])
    assert np.abs(forced["ref"][:101, 0] - free[:, 0]).max() > 0.05


@pytest.fixture(scope="module")
def forced_rk4(cart, forced):
    return _sim(
        cart, forced["p"], forced["y0"], forced["ts"], inputs=jnp.asarray(forced["u"]), solver=jaxlag.RK4(substeps=4)
    )


@pytest.fixture(scope="module")
def forced_dopri5(cart, forced):
    return _sim(
        cart,
        forced["p"],
        forced["y0"],
        forced["ts"],
        inputs=jnp.asarray(forced["u"]),
        solver=jaxlag.Dopri5(rtol=1e-10, atol=1e-12),
    )


def test_trajectory_contract(forced, forced_rk4):
    traj = forced_rk4
    assert int(traj.status) == 0 and traj.successful and traj.message == jaxlag.RESULTS.successful.message
    assert traj.q.shape == (501, 2) and traj.qd.shape == (501, 2)
    np.testing.assert_array_equal(np.asarray(traj.t), forced["ts"])
    np.testing.assert_array_equal(np.asarray(traj.q[0]), Q0_A)
    np.testing.assert_array_equal(np.asarray(traj.qd[0]), QD0_A)


def test_rk4_matches_scipy(forced, forced_rk4):
    """RK4, 4 substeps (h = 2.5 ms): measured max error 5.6e-9 (on θ̇, |θ̇| ≤ 3.6)."""
    err = np.abs(_state(forced_rk4) - forced["ref"]).max(axis=0)
    assert err.max() <= 1.5e-8, f"max error per state component {err}"


def test_dopri5_matches_scipy(forced, forced_dopri5):
    """dopri5 rtol 1e-10, atol 1e-12: measured max error 3.6e-10."""
    traj = forced_dopri5
    assert int(traj.status) == 0
    err = np.abs(_state(traj) - forced["ref"]).max(axis=0)
    assert err.max() <= 2e-9, f"max error per state component {err}"
    assert int(traj.stats["n_steps"]) >= 500


# ---------------------------------------------------------------------------------------- convergence
@pytest.fixture(scope="module")
def free_ref(cart, closed_form, ivp):
    return ivp.smooth(closed_form.ode(cart.defaults), TS_B, Y0_B, rtol=1e-13, atol=1e-13)


def _fit(h, errs):
    fitted = np.polyfit(np.log(h), np.log(errs), 1)[0]
    return fitted, np.log2(errs[:-1] / errs[1:])


def _errors_on_grid_b(cart, free_ref, solver, n_samples):
    """Max state error on grid B's 21 samples for steps 0.1, 0.05, 0.025, 0.0125 s (one step per sample)."""
    errs = []
    for r in (1, 2, 4, 8):
        dt = 0.1 / r
        traj = _sim(cart, cart.defaults, Y0_B, dt * np.arange(n_samples), solver=solver)
        assert int(traj.status) == 0
        errs.append(np.abs(_state(traj)[: 20 * r + 1 : r] - free_ref).max())
    return np.array(errs)


def test_rk4_order_four(cart, free_ref):
    """Measured: errors 1.6e-2, 9.7e-4, 6.2e-5, 4.0e-6 (local orders 4.04, 3.96, 3.98; fitted 3.99)."""
    errs = _errors_on_grid_b(cart, free_ref, "rk4", N_C)
    fitted, local = _fit(0.1 / np.array([1, 2, 4, 8]), errs)
    assert 3.8 <= fitted <= 4.3, (fitted, errs)
    assert np.all((local > 3.6) & (local < 4.4)), (local, errs)


def test_midpoint_order_two(cart, free_ref):
    """Measured: errors 4.6e-1, 1.2e-1, 3.0e-2, 7.4e-3 (local orders 1.95, 1.99, 2.00; fitted 1.98)."""
    errs = _errors_on_grid_b(cart, free_ref, "midpoint", N_D)
    fitted, local = _fit(0.1 / np.array([1, 2, 4, 8]), errs)
    assert 1.8 <= fitted <= 2.3, (fitted, errs)
    assert np.all((local > 1.8) & (local < 2.3)), (local, errs)


# ---------------------------------------------------------------------------------------- energy
@pytest.fixture(scope="module")
def conservative(cart):
    return {**cart.defaults, "b": 0.0}


def test_rk4_energy_drift_1000_steps(cart, closed_form, conservative):
    """b = 0, no input, 1000 RK4 steps of 0.01 s: measured max |E − E0|/E0 = 1.6e-7 (the method's own
    dissipation: an independent numpy RK4 gives the same trajectory, see the next test). Bound 1.6e-6."""
    traj = _sim(cart, conservative, Y0_B, np.linspace(0.0, 10.0, N_C), solver="rk4")
    E = closed_form.energy(np.asarray(traj.q), np.asarray(traj.qd), conservative)
    drift = np.abs(E - E[0]).max() / E[0]
    assert drift < 1.6e-6, drift


def test_rk4_is_classical_rk4(cart, closed_form, conservative):
    """Step-for-step against RK4 written in numpy on the closed form (1000 steps)."""
    ts = np.linspace(0.0, 10.0, N_C)
    traj = _sim(cart, conservative, Y0_B, ts, solver="rk4")
    f = closed_form.ode(conservative)

    def F(y):
        return np.asarray(f(0.0, y))

    h = ts[1] - ts[0]
    y = Y0_B.copy()
    ys = [y]
    for _ in range(N_C - 1):
        k1 = F(y)
        k2 = F(y + h / 2 * k1)
        k3 = F(y + h / 2 * k2)
        k4 = F(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ys.append(y)
    np.testing.assert_allclose(_state(traj), np.array(ys), rtol=0, atol=1e-12)


def test_midpoint_energy_bounded_10000_steps(cart, closed_form, conservative):
    """Symplectic: measured max |ΔE|/E0 = 6.5e-5, first-quarter max 6.45e-5, last-quarter max 6.33e-5."""
    traj = _sim(cart, conservative, Y0_B, np.linspace(0.0, 100.0, N_D), solver="midpoint")
    assert int(traj.status) == 0
    E = closed_form.energy(np.asarray(traj.q), np.asarray(traj.qd), conservative)
    dE = np.abs(E - E[0])
    quarter = len(E) // 4
    first, last = dE[:quarter].max(), dE[-quarter:].max()
    assert dE.max() / E[0] < 5e-4, dE.max() / E[0]
    assert last <= 2 * first, (first, last)


def test_dissipated_energy_equals_dashpot_work(cart, closed_form):
    """b > 0, no input: E is non-increasing and E(0) − E(T) = ∫ b ẋ² dt (measured rel. mismatch 7.6e-9)."""
    p = cart.defaults
    ts = np.linspace(0.0, 5.0, N_C)
    traj = _sim(cart, p, Y0_B, ts, solver="rk4")
    q, qd = np.asarray(traj.q), np.asarray(traj.qd)
    E = closed_form.energy(q, qd, p)
    assert np.diff(E).max() <= 1e-12 * E[0], np.diff(E).max()
    work = simpson(p["b"] * qd[:, 0] ** 2, x=ts)
    assert work > 0.1 * E[0]
    assert abs((E[0] - E[-1]) - work) <= 1e-6 * work, (E[0] - E[-1], work)


# ---------------------------------------------------------------------------------------- vmap
@pytest.fixture(scope="module")
def vrun(cart):
    """simulate vmapped over all parameters and q0 (one compile for the module)."""
    ts = jnp.asarray(TS_B)

    def run(p, q0):
        return jaxlag.simulate(system=cart, params=p, q0=q0, qd0=jnp.zeros(2), ts=ts)

    return jax.jit(jax.vmap(run)), run


def _batch(cart, B, seed):
    rng = np.random.default_rng(seed)
    params = {k: v * rng.uniform(0.8, 1.25, B) for k, v in cart.defaults.items()}
    q0 = rng.uniform(-0.5, 0.5, (B, 2))
    return params, q0


def test_vmap_equals_loop(cart, vrun):
    batched_run, run = vrun
    B = 4
    params, q0 = _batch(cart, B, 7)
    batched = batched_run({k: jnp.asarray(v) for k, v in params.items()}, jnp.asarray(q0))
    assert batched.q.shape == (B, len(TS_B), 2) and batched.status.shape == (B,)
    for i in range(B):
        single = run({k: float(v[i]) for k, v in params.items()}, jnp.asarray(q0[i]))
        np.testing.assert_allclose(np.asarray(batched.q[i]), np.asarray(single.q), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(np.asarray(batched.qd[i]), np.asarray(single.qd), rtol=1e-13, atol=1e-15)
        assert int(batched.status[i]) == 0
    assert not np.allclose(np.asarray(batched.q[0]), np.asarray(batched.q[1]))


def test_vmapped_divergence_is_per_trajectory(cart, vrun):
    """Under vmap nothing warns; the status is reported per trajectory."""
    batched_run, _ = vrun
    params, q0 = _batch(cart, 4, 8)
    params["k"][2] = 1e8
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = batched_run({k: jnp.asarray(v) for k, v in params.items()}, jnp.asarray(q0))
    np.testing.assert_array_equal(np.asarray(traj.status), [0, 0, 1, 0])
    assert "1 of 4 trajectories failed; first (index 2)" in traj.message


# ---------------------------------------------------------------------------------------- derivatives
def _fd_check(loss_eager, grad_fn, theta, rel_step=1e-6, rtol=1e-6):
    theta = np.asarray(theta, dtype=float)
    g = np.asarray(grad_fn(jnp.asarray(theta)))
    fd = np.empty_like(theta)
    for i in range(theta.size):
        h = rel_step * theta[i]
        e = np.zeros_like(theta)
        e[i] = h
        fd[i] = (loss_eager(theta + e) - loss_eager(theta - e)) / (2 * h)
    assert np.all(np.isfinite(g)), g
    rel = np.abs(g - fd) / np.abs(fd)
    assert rel.max() <= rtol, f"autodiff {g}, central differences {fd}, relative error {rel}"


@pytest.fixture(scope="module")
def cart_loss(cart, free_ref):
    """sum((q − q_ref)²) over grid B as a function of (m1, m2, k, b) at a point away from the reference."""
    names = ("m1", "m2", "k", "b")
    base = cart.defaults
    theta0 = np.array([base[n] for n in names]) * np.array([1.1, 0.9, 1.05, 1.3])
    q_ref = jnp.asarray(free_ref[:, :2])

    def loss(theta, **kw):
        p = {**base, **{n: theta[i] for i, n in enumerate(names)}}
        return jnp.sum((_sim(cart, p, Y0_B, TS_B, **kw).q - q_ref) ** 2)

    def eager(theta, **kw):
        return float(loss(tuple(float(x) for x in theta), **kw))

    return loss, eager, theta0


def test_rk4_grad_matches_finite_differences(cart_loss):
    loss, eager, theta0 = cart_loss
    _fd_check(eager, jax.jit(jax.grad(loss)), theta0)


def test_rk4_jacfwd_matches_finite_differences(cart_loss):
    loss, eager, theta0 = cart_loss
    _fd_check(eager, jax.jit(jax.jacfwd(loss)), theta0)


PEND_TS = np.linspace(0.0, 2.0, 21)
PEND_TAU = 0.5 * np.sin(3.0 * PEND_TS)
PEND_Y0 = np.array([0.6, -0.2])
DOPRI = {"solver": "dopri5", "rtol": 1e-9, "atol": 1e-11, "max_substeps": 16}


@pytest.fixture(scope="module")
def pend_tau():
    return jaxlag.Signal(jnp.asarray(PEND_TS), jnp.asarray(PEND_TAU)[:, None])


def _pend_ode(p):
    """m l² θ̈ = −m g l sin θ − b θ̇ + τ, τ linearly interpolated (np.interp)."""
    m, l, b, g = (float(p[k]) for k in ("m", "l", "b", "g"))

    def f(t, y, i):
        th, w = y
        return [w, (-m * g * l * np.sin(th) - b * w + np.interp(t, PEND_TS, PEND_TAU)) / (m * l * l)]

    return f


def test_dopri5_meets_tolerance(pend, pend_tau, ivp):
    """Driven damped pendulum vs DOP853 (restarted at every sample).

    Measured: rtol 1e-6 -> 8.8e-7, rtol 1e-9 -> 9.5e-10 (state scale max|y| ≈ 1.7)."""
    ref = ivp.piecewise(_pend_ode(pend.defaults), PEND_TS, PEND_Y0)
    scale = np.abs(ref).max()
    errs, steps = [], []
    for kw in ({**DOPRI, "rtol": 1e-6, "atol": 1e-8}, DOPRI):
        traj = _sim(pend, pend.defaults, PEND_Y0, PEND_TS, inputs=pend_tau, **kw)
        assert int(traj.status) == 0
        errs.append(np.abs(_state(traj) - ref).max())
        steps.append(int(traj.stats["n_steps"]))
        assert errs[-1] <= 10 * kw["rtol"] * scale, (kw["rtol"], errs[-1])
    assert errs[1] < errs[0] / 100, errs
    assert steps[1] > steps[0], steps


@pytest.fixture(scope="module")
def pend_loss(pend, pend_tau):
    """Driven damped pendulum: sum((θ − θ_ref)²) as a function of all its parameters (m, l, b, g).

    midpoint and dopri5 derivatives are checked on this 1-DOF model: through the 2-DOF cart-pendulum
    each of those derivative programs costs 8-30 s of XLA compile on two cores."""
    names = pend.parameter_names
    base = pend.defaults
    theta0 = np.array([base[n] for n in names]) * np.array([1.1, 0.9, 1.3, 1.05])
    ref = jnp.asarray(0.6 * np.cos(3.1 * PEND_TS))[:, None]

    def loss(theta, **kw):
        p = {n: theta[i] for i, n in enumerate(names)}
        return jnp.sum((_sim(pend, p, PEND_Y0, PEND_TS, inputs=pend_tau, **kw).q - ref) ** 2)

    def eager(theta, **kw):
        p = {n: float(theta[i]) for i, n in enumerate(names)}
        traj = _sim(pend, p, PEND_Y0, PEND_TS, inputs=pend_tau, **kw)
        assert int(traj.status) == 0
        return float(jnp.sum((traj.q - ref) ** 2))

    return loss, eager, theta0


@pytest.mark.parametrize("mode", ["grad", "jacfwd"])
def test_midpoint_derivatives_match_finite_differences(pend_loss, mode):
    loss, eager, theta0 = pend_loss
    diff = jax.grad if mode == "grad" else jax.jacfwd
    _fd_check(lambda th: eager(th, solver="midpoint"), jax.jit(diff(lambda th: loss(th, solver="midpoint"))), theta0)


def test_dopri5_jacfwd_while_matches_finite_differences(pend_loss):
    loss, eager, theta0 = pend_loss
    kw = {**DOPRI, "loop": "while"}
    _fd_check(lambda th: eager(th, **kw), jax.jit(jax.jacfwd(lambda th: loss(th, **kw))), theta0)


def test_dopri5_grad_scan_matches_finite_differences(pend_loss):
    """Reverse mode through loop="scan" (documented as differentiable in both modes).

    The finite differences use loop="while", whose primal values are the same steps."""
    loss, eager, theta0 = pend_loss
    _fd_check(
        lambda th: eager(th, **DOPRI, loop="while"),
        jax.jit(jax.grad(lambda th: loss(th, **DOPRI, loop="scan"))),
        theta0,
    )


# ---------------------------------------------------------------------------------------- tracing
def test_no_retrace_for_new_parameter_values(cart):
    _sim(cart, cart.defaults, Y0_B, TS_B)
    before = _simulate_jit._cache_size()
    for scale in (1.1, 0.7):
        traj = _sim(cart, {k: v * scale for k, v in cart.defaults.items()}, Y0_B * scale, TS_B + 1.0)
        assert int(traj.status) == 0
    assert _simulate_jit._cache_size() == before


def test_user_functions_traced_once():
    """A Python counter in the kinetic energy counts traces: new values must not re-trace."""
    traces = []

    def kinetic(q, qd, p):
        traces.append(1)
        return 0.5 * p["m"] * qd[0] ** 2

    osc = jaxlag.LagrangianSystem(
        kinetic=kinetic,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        coordinates=("x",),
        parameters={"m": 1.0, "k": 4.0},
    )
    ts = jnp.linspace(0.0, 1.0, 11)
    a = jaxlag.simulate(system=osc, params={"m": 1.0, "k": 4.0}, q0=jnp.array([1.0]), qd0=jnp.array([0.0]), ts=ts)
    n_first = len(traces)
    assert n_first > 0
    b = jaxlag.simulate(system=osc, params={"m": 2.0, "k": 3.0}, q0=jnp.array([0.5]), qd0=jnp.array([0.1]), ts=ts)
    assert len(traces) == n_first
    # and the second call really used the new values: x(t) = x0 cos ωt + v0/ω sin ωt (RK4 at ωh ≤ 0.2:
    # measured relative error 6e-5)
    np.testing.assert_allclose(float(a.q[-1, 0]), np.cos(2.0), rtol=2e-4)
    w = np.sqrt(3.0 / 2.0)
    np.testing.assert_allclose(float(b.q[-1, 0]), 0.5 * np.cos(w) + 0.1 / w * np.sin(w), rtol=2e-4)


# ---------------------------------------------------------------------------------------- failure reporting
def test_divergence_sets_status_and_warns(cart):
    stiff = {**cart.defaults, "k": 1e8}  # ω h ≈ 800 at h = 0.1 s: far outside RK4's stability region
    with pytest.warns(RuntimeWarning, match="diverged"):
        traj = _sim(cart, stiff, Y0_B, TS_B)
    assert int(traj.status) == 1 and not bool(traj.successful)
    assert not np.all(np.isfinite(np.asarray(traj.q)))
    with pytest.raises(RuntimeError, match="diverged"):
        _sim(cart, stiff, Y0_B, TS_B, throw=True)


def test_healthy_run_does_not_warn(cart):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = _sim(cart, cart.defaults, Y0_B, TS_B, throw=True)
    assert int(traj.status) == 0


def test_dopri5_out_of_steps_sets_status_two(pend):
    """10 s sample intervals cannot be crossed in max_substeps=16 steps at rtol 1e-9 (same program as
    the pendulum dopri5 tests: only the sample times differ)."""
    ts = 100.0 * PEND_TS
    tau = jaxlag.Signal(jnp.asarray(ts), jnp.asarray(PEND_TAU)[:, None])
    with pytest.warns(RuntimeWarning, match="max_steps reached"):
        traj = _sim(pend, pend.defaults, PEND_Y0, ts, inputs=tau, **DOPRI)
    assert int(traj.status) == 2
    with pytest.raises(RuntimeError, match="max_steps reached"):
        _sim(pend, pend.defaults, PEND_Y0, ts, inputs=tau, **DOPRI, throw=True)


def _numpy_rk4_pendulum(p, y0, ts):
    """Plain numpy RK4 of m l² θ̈ = −m g l sin θ − b θ̇ (no input), one step per sample interval."""
    m, l, b, g = (float(p[k]) for k in ("m", "l", "b", "g"))

    def f(y):
        return np.array([y[1], (-m * g * l * np.sin(y[0]) - b * y[1]) / (m * l * l)])

    ys = [np.asarray(y0, dtype=float)]
    for h in np.diff(ts):
        y = ys[-1]
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        ys.append(y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    return np.array(ys)


@pytest.mark.parametrize(
    "change",
    [{"g": 1e9}, {"b": -1e5}],
    ids=["stiff_g1e9", "negative_damping"],
)
def test_finite_blow_up_sets_status_three_and_warns(pend, change):
    """Issue 16: a state that explodes without becoming non-finite reported status 0 'successful'. Here a
    pendulum too stiff for the step (g = 1e9, h = 0.1 s over 2 s: |θ| ≈ 1e8 from θ0 = 0.5) and one with
    b = −1e5 (|θ̇| ≈ 1e288): every value finite, both past the bound 1e6 · (1 + max|y0|)."""
    p = {**pend.defaults, **change}
    y0 = np.array([0.5, 0.0])
    bound = jaxlag.solvers.BLOW_UP_FACTOR * (1.0 + 0.5)
    ref = _numpy_rk4_pendulum(p, y0, TS_B)  # independent: the trajectory is finite and past the bound
    assert np.all(np.isfinite(ref)) and np.abs(ref).max() > 10 * bound
    with pytest.warns(RuntimeWarning, match="blew up"):
        traj = _sim(pend, p, y0, TS_B)
    X = _state(traj)
    assert np.all(np.isfinite(X)) and np.abs(X).max() > bound
    assert int(traj.status) == jaxlag.RESULTS.blew_up == 3 and not bool(traj.successful)
    assert traj.message == jaxlag.RESULTS.blew_up.message
    with pytest.raises(RuntimeError, match="blew up.*substeps"):
        _sim(pend, p, y0, TS_B, throw=True)


def test_blow_up_for_every_solver(pend, pend_tau, ivp):
    """An unstable model (b = −10: θ̇ grows like e^{10 t}, ×5e8 over 2 s) is flagged by the fixed-step
    solvers; Dopri5 (rtol 1e-6, the program of the tolerance test) follows the growth past the bound but
    runs out of its 16 steps per interval on it, and max_steps_reached takes precedence over blew_up
    (documented). With positive damping the same
    programs report success."""
    unstable = {**pend.defaults, "b": -10.0}
    bound = jaxlag.solvers.BLOW_UP_FACTOR * (1 + np.abs(PEND_Y0).max())
    # the exact motion blows up: solve_ivp (DOP853) interval by interval, stopped at the first sample past
    # 100x the bound. The claim is an inequality (the motion ends 1.8x past 100x the bound), so rtol 1e-9
    # (atol scaled to the state) is ample: it agrees with rtol = atol = 1e-12 to 1e-6 relative here, and
    # takes 2 s where the 1e-12 reference, following θ̇ ~ 3e8 rad/s through sin θ, takes 80 s.
    ode, y, past = _pend_ode(unstable), PEND_Y0, False
    for i in range(PEND_TS.size - 1):
        scale = np.abs(y).max()
        y = ivp.piecewise(lambda t, y_, _i, i=i: ode(t, y_, i), PEND_TS[i : i + 2], y, rtol=1e-9, atol=1e-9 * scale)[-1]
        if np.abs(y).max() > 100 * bound:
            past = True
            break
    assert past and np.all(np.isfinite(y))
    loose = {**DOPRI, "rtol": 1e-6, "atol": 1e-8}
    for kw, code, msg in ((loose, 2, "max_steps"), ({"solver": "midpoint"}, 3, "blew up"), ({}, 3, "blew up")):
        with pytest.warns(RuntimeWarning, match=msg):
            bad = _sim(pend, unstable, PEND_Y0, PEND_TS, inputs=pend_tau, **kw)
        X = _state(bad)
        assert int(bad.status) == code and np.all(np.isfinite(X)) and np.abs(X).max() > bound, kw
        good = _sim(pend, pend.defaults, PEND_Y0, PEND_TS, inputs=pend_tau, **kw)
        assert int(good.status) == 0, kw


def _free_particle():
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.0 * q[0],
        coordinates=("x",),
        parameters={"m": 1.0},
        name="free_particle",
    )


def test_blow_up_bound_is_relative_to_the_initial_state():
    """x(t) = x0 + v0 t exactly (RK4 integrates uniform motion exactly): the bound is
    1e6 · (1 + max(|x0|, |v0|)), per trajectory, so large but legitimate motion is not flagged."""
    free = _free_particle()
    factor = jaxlag.solvers.BLOW_UP_FACTOR

    def run(x0, v0, T):
        return jaxlag.simulate(
            system=free, params={"m": 1.0}, q0=jnp.array([x0]), qd0=jnp.array([v0]), ts=jnp.array([0.0, T])
        )

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        near = run(0.0, 1.0, 0.99 * 2 * factor)  # x = 1.98e6 < 2e6
        cart_like = run(1e3, 10.0, 1e5)  # 1e3 m -> 1.001e6 m; bound 1.001e9
        back = run(-1e3, 0.0, 1e3)  # |x0| counts, whatever its sign
    for tr in (near, cart_like, back):
        assert int(tr.status) == 0
    np.testing.assert_allclose(float(cart_like.q[-1, 0]), 1e3 + 10.0 * 1e5, rtol=1e-14)
    with pytest.warns(RuntimeWarning, match="blew up"):
        past = run(0.0, 1.0, 1.01 * 2 * factor)  # x = 2.02e6 > 2e6
    assert int(past.status) == 3 and float(past.q[-1, 0]) == pytest.approx(2.02 * factor, rel=1e-14)
    # per trajectory under vmap, and nothing warns there
    batch = jax.vmap(
        lambda x0, v0: (
            jaxlag.simulate(system=free, params={"m": 1.0}, q0=x0[None], qd0=v0[None], ts=jnp.array([0.0, 3e6])).status
        )
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        status = batch(jnp.array([0.0, 0.0, 1e3]), jnp.array([1.0, 0.1, 1.0]))
    np.testing.assert_array_equal(np.asarray(status), [3, 0, 0])  # 3e6 > 2e6; 3e5 < 1.1e6; 3e6 < 1e9


def test_large_legitimate_cart_trajectory_is_not_flagged(cart):
    """A cart 1e3 m down a track without spring (k = 0) stays near 1e3 m: large, legitimate, not flagged;
    and, the track being uniform, its motion is the one started at x = 0 shifted by 1e3 m."""
    p = {**cart.defaults, "k": 0.0}
    far, near = np.array([1e3, 0.3, 2.0, 0.0]), np.array([0.0, 0.3, 2.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = _sim(cart, p, far, TS_B, throw=True)
        b = _sim(cart, p, near, TS_B, throw=True)
    assert int(a.status) == int(b.status) == 0 and np.abs(_state(a)).max() > 1e3
    np.testing.assert_allclose(np.asarray(a.q[:, 0]) - 1e3, np.asarray(b.q[:, 0]), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(a.q[:, 1]), np.asarray(b.q[:, 1]), rtol=0, atol=1e-10)


# ---------------------------------------------------------------------------------------- validation
@pytest.fixture(scope="module")
def good(cart):
    return {"system": cart, "params": cart.defaults, "q0": np.array([0.1, 0.2]), "qd0": np.zeros(2), "ts": TS_B}


def test_q0_wrong_shape(good):
    with pytest.raises(ValueError, match=r"q0 must have shape \(2,\).*\(3,\)"):
        jaxlag.simulate(**{**good, "q0": np.zeros(3)})
    with pytest.raises(ValueError, match=r"qd0 must have shape \(2,\)"):
        jaxlag.simulate(**{**good, "qd0": np.zeros((2, 1))})


def test_nan_in_q0(good):
    with pytest.raises(ValueError, match=r"q0 contains NaN or inf at index 1"):
        jaxlag.simulate(**{**good, "q0": np.array([0.0, np.nan])})


def test_ts_not_increasing(good):
    ts = np.array([0.0, 0.1, 0.2, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"strictly increasing.*ts\[3\]"):
        jaxlag.simulate(**{**good, "ts": ts})
    with pytest.raises(ValueError, match=r"strictly increasing.*ts\[1\]"):
        jaxlag.simulate(**{**good, "ts": np.array([0.0, -0.1])})


def test_missing_parameter(good):
    params = {k: v for k, v in good["params"].items() if k != "k"}
    with pytest.raises(KeyError, match=r"params lack \['k'\]") as exc:
        jaxlag.simulate(**{**good, "params": params})
    assert "m1" in str(exc.value)  # lists the valid names


def test_negative_mass_not_positive_definite(good):
    with pytest.raises(ValueError, match=r"not positive definite") as exc:
        jaxlag.simulate(**{**good, "params": {**good["params"], "m1": -1.0}})
    assert "mass matrix" in str(exc.value) and "eigenvalues" in str(exc.value)


def test_nan_parameter(good):
    with pytest.raises(ValueError, match=r"parameter 'b' is NaN"):
        jaxlag.simulate(**{**good, "params": {**good["params"], "b": float("nan")}})


def test_bad_solver_options(good):
    with pytest.raises(ValueError, match="unknown solver"):
        jaxlag.simulate(**good, solver="euler")
    with pytest.raises(ValueError, match="substeps must be a positive integer"):
        jaxlag.simulate(**good, substeps=0)
    with pytest.raises(ValueError, match="substeps does not apply to solver 'dopri5'"):
        jaxlag.simulate(**good, solver="dopri5", substeps=2)
    with pytest.raises(ValueError, match="rtol does not apply to solver 'rk4'"):
        jaxlag.simulate(**good, rtol=1e-6)


def test_input_channel_mismatch(good):
    sig = jaxlag.Signal(good["ts"], np.zeros((21, 3)))
    with pytest.raises(ValueError, match=r"3 channels.*2 inputs"):
        jaxlag.simulate(**good, inputs=sig)
    with pytest.raises(ValueError, match=r"\(21, n_inputs\)"):
        jaxlag.simulate(**good, inputs=np.zeros((22, 2)))


def test_integer_initial_state_is_accepted(cart, good):
    """q0 = [0, 1] (Python ints) is a valid shape-(2,) state, and must behave like [0.0, 1.0]."""
    ref = jaxlag.simulate(**{**good, "q0": np.array([0.0, 1.0]), "qd0": np.zeros(2)})
    traj = jaxlag.simulate(**{**good, "q0": [0, 1], "qd0": [0, 0]})
    np.testing.assert_array_equal(np.asarray(traj.q), np.asarray(ref.q))


def test_given_stage_inputs_equal_computed_ones(cart, forced):
    """simulate_core(stage_inputs=...) with the table of jaxlag.simulate.stage_inputs is the same run."""
    from jaxlag.simulate import simulate_core, stage_inputs

    ts = jnp.asarray(forced["ts"][:101])
    sig = jaxlag.Signal(ts, jnp.asarray(forced["u"][:101]))
    y0 = forced["y0"]
    args = (cart, forced["p"], jnp.asarray(y0[:2]), jnp.asarray(y0[2:]), ts, sig)
    U = stage_inputs(cart, ts, sig, 2)
    assert U.shape == (100, 2 * 3 * 2)
    a = simulate_core(*args, substeps=2)
    b = simulate_core(*args, substeps=2, stage_inputs=U)
    np.testing.assert_array_equal(np.asarray(a.q), np.asarray(b.q))
    np.testing.assert_array_equal(np.asarray(a.qd), np.asarray(b.qd))


def test_fit_residual_does_not_interpolate_inputs(cart):
    """identification's residual gets the stage inputs from outside (they depend on the data only), so
    the function the optimizer iterates holds no interpolation search (a while loop per evaluation)."""
    import identification as idf
    from identification.problem import prepare
    from identification.residuals import make_residual

    e = idf.synthetic_experiment(cart, cart.defaults, duration=1.0, rate=50.0, noise=0.0, seed=0)
    for shooting, segments in (("single", None), ("multiple", 3)):
        problem, _, fixed_v, data, z0 = prepare(
            cart,
            [e],
            guess=None,
            fixed={"l": 0.8, "g": 9.81},
            shooting=idf.methods.as_shooting(shooting, segments=segments),
        )
        fun = make_residual(problem, data, {k: jnp.asarray(v) for k, v in fixed_v.items()})
        text = str(jax.make_jaxpr(fun)(z0))
        assert "while" not in text and "searchsorted" not in text, shooting
