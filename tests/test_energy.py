"""``jaxlag.energy_balance`` against independent references.

The references never call jaxlag's energy code: the cart-pendulum energy and equations of motion are
the hand-written closed form of ``conftest.py``, and the works are integrated by scipy's DOP853 (rtol
1e-12) on a state augmented with ``W_diss' = b ẋ²`` and ``W_in' = F1 ẋ + F2 (ẋ + l cos θ θ̇)`` (F2 acts
at the rod's tip, whose horizontal velocity that is). Checked: conservation without damping or input,
with an RK4 drift that falls as h⁴; the decay of a damped motion equals the dissipated work; the input
work of forced motions (sampled linear and zero-order-hold inputs, a smooth callable input); the
residual shrinks at the quadrature's order (4 for "hermite", 2 for "trapezoid") on accurate samples;
jit, vmap, grad; and the errors on bad arguments.

Compile time dominates, so the grids are shared: every distinct (system, number of samples, input kind,
quadrature) is one compile, and step sizes are changed by spacing a fixed-length grid.
"""

import doctest
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
import jaxlag.energy

N_C = 1001  # free motion: 1000 RK4 steps
N_F = 501  # forced motion: 500 RK4 steps of 0.01 s
N_O = 401  # convergence order: 400 samples of a scipy reference
Y0 = np.array([0.1, 1.0, 0.0, 0.5])


def _sim(system, params, ts, inputs=None, y0=Y0):
    return jaxlag.simulate(
        system=system, params=params, q0=jnp.asarray(y0[:2]), qd0=jnp.asarray(y0[2:]), ts=jnp.asarray(ts), inputs=inputs
    )


def _augmented(closed_form, p, F1=None, F2=None):
    """Closed-form cart-pendulum state plus the two works, for solve_ivp."""
    f = closed_form.ode(p, F1=F1, F2=F2)

    def g(t, y):
        x, th, xd, thd = y[:4]
        u1 = 0.0 if F1 is None else float(F1(t))
        u2 = 0.0 if F2 is None else float(F2(t))
        return [*f(t, y[:4]), p["b"] * xd * xd, u1 * xd + u2 * (xd + p["l"] * math.cos(th) * thd)]

    return g


def _sampled_reference(closed_form, ivp, p, ts, U, kind, with_F2=True, **tol):
    """DOP853 restarted at every sample, the inputs U interpolated as a Signal of that kind does."""

    def fun(t, y, i):
        if kind == "linear":
            F = [lambda s, j=j: np.interp(s, ts, U[:, j]) for j in range(2)]
        else:
            F = [lambda s, j=j: U[i, j] for j in range(2)]
        return _augmented(closed_form, p, F[0], F[1] if with_F2 else None)(t, y)

    return ivp.piecewise(fun, ts, np.r_[Y0, 0.0, 0.0], **tol)


def _traj(ts, Y):
    return jaxlag.Trajectory(
        t=jnp.asarray(ts), q=jnp.asarray(Y[:, :2]), qd=jnp.asarray(Y[:, 2:4]), status=jnp.zeros((), jnp.int32), stats={}
    )


# a smooth input, as a JAX callable (for jaxlag) and as floats (for scipy)
def smooth_u(t):
    return jnp.stack([1.5 * jnp.sin(2.1 * t) + 0.7 * jnp.cos(3.3 * t), 0.4 * jnp.sin(1.3 * t + 0.2)])


def smooth_F1(t):
    return 1.5 * math.sin(2.1 * t) + 0.7 * math.cos(3.3 * t)


def smooth_F2(t):
    return 0.4 * math.sin(1.3 * t + 0.2)


# ---------------------------------------------------------------------------------------- conservation
def test_conservation_without_damping_or_input_drifts_at_rk4_order(cart, closed_form):
    """b = 0, no input: no work at all, E equals the hand-written T + V, and the residual (= E − E0, the
    RK4 energy error) falls as h⁴. Measured max |E − E0| / E0 over the first 5 s at h = 0.02, 0.01,
    0.005 s: 2.3e-6, 7.8e-8, 3.3e-9 (halvings 2^4.9, 2^4.6: RK4's h⁴ with its higher-order terms).
    Bounds: 1e-6 at h = 0.01, every halving at least 2^3.5."""
    p = {**cart.defaults, "b": 0.0}
    drift = []
    for h in (0.02, 0.01, 0.005):
        ts = np.arange(N_C) * h
        tr = _sim(cart, p, ts)
        bal = jaxlag.energy_balance(cart, p, tr)
        E_ref = closed_form.energy(np.asarray(tr.q), np.asarray(tr.qd), p)
        np.testing.assert_allclose(np.asarray(bal.energy), E_ref, rtol=1e-14, atol=0)
        assert np.all(np.asarray(bal.dissipated_work) == 0.0) and np.all(np.asarray(bal.input_work) == 0.0)
        np.testing.assert_array_equal(np.asarray(bal.residual), np.asarray(bal.energy - bal.energy[0]))
        k = int(round(5.0 / h)) + 1
        drift.append(float(np.abs(np.asarray(bal.residual[:k])).max() / E_ref[0]))
    print("relative drift", drift)
    assert drift[1] < 1e-6, drift
    assert drift[0] > 2**3.5 * drift[1] and drift[1] > 2**3.5 * drift[2], drift


# ---------------------------------------------------------------------------------------- dissipation
def test_damped_decay_equals_dissipated_work_from_scipy(cart, closed_form, ivp):
    """b = 1 N s/m, no input, 10 s at h = 0.01 s. The dissipated work equals ∫ b ẋ² dt from DOP853 on
    the augmented state: on the reference's own samples to the quadrature error (measured 4.8e-9 J of
    0.95 J; bound 1e-8 J), on the RK4 trajectory to RK4's error (measured 1.3e-7 J; bound 1e-6 J), and
    so does the energy lost; W_diss is non-decreasing; the RK4 balance residual is measured 1.3e-7 J
    (bound 1e-6 J)."""
    p = {**cart.defaults, "b": 1.0}
    ts = np.arange(N_C) * 0.01
    tr = _sim(cart, p, ts)
    bal = jaxlag.energy_balance(cart, p, tr)
    ref = ivp.smooth(_augmented(closed_form, p), ts, np.r_[Y0, 0.0, 0.0])
    W_ref = ref[:, 4]
    E = np.asarray(bal.energy)
    W = np.asarray(bal.dissipated_work)
    assert W_ref[-1] > 0.5 * E[0], (W_ref[-1], E[0])  # not vacuous: most of the energy is lost
    err_W = np.abs(W - W_ref).max()
    err_E = np.abs((E[0] - E) - W_ref).max()
    print(
        f"W_diss(T) = {W[-1]:.6f} J, max |W - W_ref| = {err_W:.2e} J, max |E0 - E - W_ref| = {err_E:.2e} J, "
        f"max |residual| = {np.abs(np.asarray(bal.residual)).max():.2e} J"
    )
    exact = jaxlag.energy_balance(cart, p, _traj(ts, ref))
    err_X = np.abs(np.asarray(exact.dissipated_work) - W_ref).max()
    print(f"on the reference samples: max |W - W_ref| = {err_X:.2e} J")
    assert err_X < 1e-8, err_X
    assert err_W < 1e-6, err_W
    assert err_E < 1e-6, err_E
    assert np.diff(W).min() >= 0.0, np.diff(W).min()
    assert np.all(np.asarray(bal.input_work) == 0.0)
    assert np.abs(np.asarray(bal.residual)).max() < 1e-6
    np.testing.assert_allclose(
        np.asarray(bal.dissipated_power), p["b"] * np.asarray(tr.qd[:, 0]) ** 2, rtol=1e-13, atol=1e-16
    )


# ---------------------------------------------------------------------------------------- input work
@pytest.fixture(scope="module")
def sampled_inputs():
    ts = np.arange(N_F) * 0.01
    F1 = np.asarray(jaxlag.multisine(ts, amplitude=2.0))
    F2 = np.asarray(jaxlag.multisine(ts, amplitude=0.6, freqs=(0.3, 0.9, 1.7)))
    return ts, np.stack([F1, F2], axis=1)


@pytest.mark.parametrize("kind", ["linear", "zoh"])
def test_input_work_of_sampled_forces_against_scipy(cart, closed_form, ivp, sampled_inputs, kind):
    """F1 on the cart and F2 at the rod's tip, sampled at 100 Hz, default b = 0.3 N s/m, 5 s; reference
    by DOP853 restarted at every sample with the same interpolation. On the reference's own samples the
    works agree to the quadrature error (measured max error W_in, W_diss: linear 2.0e-7, 1.5e-8; zoh 6.6e-8, 9.4e-9;
    bound 1e-6 J); on the RK4 trajectory, to RK4's error (measured up to 6.9e-7 J; bound 3e-6 J), and so
    does the balance residual. Not vacuous: W_in reaches 1.9 J, of which F2's share is 1.3 J."""
    p = cart.defaults
    ts, U = sampled_inputs
    sig = jaxlag.Signal(ts, U, kind=kind)
    ref = _sampled_reference(closed_form, ivp, p, ts, U, kind)
    no_F2 = _sampled_reference(closed_form, ivp, p, ts, U, kind, with_F2=False)
    F2_share = np.abs(ref[:, 5] - no_F2[:, 5]).max()
    assert np.abs(ref[:, 5]).max() > 0.3 and F2_share > 0.02, (np.abs(ref[:, 5]).max(), F2_share)
    exact = jaxlag.energy_balance(cart, p, _traj(ts, ref), inputs=sig)
    rk4 = jaxlag.energy_balance(cart, p, _sim(cart, p, ts, inputs=sig), inputs=sig)
    errs = {}
    for label, bal in (("exact samples", exact), ("rk4", rk4)):
        errs[label] = (
            np.abs(np.asarray(bal.input_work) - ref[:, 5]).max(),
            np.abs(np.asarray(bal.dissipated_work) - ref[:, 4]).max(),
            np.abs(np.asarray(bal.residual)).max(),
        )
    print(
        f"{kind}: max |W_in| {np.abs(ref[:, 5]).max():.3f} J, F2 share {F2_share:.3f} J; errors W_in, W_diss, "
        f"residual: " + "; ".join(f"{k} " + ", ".join(f"{v:.1e}" for v in e) for k, e in errs.items())
    )
    assert max(errs["exact samples"]) < 1e-6, errs
    assert max(errs["rk4"]) < 3e-6, errs


def test_input_work_of_a_smooth_callable_input(cart, closed_form, ivp):
    """A callable u(t) (its derivative by autodiff in the quadrature), against one DOP853 solve: on the
    reference's samples measured max error W_in, W_diss 1.0e-8, 2.7e-9 J (bound 1e-7 J); on the RK4 trajectory
    5.3e-7, 1.1e-7 J (bound 3e-6 J)."""
    p = cart.defaults
    ts = np.arange(N_F) * 0.01
    ref = ivp.smooth(_augmented(closed_form, p, smooth_F1, smooth_F2), ts, np.r_[Y0, 0.0, 0.0])
    assert np.abs(ref[:, 5]).max() > 0.3
    errs = {}
    for label, tr in (("exact samples", _traj(ts, ref)), ("rk4", _sim(cart, p, ts, inputs=smooth_u))):
        bal = jaxlag.energy_balance(cart, p, tr, inputs=smooth_u)
        errs[label] = (
            np.abs(np.asarray(bal.input_work) - ref[:, 5]).max(),
            np.abs(np.asarray(bal.dissipated_work) - ref[:, 4]).max(),
        )
    print("callable: errors W_in, W_diss:", errs)
    assert max(errs["exact samples"]) < 1e-7, errs
    assert max(errs["rk4"]) < 3e-6, errs


# ---------------------------------------------------------------------------------------- order
@pytest.mark.parametrize(
    "quadrature, kind, order",
    [("hermite", "smooth", 4.0), ("hermite", "linear", 4.0), ("hermite", "zoh", 4.0), ("trapezoid", "smooth", 2.0)],
)
def test_residual_shrinks_at_the_quadrature_order(cart, closed_form, ivp, quadrature, kind, order):
    """On samples of the exact motion (DOP853, rtol 1e-13; damped, F1 and F2 applied) the residual is the
    quadrature error alone. Inputs: a smooth callable, or multisines sampled on the sample times (linear:
    kinks at the samples; zoh: jumps), which keep the order only if every interval is integrated with
    its own one-sided input and slope. Max |residual| over the first 2 s at h = 0.08, 0.04, 0.02, 0.01 s,
    measured: hermite, smooth 1.9e-5 → 4.5e-9 J (local orders 4.03, 4.01, 4.00); linear 2.4e-4 →
    6.1e-8 J (3.96, 3.99, 3.99); zoh 1.0e-4 → 2.5e-8 J (3.95, 4.01, 4.01); trapezoid, smooth 2.6e-3 →
    4.1e-5 J (1.99, 1.99, 2.00). Required: every local order within ±0.3 of the nominal one."""
    p = cart.defaults
    y0 = np.r_[Y0, 0.0, 0.0]
    errs = []
    for h in (0.08, 0.04, 0.02, 0.01):
        ts = np.arange(N_O) * h
        k = int(round(2.0 / h)) + 1  # samples in the first 2 s
        if kind == "smooth":
            Y = ivp.smooth(_augmented(closed_form, p, smooth_F1, smooth_F2), ts, y0, rtol=1e-13, atol=1e-13)
            inputs = smooth_u
        else:
            U = np.zeros((N_O, 2))
            U[:, 0] = np.asarray(jaxlag.multisine(ts, amplitude=2.0))
            U[:, 1] = np.asarray(jaxlag.multisine(ts, amplitude=0.6, freqs=(0.3, 0.9, 1.7)))
            Y = np.zeros((N_O, 6))
            Y[:k] = _sampled_reference(closed_form, ivp, p, ts[:k], U[:k], kind, rtol=1e-13, atol=1e-13)
            Y[k:] = Y[k - 1]  # beyond 2 s: not read (keeps one shape, one compile)
            inputs = jaxlag.Signal(ts, U, kind=kind)
        bal = jaxlag.energy_balance(cart, p, _traj(ts, Y), inputs=inputs, quadrature=quadrature)
        errs.append(float(np.abs(np.asarray(bal.residual[:k])).max()))
    errs = np.array(errs)
    local = np.log2(errs[:-1] / errs[1:])
    print(quadrature, kind, errs, local)
    assert np.all(np.abs(local - order) < 0.3), (local, errs)


# ---------------------------------------------------------------------------------------- jit, vmap, grad
def test_jit_and_vmap_over_a_batch_match_single_calls(cart):
    """A vmapped (simulate, energy_balance) over three dashpots equals the calls one by one, to rounding."""
    ts = jnp.asarray(np.arange(N_C) * 0.01)
    bs = jnp.array([0.0, 0.3, 1.0])

    @jax.jit
    def run(b):
        p = {**cart.defaults, "b": b}
        tr = jaxlag.simulate(system=cart, params=p, q0=jnp.asarray(Y0[:2]), qd0=jnp.asarray(Y0[2:]), ts=ts)
        return jaxlag.energy_balance(cart, p, tr)

    batch = jax.vmap(run)(bs)
    assert batch.energy.shape == (3, N_C)
    for i, b in enumerate(np.asarray(bs)):
        p = {**cart.defaults, "b": float(b)}
        one = jaxlag.energy_balance(cart, p, _sim(cart, p, np.asarray(ts)))
        for name in ("energy", "dissipated_work", "residual"):
            np.testing.assert_allclose(
                np.asarray(getattr(batch, name)[i]), np.asarray(getattr(one, name)), rtol=1e-12, atol=1e-14
            )
    assert float(batch.dissipated_work[2, -1]) > float(batch.dissipated_work[1, -1]) > 0.0


def test_grad_of_dissipated_work(cart):
    """Reverse mode through energy_balance, on a fixed trajectory, against a central difference in b
    (b enters W_diss through the power b ẋ² and, in the Hermite correction, through q̈)."""
    p = cart.defaults
    tr = _sim(cart, p, np.arange(N_C) * 0.01)
    W = lambda b: jaxlag.energy_balance(cart, {**p, "b": b}, tr).dissipated_work[-1]
    b, d = p["b"], 1e-5
    g = float(jax.grad(W)(jnp.float64(b)))
    fd = (float(W(b + d)) - float(W(b - d))) / (2 * d)
    print("dW/db", g, fd)
    assert g > 0.0
    np.testing.assert_allclose(g, fd, rtol=1e-8)


# ---------------------------------------------------------------------------------------- errors
def test_clear_errors_on_bad_arguments(cart, pend):
    p = cart.defaults
    ts = np.arange(N_C) * 0.01
    tr = _sim(cart, p, ts)
    with pytest.raises(TypeError, match="LagrangianSystem"):
        jaxlag.energy_balance("cart", p, tr)
    with pytest.raises(TypeError, match="Trajectory"):
        jaxlag.energy_balance(cart, p, np.zeros((N_C, 4)))
    with pytest.raises(ValueError, match="another system"):
        jaxlag.energy_balance(pend, pend.defaults, tr)
    with pytest.raises(ValueError, match=r"\(1001, 2\); got \(1000, 2\)"):
        jaxlag.energy_balance(cart, p, tr._replace(qd=tr.qd[:-1]))
    with pytest.raises(ValueError, match="batch"):
        jaxlag.energy_balance(cart, p, tr._replace(t=jnp.stack([tr.t, tr.t])))
    with pytest.raises(ValueError, match="NaN or inf"):
        jaxlag.energy_balance(cart, p, tr._replace(q=tr.q.at[7, 1].set(jnp.nan)))
    with pytest.raises(ValueError, match="strictly increasing"):
        jaxlag.energy_balance(cart, p, tr._replace(t=tr.t.at[5].set(tr.t[4])))
    with pytest.raises(KeyError, match="m2"):
        jaxlag.energy_balance(cart, {k: v for k, v in p.items() if k != "m2"}, tr)
    with pytest.raises(ValueError, match="channels"):
        jaxlag.energy_balance(cart, p, tr, inputs=jaxlag.Signal(ts, np.zeros((N_C, 3))))
    with pytest.raises(ValueError, match=r"\(1001, 2\)"):
        jaxlag.energy_balance(cart, p, tr, inputs=np.zeros((N_C - 1, 2)))
    with pytest.raises(ValueError, match="quadrature"):
        jaxlag.energy_balance(cart, p, tr, quadrature="simpson")


def test_docstring_example_runs():
    result = doctest.testmod(jaxlag.energy, optionflags=doctest.ELLIPSIS, verbose=False)
    assert result.attempted >= 3 and result.failed == 0, result
