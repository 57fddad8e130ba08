"""Gradient descent gets there: from the same 30–40 % guesses as Levenberg–Marquardt, on every library
model with an excitation and on two systems of this file's own, GD reaches LM's optimum; it reports
convergence only at a stationary point, and a stall says so.

References: LM's optimum of the same data (itself checked against ``scipy.optimize.least_squares`` on one
case), and an independent stationarity check in NumPy (the residual's cosine with the column space of the
Jacobian by a QR factorisation) at every point that GD reports converged.

Cost control: 4 s records at 50 Hz; every model is built once, so its LM and its GD program are each
compiled once and shared by every fit of that model in this file.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification.optimizers import gradient_descent, minimize, residual_and_jacobian
from identification.problem import as_experiments, prepare
from identification.residuals import make_residual
from identification.status import RESULTS
from jaxlag.signals import multisine

jax.config.update("jax_enable_x64", True)

DURATION, RATE, NOISE = 4.0, 50.0, 1e-3


# ---------------------------------------------------------------------- the suite's own systems
def spring_chain():
    """Two masses in a chain, springs and dampers to the wall and between them, a force on the outer mass."""
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m1"] * qd[0] ** 2 + 0.5 * p["m2"] * qd[1] ** 2,
        potential=lambda q, p: 0.5 * p["k1"] * q[0] ** 2 + 0.5 * p["k2"] * (q[1] - q[0]) ** 2,
        dissipation=lambda q, qd, p: 0.5 * p["c1"] * qd[0] ** 2 + 0.5 * p["c2"] * (qd[1] - qd[0]) ** 2,
        generalized_forces=lambda t, q, qd, p, u: jnp.stack([jnp.zeros_like(u[0]), u[0]]),
        coordinates=("x1", "x2"),
        inputs=("F",),
        parameters={"m1": 1.0, "m2": 0.5, "k1": 20.0, "k2": 10.0, "c1": 0.3, "c2": 0.2},
        name="spring_chain",
    )


def cart_with_pendulum():
    """A point-mass pendulum hanging from a cart, viscous friction at the cart and at the pivot."""

    def kinetic(q, qd, p):
        xd, thd = qd
        return (
            0.5 * (p["M"] + p["m"]) * xd**2
            + p["m"] * p["l"] * xd * thd * jnp.cos(q[1])
            + 0.5 * p["m"] * p["l"] ** 2 * thd**2
        )

    return jaxlag.LagrangianSystem(
        kinetic=kinetic,
        potential=lambda q, p: -p["m"] * p["g"] * p["l"] * jnp.cos(q[1]),
        dissipation=lambda q, qd, p: 0.5 * p["bc"] * qd[0] ** 2 + 0.5 * p["bp"] * qd[1] ** 2,
        generalized_forces=lambda t, q, qd, p, u: jnp.stack([u[0], jnp.zeros_like(u[0])]),
        coordinates=("x", "theta"),
        inputs=("F",),
        parameters={"M": 1.0, "m": 0.3, "l": 0.6, "bc": 0.5, "bp": 0.05, "g": 9.81},
        name="cart_with_pendulum",
    )


def _torques(ts):
    return jnp.stack([multisine(ts, 3.0), multisine(ts, 1.0, freqs=(0.3, 0.55, 0.9, 1.3, 1.9))], axis=1)


# name: (factory, fixed parameters, excitation (None: the model's default))
CASES = {
    "cart_pendulum": (jaxlag.models.cart_pendulum, {"l": 0.8, "g": 9.81}, None),
    "damped_pendulum": (jaxlag.models.damped_pendulum, {"g": 9.81}, None),
    "double_pendulum": (jaxlag.models.double_pendulum, {"g": 9.81}, _torques),
    "duffing": (jaxlag.models.duffing, {}, None),
    "cart_pole": (jaxlag.models.cart_pole, {"g": 9.81}, lambda ts: multisine(ts, 1.0)[:, None]),
    "spring_chain": (spring_chain, {}, lambda ts: multisine(ts, 2.0)[:, None]),
    "cart_with_pendulum": (cart_with_pendulum, {"g": 9.81}, lambda ts: multisine(ts, 2.0)[:, None]),
}


@functools.cache
def system(name):
    return CASES[name][0]()


@functools.cache
def case(name):
    """``(system, data, guess, fixed)``: 4 s of noisy positions under the excitation; a guess 30–40 % off
    every free parameter, with random signs (fixed seed per model)."""
    _, fixed, excitation = CASES[name]
    sys_ = system(name)
    ts = np.arange(int(round(DURATION * RATE)) + 1) / RATE
    u = None if excitation is None else np.asarray(excitation(jnp.asarray(ts)))
    data = idf.synthetic_experiment(sys_, sys_.defaults, duration=DURATION, rate=RATE, noise=NOISE, seed=0, inputs=u)
    free = [k for k in sys_.defaults if k not in fixed]
    rng = np.random.default_rng(sum(map(ord, name)))
    factor = 1.0 + rng.choice([-1.0, 1.0], len(free)) * rng.uniform(0.3, 0.4, len(free))
    guess = {k: sys_.defaults[k] * f for k, f in zip(free, factor, strict=True)}
    return sys_, data, guess, dict(fixed)


@functools.cache
def lm_fit(name):
    sys_, data, guess, fixed = case(name)
    return idf.fit(sys_, data, guess=guess, fixed=fixed, method=idf.LevenbergMarquardt())


def rel_diff(a, b):
    return max(abs(a[k] / b[k] - 1.0) for k in b)


def residual_at(name, res):
    """The residual function of the case and the decision vector of ``res`` (parameters, initial state)."""
    sys_, data, guess, fixed = case(name)
    problem, _, fixed_v, arrays, _ = prepare(sys_, as_experiments(data), guess=guess, fixed=fixed)
    fun = make_residual(problem, arrays, {k: jnp.asarray(v) for k, v in fixed_v.items()})
    x0 = res.initial_states[0]
    z = np.concatenate([problem.spec.to_z(res.params), np.asarray(x0["q0"]), np.asarray(x0["qd0"])])
    return fun, jnp.asarray(z)


def column_space_cosine(fun, z):
    """‖P_J r‖ / ‖r‖ by NumPy's QR of the Jacobian (an independent stationarity measure)."""
    r, J = residual_and_jacobian(fun, z)
    r, J = np.asarray(r), np.asarray(J)
    Q, _ = np.linalg.qr(J / np.linalg.norm(J, axis=0))
    return np.linalg.norm(Q.T @ r) / np.linalg.norm(r)


# ---------------------------------------------------------------------- the acceptance test
#: the spring-chain tests share its LM fit (functools.cache): one xdist worker runs them (tests/conftest.py)
SPRING_CHAIN = pytest.mark.xdist_group("gd_spring_chain")


@pytest.mark.parametrize("name", [pytest.param(n, marks=SPRING_CHAIN) if n == "spring_chain" else n for n in CASES])
def test_gd_reaches_the_lm_optimum(name):
    sys_, data, guess, fixed = case(name)
    lm = lm_fit(name)
    assert lm.converged, lm.message
    assert rel_diff(guess, lm.params) >= 0.2  # premise: the guess is far (30–40 % off the truth)
    gd = idf.fit(sys_, data, guess=guess, fixed=fixed, method=idf.GradientDescent())
    assert gd.converged, f"{name}: {gd.message} after {gd.iterations} iterations"
    err = rel_diff(gd.params, lm.params)
    assert err <= 1e-6, f"{name}: GD {gd.params} against LM {lm.params}: {err:.2e}"
    assert gd.cost <= lm.cost * (1.0 + 1e-10)
    # converged means stationary: checked independently at the returned point
    fun, z = residual_at(name, gd)
    assert column_space_cosine(fun, z) <= 1e-6


# ---------------------------------------------------------------------- no false success, and the stall message
def test_stalled_message_names_the_remedy():
    msg = RESULTS.stalled.message
    assert "stalled" in msg and "LevenbergMarquardt" in msg and "guess" in msg
    assert "raising max_iter will not help" in msg
    assert not RESULTS.stalled.converged
    assert "raise max_iter" in RESULTS.max_iter.message  # still right for a run that is making progress


def test_a_line_search_that_fails_away_from_a_stationary_point_is_a_stall_not_convergence():
    """A residual whose Jacobian is wrong (the sign of one sensitivity flipped, as a broken simulation
    derivative would be): the descent direction goes uphill in that coordinate, no step lowers the cost,
    and the point is far from stationary. The old rule (a failed line search with a small scaled
    gradient counts as convergence) is exactly what must not fire."""

    @jax.custom_jvp
    def flipped(z):
        return z

    @flipped.defjvp
    def _(primals, tangents):
        (z,), (t,) = primals, tangents
        return z, t * jnp.array([1.0, -1.0])

    fun = lambda z: jnp.stack([flipped(z)[0] - 1.0, flipped(z)[1] - 2.0, 0.1 * z[0]])
    out = minimize(gradient_descent(), fun, jnp.zeros(2), max_iter=200)
    assert int(out.reason) == RESULTS.stalled, RESULTS(int(out.reason)).message
    assert not bool(out.converged)
    assert abs(float(out.z[1]) - 2.0) > 1.0  # far from the optimum z1 = 2


@SPRING_CHAIN
def test_max_iter_while_making_progress_says_raise_max_iter():
    sys_, data, guess, fixed = case("spring_chain")
    res = idf.fit(sys_, data, guess=guess, fixed=fixed, method=idf.GradientDescent(max_iter=3))
    assert res.status == RESULTS.max_iter and not res.converged
    assert "raise max_iter" in res.message


@SPRING_CHAIN
def test_gd_stopped_far_from_the_optimum_is_not_reported_converged():
    """The user's case: the spring chain from its 30–40 % guess with a diagonal preconditioner (the former
    design's kind) is still short of LM's optimum after 300 iterations; it must not say converged."""
    sys_, data, guess, fixed = case("spring_chain")
    lm = lm_fit("spring_chain")
    res = idf.fit(sys_, data, guess=guess, fixed=fixed, method=idf.GradientDescent(precondition="jacobi", max_iter=300))
    assert rel_diff(res.params, lm.params) > 1e-6  # premise: stopped short of the optimum
    assert not res.converged, res.message
    assert res.status in (RESULTS.stalled, RESULTS.max_iter)


@SPRING_CHAIN
def test_lm_reference_agrees_with_scipy_least_squares():
    """The reference optimum itself: LM on the spring chain against scipy's trust-region reflective solver
    on the same residual (its own iterations; the Jacobian by jax for both)."""
    from scipy.optimize import least_squares

    lm = lm_fit("spring_chain")
    fun, z_lm = residual_at("spring_chain", lm)
    sys_, data, guess, fixed = case("spring_chain")
    _, _, _, _, z0 = prepare(sys_, as_experiments(data), guess=guess, fixed=fixed)
    f = jax.jit(fun)
    jac = jax.jit(jax.jacfwd(fun))
    ref = least_squares(
        lambda z: np.asarray(f(jnp.asarray(z))),
        np.asarray(z0),
        jac=lambda z: np.asarray(jac(jnp.asarray(z))),
        method="trf",
        x_scale="jac",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=2000,
    )
    p = len(lm.free)
    np.testing.assert_allclose(np.exp(np.asarray(z_lm[:p]) - ref.x[:p]), 1.0, rtol=0, atol=1e-7)
    np.testing.assert_allclose(lm.cost, ref.cost, rtol=1e-9)
