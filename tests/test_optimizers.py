"""identification.optimizers: LM, gradient descent and Adam through ``minimize``.

Independent truths: the Rosenbrock minimum (1, 1), numpy.linalg.lstsq for a linear least-squares
problem, and functions whose non-finite region is known by construction.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification.optimizers import REASONS, adam, gradient_descent, levenberg_marquardt, minimize

jax.config.update("jax_enable_x64", True)

# Adam needs a slowly decaying learning rate here: lr 0.1 halving every 1000 iterations reaches the
# Rosenbrock minimum (1, 1) to ~1e-10 in ~8800 iterations. The defaults (lr 0.05 halving every 150)
# stall: near (-0.28, 0.08) on Rosenbrock, ~1e-2 off the linear least-squares solution for seed 1.
ADAM_OPTIONS = {"learning_rate": 0.1, "decay_steps": 1000.0}
ADAM_ITER = 10_000

OPTIMIZERS = {
    "lm": (lambda: levenberg_marquardt(), 100),
    "gd": (lambda: gradient_descent(), 5000),
    "adam": (lambda: adam(**ADAM_OPTIONS), ADAM_ITER),
}


def rosen(z):
    return jnp.stack([10.0 * (z[1] - z[0] ** 2), 1.0 - z[0]])


ROSEN_START = jnp.array([-1.2, 1.0])


def _run(opt, fun, z0, max_iter):
    return jax.jit(lambda z: minimize(opt, fun, z, max_iter=max_iter))(z0)


# ---------------------------------------------------------------------- Rosenbrock
@pytest.mark.parametrize("name", ["lm", "gd"])
def test_rosenbrock_lm_gd(name):
    make, max_iter = OPTIMIZERS[name]
    out = _run(make(), rosen, ROSEN_START, max_iter)
    assert bool(out.converged), REASONS[int(out.reason)]
    np.testing.assert_allclose(np.asarray(out.z), [1.0, 1.0], rtol=0, atol=1e-8)
    assert float(out.cost) < 1e-15
    assert 0 < int(out.iterations) <= max_iter


def test_rosenbrock_adam():
    make, max_iter = OPTIMIZERS["adam"]
    out = _run(make(), rosen, ROSEN_START, max_iter)
    np.testing.assert_allclose(np.asarray(out.z), [1.0, 1.0], rtol=0, atol=1e-4)
    # the reported cost is the cost at the reported point
    np.testing.assert_allclose(float(out.cost), 0.5 * float(jnp.sum(rosen(out.z) ** 2)), rtol=1e-10, atol=1e-300)


# ---------------------------------------------------------------------- linear least squares
LINEAR_SEEDS = (0, 1, 1234)


def _linear_problem(seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((8, 3))
    assert np.linalg.cond(A) < 10.0  # well conditioned
    b = rng.standard_normal(8)  # non-zero residual at the optimum
    return A, b, np.linalg.lstsq(A, b, rcond=None)[0]


@functools.lru_cache
def _linear_solver(name, max_iter=None, batched=False):
    """One compiled program per optimizer; A and b are arguments, so every seed reuses it."""
    make, full_iter = OPTIMIZERS[name]
    opt = make()
    run = lambda z0, A, b: minimize(opt, lambda z: A @ z - b, z0, max_iter=max_iter or full_iter)
    return jax.jit(jax.vmap(run, in_axes=(0, None, None)) if batched else run)


@pytest.mark.parametrize("seed", LINEAR_SEEDS)
@pytest.mark.parametrize("name,atol", [("lm", 1e-10), ("gd", 1e-10), ("adam", 1e-6)])
def test_linear_least_squares(name, atol, seed):
    A, b, z_star = _linear_problem(seed)
    out = _linear_solver(name)(jnp.zeros(3), jnp.asarray(A), jnp.asarray(b))
    assert bool(out.converged), REASONS[int(out.reason)]
    np.testing.assert_allclose(
        np.asarray(out.z),
        z_star,
        rtol=0,
        atol=atol,
        err_msg=f"{name} stopped with reason {int(out.reason)}: {REASONS[int(out.reason)]}",
    )
    r = A @ z_star - b
    np.testing.assert_allclose(float(out.cost), 0.5 * r @ r, rtol=1e-8)


# ---------------------------------------------------------------------- jit / vmap / retrace
# vmapped and individual runs differ only by roundoff (batched dot products). LM and GD are deterministic
# contractions, so that stays at roundoff; Adam's normalised step m/sqrt(v) is O(lr) even when the gradient
# is pure roundoff, so its end point wanders by ~1e-9 -- compare it exactly on a short horizon instead.
@pytest.mark.parametrize(
    "name,max_iter,atol", [("lm", None, 1e-12), ("gd", None, 1e-12), ("adam", 300, 1e-13), ("adam", None, 1e-8)]
)
def test_vmap_equals_individual(name, max_iter, atol):
    A, b, z_star = _linear_problem(1234)
    A, b = jnp.asarray(A), jnp.asarray(b)
    short = max_iter is not None
    starts = jnp.asarray(np.random.default_rng(7).standard_normal((4, 3)) * 3.0)
    run = _linear_solver(name, max_iter)
    batched = _linear_solver(name, max_iter, batched=True)(starts, A, b)
    for i in range(starts.shape[0]):
        single = run(starts[i], A, b)
        np.testing.assert_allclose(np.asarray(batched.z[i]), np.asarray(single.z), rtol=0, atol=atol)
        np.testing.assert_allclose(float(batched.cost[i]), float(single.cost), rtol=1e-13)
        assert bool(batched.converged[i]) == bool(single.converged)
        if short:
            assert int(batched.iterations[i]) == int(single.iterations) == max_iter
    if short:
        return
    # sanity: they solved the problem (the tight comparison with lstsq is test_linear_least_squares)
    np.testing.assert_allclose(np.asarray(batched.z), np.broadcast_to(z_star, (4, 3)), rtol=0, atol=1e-6)


def test_vmap_rosenbrock_lm():
    starts = jnp.array([[-1.2, 1.0], [2.0, -1.0], [0.5, 0.5]])
    opt = levenberg_marquardt()
    out = jax.jit(jax.vmap(lambda z: minimize(opt, rosen, z, max_iter=100)))(starts)
    assert np.all(np.asarray(out.converged))
    np.testing.assert_allclose(np.asarray(out.z), np.ones((3, 2)), rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", ["lm", "gd", "adam"])
def test_no_retrace_on_second_call(name):
    counts = {"outer": 0, "residual": 0}

    def fun(z):
        counts["residual"] += 1
        return rosen(z)

    make, max_iter = OPTIMIZERS[name]
    opt = make()

    def outer(z0):
        counts["outer"] += 1
        return minimize(opt, fun, z0, max_iter=max_iter)

    f = jax.jit(outer)
    a = f(jnp.array([-1.2, 1.0]))
    jax.block_until_ready(a.z)
    after_first = dict(counts)
    assert after_first["outer"] == 1 and after_first["residual"] >= 1
    b = f(jnp.array([0.3, -0.7]))
    jax.block_until_ready(b.z)
    assert counts == after_first, f"retraced: {after_first} -> {counts}"
    assert not np.allclose(np.asarray(a.history.cost[:3]), np.asarray(b.history.cost[:3]))  # really new input


# ---------------------------------------------------------------------- non-finite residuals
def _nan_beyond_two(base):
    def fun(z):
        r = base(z)
        return jnp.where(z[0] > 2.0, jnp.full_like(r, jnp.nan), r)

    return fun


def test_lm_never_accepts_a_nan_step_optimum_inside_region():
    """The unconstrained optimum z0 = 3 lies in the NaN region: LM must stay at z0 <= 2."""
    base = lambda z: jnp.stack([z[0] - 3.0, z[1] - 1.0])
    out = minimize(levenberg_marquardt(), _nan_beyond_two(base), jnp.zeros(2), max_iter=100)
    it = int(out.iterations)
    assert np.isfinite(float(out.cost))
    assert float(out.z[0]) <= 2.0
    np.testing.assert_allclose(float(out.cost), 0.5 * float(jnp.sum(base(out.z) ** 2)), rtol=1e-12)
    acc = np.asarray(out.history.accepted[:it])
    cost = np.asarray(out.history.cost[:it])
    assert np.all(np.isfinite(cost[acc]))
    assert not np.all(acc)  # some trials (into the NaN region) were rejected
    assert np.all(np.diff(cost[acc]) <= 1e-15)  # accepted costs never increase


def test_lm_steps_around_nan_region_to_interior_optimum():
    """Optimum z = (1, 0) is finite, but the first LM step from z0 = -2 lands at z0 > 2 (NaN): it must be
    rejected and the fit must still reach the optimum."""
    base = lambda z: jnp.stack([jnp.arctan(z[0] - 1.0), z[1]])
    start = jnp.array([-2.0, 0.5])
    probe = minimize(levenberg_marquardt(), base, start, max_iter=2)  # without the NaN region
    assert float(probe.state.z[0]) > 2.0, "test premise: the undamped path enters z0 > 2"
    out = minimize(levenberg_marquardt(), _nan_beyond_two(base), start, max_iter=200)
    it = int(out.iterations)
    assert bool(out.converged), REASONS[int(out.reason)]
    np.testing.assert_allclose(np.asarray(out.z), [1.0, 0.0], atol=1e-8)
    acc = np.asarray(out.history.accepted[:it])
    cost = np.asarray(out.history.cost[:it])
    assert np.all(np.isfinite(cost[acc]))
    assert not acc[1]  # the step into z0 > 2 was rejected


@pytest.mark.parametrize("name", ["lm", "gd", "adam"])
def test_nan_at_start_reason_6(name):
    make, max_iter = OPTIMIZERS[name]
    fun = _nan_beyond_two(lambda z: jnp.stack([z[0] - 1.0, z[1]]))
    out = minimize(make(), fun, jnp.array([2.5, 0.0]), max_iter=max_iter)
    assert int(out.reason) == 6, REASONS[int(out.reason)]
    assert not bool(out.converged)
    assert int(out.iterations) == 1


def _exp_fit_problem():
    """A non-zero-residual nonlinear least-squares problem: y = a·exp(-b t) + c plus fixed noise."""
    t = jnp.linspace(0.0, 4.0, 60)
    noise = 0.02 * jnp.sin(7.3 * t) * jnp.cos(2.1 * t + 0.4)
    y = 2.0 * jnp.exp(-1.3 * t) + 0.5 + noise
    return lambda z: z[0] * jnp.exp(-z[1] * t) + z[2] - y, jnp.array([1.0, 0.5, 0.0])


def test_lm_final_unevaluated_step_reaches_the_scipy_optimum():
    """The shortcut that takes a tiny last step without evaluating it ends on the same optimum as
    scipy's MINPACK at tight tolerance, with one evaluation fewer than without it; r and J are those of
    the point one step before (relative distance <= final_step)."""
    from scipy.optimize import least_squares

    fun, z0 = _exp_fit_problem()
    ref = least_squares(
        lambda z: np.asarray(fun(jnp.asarray(z))), np.asarray(z0), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15
    ).x
    with_cut = _run(levenberg_marquardt(), fun, z0, 100)
    without = _run(levenberg_marquardt(final_step=0.0), fun, z0, 100)
    for out in (with_cut, without):
        assert int(out.reason) in (2, 3)
        # MINPACK and this LM agree to 1e-10 relative here (b is the worst-determined component)
        np.testing.assert_allclose(np.asarray(out.z), ref, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(with_cut.z), np.asarray(without.z), rtol=1e-12)
    assert int(with_cut.reason) == 3
    assert int(with_cut.iterations) == int(without.iterations) - 1
    r_at_end = fun(with_cut.z)
    assert float(jnp.linalg.norm(with_cut.state.r - r_at_end)) <= 1e-6 * float(jnp.linalg.norm(r_at_end))
    assert float(jnp.linalg.norm(with_cut.state.r - r_at_end)) > 0.0


# ---------------------------------------------------------------------- the LM linear solver
def test_lm_jnp_linear_solver_matches_lapack():
    """linear_solver='jnp' (what fit_batch uses: no LAPACK call) takes the same steps as LAPACK's
    Cholesky, on a problem with more than 4 unknowns (where the Cholesky is used at all): a noise-free
    exponential-sum fit whose optimum is the generating parameters."""
    t = jnp.linspace(0.0, 3.0, 60)
    true = jnp.array([1.0, 0.5, -0.7, 2.0, 0.3, 1.3])

    def model(z):
        a, k = z[:3], z[3:]
        return jnp.sum(a[:, None] * jnp.exp(-k[:, None] * t[None, :]), axis=0)

    y = model(true)
    fun = lambda z: model(z) - y
    z0 = jnp.array([0.8, 0.7, -0.5, 1.7, 0.4, 1.1])
    outs = {
        s: jax.jit(lambda z, s=s: minimize(levenberg_marquardt(linear_solver=s), fun, z, max_iter=200))(z0)
        for s in ("lapack", "jnp")
    }
    for out in outs.values():
        assert bool(out.converged), REASONS[int(out.reason)]
        np.testing.assert_allclose(np.asarray(out.z), np.asarray(true), rtol=1e-8)
    assert int(outs["jnp"].iterations) == int(outs["lapack"].iterations)
    np.testing.assert_allclose(np.asarray(outs["jnp"].z), np.asarray(outs["lapack"].z), rtol=1e-12)
    with pytest.raises(ValueError, match="linear_solver must be 'lapack' or 'jnp'"):
        levenberg_marquardt(linear_solver="qr")
