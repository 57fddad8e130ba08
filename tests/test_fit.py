"""identification.fit on the cart-pendulum, checked against the true parameters used to simulate the data,
finite differences and exact (noise-free) optima.

Cost control: every fit of a single 5 s / 50 Hz record with the initial state estimated shares one compiled
program (same problem structure and shapes, and the session-wide ``cart`` system of tests/conftest.py, which
test_batch.py uses too), so most tests below cost only their run time.

Rank promotion: tests/conftest.py switches on ``jax_numpy_rank_promotion="raise"``. The identification
package did not trace under it at first (implicit ``(N, k) * (k,)`` broadcasts in ``residuals.py`` and
``fit.py``); ``test_traces_under_strict_rank_promotion`` checks every fit path for that, and every test here
runs under the strict policy.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification._program import compile_count, compiled_fit, solve
from identification.optimizers import residual_and_jacobian
from identification.problem import prepare
from identification.residuals import make_residual

jax.config.update("jax_enable_x64", True)

TRUTH = dict(jaxlag.models.cart_pendulum().defaults)  # m1 1, m2 0.5, k 20, b 0.3, l 0.8, g 9.81
FREE = ("m1", "m2", "k", "b")
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}
DURATION, RATE = 5.0, 50.0
SIGMA = 1e-3
Q0, QD0 = (0.05, 0.3), (0.1, -0.2)
# Adam options that reach the noise-free optimum: lr 0.2 halving every 200 iterations, 2000 iterations.
ADAM_OPTIONS = {"learning_rate": 0.2, "decay_steps": 200.0}
ADAM_ITER = 2000


def synth(cart, **kw):
    kw = {"duration": DURATION, "rate": RATE, "noise": 0.0, "seed": 0, "substeps": 1, **kw}
    return idf.synthetic_experiment(cart, TRUTH, **kw)


def rel_err(params):
    return {k: abs(params[k] / TRUTH[k] - 1.0) for k in FREE}


def assert_recovered(res, tol):
    err = rel_err(res.params)
    assert max(err.values()) <= tol, f"relative errors {err} ({res.reason})"


@pytest.fixture(scope="module")
def clean(cart):
    """Noise-free, forced, default initial state (0.05, 0.2), data from the fit's own discretisation."""
    return synth(cart)


@pytest.fixture(scope="module")
def clean_fit(cart, clean):
    return idf.fit(cart, clean, guess=GUESS, fixed=FIXED, method="lm")


@pytest.fixture(scope="module")
def noisy(cart):
    return synth(cart, noise=SIGMA, seed=11, q0=Q0, qd0=QD0)


@pytest.fixture(scope="module")
def noisy_fit(cart, noisy):
    return idf.fit(cart, noisy, guess=GUESS, fixed=FIXED)


# ---------------------------------------------------------------------- the broadcast bug
def _strict_trace(cart, experiments, batched=False, **kw):
    problem, _, fixed_v, data, z0 = prepare(cart, experiments, guess=GUESS, fixed=FIXED, **kw)
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}

    def run(z0, data, fixed):
        return solve(problem, idf.LevenbergMarquardt(), True, False, batched, z0, data, fixed)

    if batched:
        run = jax.vmap(run, in_axes=(0, 0, None))
        z0, data = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), (z0, data))
    with jax.numpy_rank_promotion("raise"):
        jax.eval_shape(run, z0, data, fixed_j)


@pytest.mark.parametrize("case", ["single", "multiple_shooting", "batched"])
def test_traces_under_strict_rank_promotion(cart, clean, case):
    """The test-suite's policy (conftest.py) is jax_numpy_rank_promotion='raise' for all library code."""
    if case == "single":
        _strict_trace(cart, [clean])
    elif case == "multiple_shooting":
        _strict_trace(cart, [clean], shooting=idf.MultipleShooting(segments=5))
    else:
        _strict_trace(cart, [clean], batched=True)


# ---------------------------------------------------------------------- noise-free recovery
def test_noise_free_recovery_lm(clean_fit):
    assert clean_fit.converged, clean_fit.message
    assert_recovered(clean_fit, 1e-8)
    assert clean_fit.identifiable and clean_fit.undetermined == []
    assert all(math.isfinite(clean_fit.stderr[k]) for k in FREE)
    assert clean_fit.cost < 1e-20
    assert set(clean_fit.fixed) == {"l", "g"} and clean_fit.free == FREE


def test_history_covers_exactly_the_iterations(clean_fit):
    """minimize: entry i of the history is after evaluation i + 1, so `iterations` entries are valid."""
    h = clean_fit.history
    n = clean_fit.iterations
    assert 1 < n < 100
    for k in ("cost", "grad_norm", "damping"):
        assert np.all(np.isfinite(h[k])), (k, h[k][-3:])
        assert len(h[k]) == n, (k, len(h[k]), n)
    assert bool(h["accepted"][0])
    np.testing.assert_allclose(h["cost"][-1], clean_fit.cost, rtol=1e-12, atol=1e-300)


def test_noise_free_recovery_gd(cart, clean):
    res = idf.fit(cart, clean, guess=GUESS, fixed=FIXED, method="gd")
    assert res.converged, res.message
    assert_recovered(res, 1e-8)


def test_gd_on_noisy_data_converges_to_the_lm_optimum(cart, noisy, noisy_fit):
    """Near the optimum of a noisy problem the simulated cost is only determined to ~1e-12 relative, so
    the line search finds no lower cost: at a near-stationary point that is convergence (reason 2), and
    the point is the least-squares optimum (LM's) to the issue's 1e-6."""
    res = idf.fit(cart, noisy, guess=GUESS, fixed=FIXED, method="gd")
    assert res.converged, res.message
    err = max(abs(res.params[k] / noisy_fit.params[k] - 1.0) for k in FREE)
    assert err <= 1e-6, err
    assert res.cost <= noisy_fit.cost * (1.0 + 1e-9)


def test_noise_free_recovery_adam(cart, clean):
    res = idf.fit(cart, clean, guess=GUESS, fixed=FIXED, method="adam", options=ADAM_OPTIONS, max_iter=ADAM_ITER)
    # Adam's relative-step test never fires with a decaying-but-finite learning rate, so it runs to
    # max_iter (status 5); the point it returns is what matters here.
    assert_recovered(res, 1e-8)


# ---------------------------------------------------------------------- noisy recovery
def test_noisy_recovery_within_uncertainty(noisy_fit):
    res = noisy_fit
    assert res.converged, res.message
    assert res.identifiable
    for k in FREE:
        se = res.stderr[k]
        assert 0 < se < 0.05 * TRUTH[k], (k, se)
        assert abs(res.params[k] - TRUTH[k]) <= 4 * se, (k, res.params[k], se)
        lo, hi = res.ci95[k]
        assert lo < TRUTH[k] < hi, (k, lo, hi)
        assert lo < res.params[k] < hi
    for ch in ("x", "theta"):
        assert abs(res.fit_quality[ch]["rms"] / SIGMA - 1.0) < 0.2, res.fit_quality
        assert res.fit_quality[ch]["fit_percent"] > 95.0
    assert abs(math.sqrt(res.sigma2) / SIGMA - 1.0) < 0.2
    np.testing.assert_allclose(np.diag(res.correlation), 1.0, rtol=1e-12)


def test_covariance_matches_finite_difference_gauss_newton(residual_at, noisy, noisy_fit):
    """cov_p = s² D [(JᵀJ)⁻¹]_pp D with J by central differences (D = diag(p): log transform)."""
    res = noisy_fit
    fun, _, z = residual_at(noisy, res)
    J = _fd_jacobian(fun, z)
    r = np.asarray(fun(z))
    m, nz = J.shape
    s2 = r @ r / (m - nz)
    np.testing.assert_allclose(res.sigma2, s2, rtol=1e-8)
    cov_z = s2 * np.linalg.inv(J.T @ J)[:4, :4]
    p = np.array([res.params[k] for k in FREE])
    np.testing.assert_allclose(res.covariance, cov_z * p[:, None] * p[None, :], rtol=1e-5)
    np.testing.assert_allclose([res.stderr[k] for k in FREE], p * np.sqrt(np.diag(cov_z)), rtol=1e-5)


# ---------------------------------------------------------------------- identifiability
def test_free_response_is_not_identifiable(cart):
    """With F = 0, scaling m1, m2, k, b together leaves the motion unchanged: direction (1,1,1,1)/2 in ln p."""
    data = synth(cart, free_response=True, q0=Q0, qd0=QD0)
    assert np.all(data.inputs["F1"] == 0) and np.all(data.inputs["F2"] == 0)
    res = idf.fit(cart, data, guess=GUESS, fixed=FIXED)
    assert not res.identifiable
    assert len(res.undetermined) >= 1
    d = res.undetermined[0]
    assert set(d) == set(FREE)
    for k in FREE:
        assert abs(abs(d[k]) - 0.5) < 0.05, d
    signs = {np.sign(d[k]) for k in FREE}
    assert len(signs) == 1  # ±(0.5, 0.5, 0.5, 0.5): all the same sign
    for k in FREE:
        assert res.stderr[k] == math.inf, res.stderr
    assert "NOT locally identifiable" in res.message
    # the data are still fitted exactly along the valley: the ratios are determined
    assert res.cost < 1e-16
    ratio = {k: res.params[k] / TRUTH[k] for k in FREE}
    np.testing.assert_allclose(list(ratio.values()), ratio["m1"], rtol=1e-6)


def test_forced_response_is_identifiable(clean_fit):
    assert clean_fit.identifiable
    assert clean_fit.undetermined == []
    S = clean_fit.singular_values
    assert S[-1] / S[0] > 1e-4


# ---------------------------------------------------------------------- initial state
def test_initial_state_estimation(cart):
    data = synth(cart, q0=Q0, qd0=QD0)
    res = idf.fit(cart, data, guess=GUESS, fixed=FIXED)
    assert res.converged, res.message
    assert res.settings["estimate_initial_state"] == [True]
    assert len(res.initial_states) == 1
    np.testing.assert_allclose(res.initial_states[0]["q0"], Q0, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.initial_states[0]["qd0"], QD0, rtol=0, atol=1e-8)
    assert_recovered(res, 1e-8)


# ---------------------------------------------------------------------- several experiments
def test_two_experiments_share_parameters(cart):
    N = int(round(DURATION * RATE)) + 1
    ts = np.arange(N) / RATE
    small = np.asarray(cart.metadata["excitation"](ts, amplitude=0.7))
    e1 = synth(cart)  # amplitude 2, q0 (0.05, 0.2)
    e2 = synth(cart, inputs=small, q0=(-0.1, 0.6), qd0=(0.2, -0.5))
    res = idf.fit(cart, [e1, e2], guess=GUESS, fixed=FIXED)
    assert res.converged, res.message
    assert_recovered(res, 1e-8)
    assert len(res.initial_states) == 2
    np.testing.assert_allclose(res.initial_states[0]["q0"], [0.05, 0.2], atol=1e-8)
    np.testing.assert_allclose(res.initial_states[0]["qd0"], [0.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(res.initial_states[1]["q0"], [-0.1, 0.6], atol=1e-8)
    np.testing.assert_allclose(res.initial_states[1]["qd0"], [0.2, -0.5], atol=1e-8)
    assert set(res.fit_quality) == {"x[0]", "theta[0]", "x[1]", "theta[1]"}
    assert res.n_data == 2 * N * 2


# ---------------------------------------------------------------------- bad input
def test_bad_input_messages(cart, clean):
    with pytest.raises(ValueError) as err:
        idf.fit(cart, clean, guess={**GUESS, "m3": 1.0}, fixed=FIXED)
    msg = str(err.value)
    assert "'m3'" in msg and all(f"'{k}'" in msg for k in TRUTH)
    with pytest.raises(ValueError, match=r"\['b'\].*neither free.*nor fixed"):
        idf.fit(cart, clean, guess={k: v for k, v in GUESS.items() if k != "b"}, fixed=FIXED)
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match=r"m1=.*not positive"):
            idf.fit(cart, clean, guess={**GUESS, "m1": bad}, fixed=FIXED)
    with pytest.raises(ValueError, match=r"unknown method 'newton'.*lm"):
        idf.fit(cart, clean, guess=GUESS, fixed=FIXED, method="newton")
    with pytest.raises(ValueError, match=r"both in guess"):
        idf.fit(cart, clean, guess=GUESS, fixed={**FIXED, "m1": 1.0})
    with pytest.raises(ValueError, match=r"typo|unknown parameter"):
        idf.fit(cart, clean, guess=GUESS, fixed={"l": 0.8, "gg": 9.81})
    with pytest.raises(ValueError, match=r"unknown solver"):
        idf.fit(cart, clean, guess=GUESS, fixed=FIXED, solver="euler")
    with pytest.raises(TypeError):
        idf.fit(cart, {"x": np.zeros(3)}, guess=GUESS, fixed=FIXED)


# ---------------------------------------------------------------------- the Jacobian
@pytest.fixture(scope="module")
def residual_at(cart, clean):
    """``(fun, jac, z)`` for data of the 5 s shape at a fit result: the fit's own residual (single shooting,
    initial state estimated) compiled once with the data as an argument, its forward-mode Jacobian, and
    the decision vector of the result."""

    def build(data):
        return prepare(cart, [data], guess=GUESS, fixed=FIXED)

    problem, _, fixed_v, _, _ = build(clean)
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    f = jax.jit(lambda z, arrays: make_residual(problem, arrays, fixed_j)(z))
    jac = jax.jit(lambda z, arrays: residual_and_jacobian(make_residual(problem, arrays, fixed_j), z))

    def at(data, res):
        prob, _, _, arrays, z0 = build(data)
        assert prob == problem
        z = np.concatenate(
            [np.log([res.params[k] for k in FREE]), res.initial_states[0]["q0"], res.initial_states[0]["qd0"]]
        )
        assert z.shape == z0.shape
        return (lambda z: f(z, arrays)), (lambda z: jac(z, arrays)), jnp.asarray(z)

    return at


def _fd_jacobian(fun, z, h=1e-5):
    cols = []
    for j in range(z.shape[0]):
        e = jnp.zeros_like(z).at[j].set(h)
        cols.append((np.asarray(fun(z + e)) - np.asarray(fun(z - e))) / (2 * h))
    return np.stack(cols, axis=1)


def test_final_jacobian_matches_finite_differences(residual_at, clean, clean_fit):
    fun, jac, z = residual_at(clean, clean_fit)
    r, J = jac(z)
    J = np.asarray(J)
    np.testing.assert_allclose(np.asarray(r), np.asarray(fun(z)), rtol=0, atol=1e-14)
    assert np.max(np.abs(np.asarray(r))) < 1e-9  # at the exact optimum
    Jfd = _fd_jacobian(fun, z)
    assert np.linalg.norm(J - Jfd) <= 1e-6 * np.linalg.norm(J)
    for j in range(J.shape[1]):
        assert np.linalg.norm(J[:, j] - Jfd[:, j]) <= 1e-6 * np.linalg.norm(J[:, j]), j


# ---------------------------------------------------------------------- compiled-program reuse
def test_second_fit_does_not_recompile(cart, clean_fit):
    before, compiles = compiled_fit.cache_info(), compile_count()
    data = synth(cart, noise=SIGMA, seed=99)  # new data, same shapes
    res = idf.fit(cart, data, guess={"m1": 1.2, "m2": 0.6, "k": 18.0, "b": 0.4}, fixed=FIXED)
    after = compiled_fit.cache_info()
    assert res.converged
    assert compile_count() == compiles, "new data of the same shapes must not compile a new program"
    assert after.hits > before.hits and after.misses == before.misses
    assert max(rel_err(res.params).values()) < 0.05


# ---------------------------------------------------------------------- multiple shooting
# A 30 s noise-free record of a large swing (theta0 = 2.5 rad, near the top) under the default forcing.
# From the guess below (factors 0.7, 1.2, 0.7, 2.0 on m1, m2, k, b), single shooting wanders in the rough
# cost landscape of the long simulation and stops at max_iter ~80 % off; 15-segment multiple shooting
# (with its single-shooting polish) reaches the truth to ~1e-14.
MS_Q0, MS_QD0 = (0.05, 2.5), (0.0, 0.0)
MS_GUESS = {"m1": 0.7, "m2": 0.6, "k": 14.0, "b": 0.6}


@pytest.fixture(scope="module")
def long_record(cart):
    return synth(cart, duration=30.0, q0=MS_Q0, qd0=MS_QD0)


def test_single_shooting_fails_on_long_record(cart, long_record):
    res = idf.fit(cart, long_record, guess=MS_GUESS, fixed=FIXED)
    err = max(rel_err(res.params).values())
    assert (not res.converged) or err > 1e-2, (res.status, err)
    assert err > 1e-2, f"premise: single shooting should not find the truth (error {err:.2e})"


def test_multiple_shooting_recovers_truth_on_long_record(cart, long_record):
    res = idf.fit(cart, long_record, guess=MS_GUESS, fixed=FIXED, shooting="multiple", segments=15)
    assert res.converged, res.message
    assert_recovered(res, 1e-8)
    assert res.settings["shooting"] == "multiple" and res.settings["segments"] == [15]
    assert any(k.startswith("multiple_shooting_") for k in res.history)
    # the polish is single shooting, so the result is one continuous trajectory from the initial state
    np.testing.assert_allclose(res.initial_states[0]["q0"], MS_Q0, atol=1e-8)
    np.testing.assert_allclose(res.initial_states[0]["qd0"], MS_QD0, atol=1e-8)
    assert res.fit_quality["theta"]["rms"] < 1e-8


def test_host_analysis_equals_the_jax_analysis(cart):
    """The analysis is one function for ``xp=numpy`` (what fit and fit_batch run) and ``jax.numpy``
    (vmappable, for users' programs): both must agree, for a well-determined and a rank-deficient
    Jacobian (one column the sum of two others: one undetermined direction, infinite standard errors)."""
    from identification.parameters import make_spec
    from identification.uncertainty import analyse

    spec, _, _ = make_spec(cart, {"m1": 1.2, "m2": 0.4, "k": 18.0, "b": 0.25}, {"l": 0.8, "g": 9.81}, "auto", None)
    rng = np.random.default_rng(3)
    z = np.concatenate([spec.to_z({"m1": 1.2, "m2": 0.4, "k": 18.0, "b": 0.25}), rng.normal(size=4)])
    r = 1e-3 * rng.normal(size=400)
    J_full = rng.normal(size=(400, 8))
    J_def = J_full.copy()
    J_def[:, 3] = J_def[:, 1] + J_def[:, 2]
    for J, identifiable in ((J_full, True), (J_def, False)):
        a_np = analyse(spec, z, r, J, 0.5 * r @ r, 400, False, 1e-7, xp=np)
        a_jx = analyse(spec, jnp.asarray(z), jnp.asarray(r), jnp.asarray(J), jnp.asarray(0.5 * r @ r), 400, False, 1e-7)
        assert bool(a_np.identifiable) == bool(a_jx.identifiable) == identifiable
        S = np.asarray(a_jx.singular_values)
        np.testing.assert_allclose(a_np.singular_values, S, rtol=1e-10, atol=1e-12 * S[0])  # zero ones: roundoff
        np.testing.assert_array_equal(np.isinf(a_np.se_z), np.isinf(np.asarray(a_jx.se_z)))
        fin = np.isfinite(a_np.se_z)
        np.testing.assert_allclose(a_np.se_z[fin], np.asarray(a_jx.se_z)[fin], rtol=1e-10)
        np.testing.assert_allclose(a_np.cov_z, a_jx.cov_z, rtol=1e-9, atol=1e-14)
    assert not np.all(np.isfinite(a_np.se_z))


def test_reduced_and_batched_analysis_equal_the_direct_one(cart):
    """fit_batch reduces each Jacobian in its program to the (p, p) factor of reduce_jacobian and analyses
    the whole batch in NumPy at once: that must equal analysing each full Jacobian, for well-determined
    and rank-deficient elements, and a non-finite element gets NaN without touching the others."""
    from identification.parameters import make_spec
    from identification.uncertainty import analyse, reduce_jacobian

    spec, _, _ = make_spec(cart, {"m1": 1.2, "m2": 0.4, "k": 18.0, "b": 0.25}, {"l": 0.8, "g": 9.81}, "auto", None)
    rng = np.random.default_rng(5)
    B, m = 4, 300
    z = np.stack(
        [
            np.concatenate([spec.to_z({"m1": 1.2 + 0.1 * i, "m2": 0.4, "k": 18.0, "b": 0.25}), rng.normal(size=4)])
            for i in range(B)
        ]
    )
    J = rng.normal(size=(B, m, 8)) * np.logspace(0, 2, 8)[None, None, :]
    J[1, :, 3] = J[1, :, 1] - 2.0 * J[1, :, 0]  # element 1: one undetermined direction
    cost = 0.5 * 1e-6 * m * (1.0 + np.arange(B))
    R = np.asarray(jax.vmap(lambda j: reduce_jacobian(j, spec.n_free))(jnp.asarray(J)))
    assert R.shape == (B, 4, 4)
    batched = analyse(spec, z, None, R, cost, m, False, 1e-7, xp=np, n_z=8)
    for i in range(B):
        ref = analyse(spec, z[i], None, J[i], cost[i], m, False, 1e-7, xp=np)
        assert bool(batched.identifiable[i]) == bool(ref.identifiable) == (i != 1)
        np.testing.assert_allclose(
            batched.singular_values[i], ref.singular_values, rtol=1e-10, atol=1e-12 * ref.singular_values[0]
        )
        np.testing.assert_array_equal(np.isinf(batched.se_z[i]), np.isinf(ref.se_z))
        fin = np.isfinite(ref.se_z)
        np.testing.assert_allclose(batched.se_z[i][fin], ref.se_z[fin], rtol=1e-9)
        np.testing.assert_allclose(batched.sigma2[i], ref.sigma2, rtol=1e-14)
    bad = J.copy()
    bad[2, 5, 1] = np.nan
    Rb = np.asarray(jax.vmap(lambda j: reduce_jacobian(j, spec.n_free))(jnp.asarray(bad)))
    with_bad = analyse(spec, z, None, Rb, cost, m, False, 1e-7, xp=np, n_z=8)
    assert np.all(np.isnan(with_bad.se_z[2])) and not bool(with_bad.identifiable[2])
    for i in (0, 1, 3):
        np.testing.assert_array_equal(with_bad.se_z[i], batched.se_z[i])
