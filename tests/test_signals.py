"""Sampled input signals: interpolation against numpy, derivatives, validation, and what a
zero-order hold means inside ``simulate`` (checked against scipy integrating each held interval)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from jaxlag import Signal
from jaxlag.signals import as_input_fn

# the same grid and torque as test_simulate's pendulum tests (shared compiles)
PEND_TS = np.linspace(0.0, 2.0, 21)
PEND_TAU = 0.5 * np.sin(3.0 * PEND_TS)
PEND_Y0 = np.array([0.6, -0.2])


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(11)
    ts = np.cumsum(rng.uniform(0.05, 0.4, 30))  # non-uniform, strictly increasing
    vals = rng.normal(size=(30, 3))
    inside = rng.uniform(ts[0], ts[-1], 200)
    tq = np.concatenate(
        [inside, ts, 0.5 * (ts[1:] + ts[:-1]), [ts[0] - 1.0, ts[0] - 1e-9, ts[-1] + 1e-9, ts[-1] + 2.0]]
    )
    return ts, vals, tq


@pytest.fixture(scope="module")
def evaluate_many():
    """``(signal, times) -> values``, vmapped over times, jitted once (the Signal is a pytree argument)."""
    return jax.jit(jax.vmap(lambda s, t: s(t), in_axes=(None, 0)))


def _manual_hold(ts, vals, t):
    """Value at ts[i] holds on [ts[i], ts[i+1]); before ts[0] the first value, after ts[-1] the last."""
    out = np.empty((len(t), vals.shape[1]))
    for j, tj in enumerate(t):
        i = 0
        for k in range(len(ts)):
            if ts[k] <= tj:
                i = k
        out[j] = vals[i]
    return out


def test_linear_matches_np_interp(data, evaluate_many):
    ts, vals, tq = data
    got = np.asarray(evaluate_many(Signal(ts, vals), jnp.asarray(tq)))
    ref = np.stack([np.interp(tq, ts, vals[:, c]) for c in range(vals.shape[1])], axis=1)
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14 * np.abs(vals).max())


def test_linear_hits_samples_exactly(data, evaluate_many):
    ts, vals, _ = data
    got = np.asarray(evaluate_many(Signal(ts, vals), jnp.asarray(ts)))
    np.testing.assert_allclose(got, vals, rtol=0, atol=4e-16 * np.abs(vals).max())


def test_zoh_matches_manual_hold(data, evaluate_many):
    ts, vals, tq = data
    got = np.asarray(evaluate_many(Signal(ts, vals, kind="zoh"), jnp.asarray(tq)))
    np.testing.assert_array_equal(got, _manual_hold(ts, vals, tq))


def test_zoh_is_located_by_the_step_midpoint(data):
    """At a sample time ts[i], a step that ends there (midpoint before ts[i]) sees the held vals[i-1]."""
    ts, vals, _ = data
    s = Signal(ts, vals, kind="zoh")
    i = 7
    left = np.asarray(s.evaluate(ts[i], 0.5 * (ts[i - 1] + ts[i])))
    right = np.asarray(s.evaluate(ts[i], 0.5 * (ts[i] + ts[i + 1])))
    np.testing.assert_array_equal(left, vals[i - 1])
    np.testing.assert_array_equal(right, vals[i])
    np.testing.assert_array_equal(np.asarray(s(ts[i])), vals[i])


def test_linear_ignores_t_ref(data):
    ts, vals, _ = data
    s = Signal(ts, vals)
    t = 0.3 * ts[4] + 0.7 * ts[5]
    np.testing.assert_array_equal(np.asarray(s.evaluate(t, ts[0])), np.asarray(s(t)))


def test_one_dimensional_values_become_one_channel():
    s = Signal(np.array([0.0, 1.0, 2.0]), np.array([0.0, 2.0, 0.0]))
    assert s.values.shape == (3, 1) and s.n_inputs == 1
    np.testing.assert_allclose(np.asarray(s(0.25)), [0.5], rtol=1e-15)


def test_gradient_wrt_values(data):
    """d/dvalues of Σ_k c_k·s(t_k): equals the interpolation weights (built with np.interp on unit
    vectors) and matches central finite differences."""
    ts, vals, tq = data
    t = jnp.asarray(tq[:40])
    rng = np.random.default_rng(3)
    c = rng.normal(size=(40, 3))

    def F(v, kind):
        return jnp.sum(jnp.asarray(c) * jax.vmap(Signal(jnp.asarray(ts), v, kind=kind).evaluate)(t))

    for kind in ("linear", "zoh"):
        g = np.asarray(jax.jit(jax.grad(F), static_argnums=1)(jnp.asarray(vals), kind))
        eye = np.eye(len(ts))
        if kind == "linear":
            W = np.stack([np.interp(tq[:40], ts, eye[i]) for i in range(len(ts))], axis=1)  # (40, N)
        else:
            W = np.stack([_manual_hold(ts, eye[i][:, None], tq[:40])[:, 0] for i in range(len(ts))], axis=1)
        np.testing.assert_allclose(g, W.T @ c, rtol=1e-13, atol=1e-13)
        # central finite differences on a few entries
        Fj = jax.jit(F, static_argnums=1)
        for i, ch in ((0, 0), (5, 2), (17, 1), (29, 0)):
            h = 1e-6 * max(1.0, abs(vals[i, ch]))
            e = np.zeros_like(vals)
            e[i, ch] = h
            fd = (float(Fj(jnp.asarray(vals + e), kind)) - float(Fj(jnp.asarray(vals - e), kind))) / (2 * h)
            assert abs(fd - g[i, ch]) <= 1e-6 * max(abs(g[i, ch]), 1e-8), (kind, i, ch, fd, g[i, ch])


def test_signal_is_a_pytree_and_vmaps(data):
    ts, vals, _ = data
    s = Signal(ts, vals, kind="zoh")
    leaves, treedef = jax.tree_util.tree_flatten(s)
    assert len(leaves) == 2
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert back.kind == "zoh" and back.n_inputs == 3
    batch = np.stack([vals, 2.0 * vals, -vals])
    t = 0.5 * (ts[2] + ts[3])
    out = jax.vmap(lambda v: Signal(jnp.asarray(ts), v)(t))(jnp.asarray(batch))
    ref = np.stack([[np.interp(t, ts, b[:, ch]) for ch in range(3)] for b in batch])
    np.testing.assert_allclose(np.asarray(out), ref, rtol=1e-14)


# ---------------------------------------------------------------------------------------- validation
def test_nan_in_values_names_row_and_channel():
    vals = np.zeros((5, 2))
    vals[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf at row 2, channel 1"):
        Signal(np.arange(5.0), vals)


def test_inf_in_times_names_index():
    ts = np.arange(5.0)
    ts[3] = np.inf
    with pytest.raises(ValueError, match=r"times contain NaN or inf at index 3"):
        Signal(ts, np.zeros(5))


def test_non_increasing_times_name_index():
    with pytest.raises(ValueError, match=r"strictly increasing; ts\[4\]"):
        Signal(np.array([0.0, 1.0, 2.0, 3.0, 3.0, 4.0]), np.zeros(6))
    with pytest.raises(ValueError, match=r"strictly increasing; ts\[1\]"):
        Signal(np.array([1.0, 0.0]), np.zeros(2))


def test_mismatched_lengths():
    with pytest.raises(ValueError, match=r"\(len\(ts\), n_inputs\) = \(4, n_inputs\); got \(5, 1\)"):
        Signal(np.arange(4.0), np.zeros(5))
    with pytest.raises(ValueError, match=r"times must be 1-D"):
        Signal(np.zeros((2, 2)), np.zeros((2, 1)))


def test_unknown_kind():
    with pytest.raises(ValueError, match=r"kind must be one of"):
        Signal(np.arange(3.0), np.zeros(3), kind="cubic")


def test_as_input_fn():
    zero = as_input_fn(None, 2)
    np.testing.assert_array_equal(np.asarray(zero(0.3, 0.1)), [0.0, 0.0])
    f = as_input_fn(lambda t: 2.0 * t, 1)
    np.testing.assert_allclose(np.asarray(f(0.5)), [1.0])
    with pytest.raises(TypeError, match="inputs must be"):
        as_input_fn(3.0, 1)


def test_multisine_against_formula():
    ts = np.linspace(0.0, 10.0, 1001)
    freqs = (0.2, 0.45, 0.7, 1.1, 1.6, 2.3)
    K = len(freqs)
    phases = [-np.pi * k * (k - 1) / K for k in range(1, K + 1)]
    ref = 2.0 / np.sqrt(K) * sum(np.sin(2 * np.pi * f * ts + ph) for f, ph in zip(freqs, phases, strict=True))
    got = np.asarray(jaxlag.multisine(ts, amplitude=2.0))
    assert got.shape == (1001,)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
    own = np.asarray(jaxlag.multisine(ts, amplitude=1.0, freqs=(1.0,), phases=(0.5,)))
    np.testing.assert_allclose(own, np.sin(2 * np.pi * ts + 0.5), rtol=0, atol=1e-13)


# ---------------------------------------------------------------------------------------- inside simulate
def _pend_ode(p, torque):
    """m l² θ̈ = −m g l sin θ − b θ̇ + τ(t, i), i the index of the current sample interval."""
    m, l, b, g = (float(p[k]) for k in ("m", "l", "b", "g"))

    def f(t, y, i):
        th, w = y
        return np.array([w, (-m * g * l * np.sin(th) - b * w + torque(t, i)) / (m * l * l)])

    return f


def _numpy_rk4(f, ts, y0, substeps):
    """Classical RK4, ``substeps`` equal steps per sample interval, interval index passed to f."""
    ys = [np.asarray(y0, dtype=float)]
    for i in range(len(ts) - 1):
        y = ys[-1]
        h = (ts[i + 1] - ts[i]) / substeps
        for j in range(substeps):
            t = ts[i] + j * h
            k1 = f(t, y, i)
            k2 = f(t + h / 2, y + h / 2 * k1, i)
            k3 = f(t + h / 2, y + h / 2 * k2, i)
            k4 = f(t + h, y + h * k3, i)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ys.append(y)
    return np.array(ys)


def _pend_sim(pend, inputs, **kw):
    traj = jaxlag.simulate(
        system=pend,
        params=pend.defaults,
        q0=jnp.asarray(PEND_Y0[:1]),
        qd0=jnp.asarray(PEND_Y0[1:]),
        ts=jnp.asarray(PEND_TS),
        inputs=inputs,
        **kw,
    )
    assert int(traj.status) == 0
    return np.concatenate([np.asarray(traj.q), np.asarray(traj.qd)], axis=1)


def test_zoh_input_holds_over_each_interval(pend, ivp):
    """Damped pendulum, torque held at vals[i] on [ts[i], ts[i+1]), including the last RK4 stage at
    the interval's right end. References: DOP853 on each interval with the constant held torque
    (RK4 with 8 substeps: measured max error 1.8e-7, fourth order: 2.9e-6 at 4 substeps), and RK4 in
    numpy with the held torque (must agree to roundoff)."""
    rng = np.random.default_rng(5)
    vals = rng.uniform(-3.0, 3.0, len(PEND_TS))
    hold = _pend_ode(pend.defaults, lambda t, i: vals[i])
    held = ivp.piecewise(hold, PEND_TS, PEND_Y0)
    ramped = ivp.piecewise(_pend_ode(pend.defaults, lambda t, i: np.interp(t, PEND_TS, vals)), PEND_TS, PEND_Y0)
    assert np.abs(held - ramped).max() > 1e-2  # the two interpretations are far apart

    got = _pend_sim(pend, Signal(jnp.asarray(PEND_TS), jnp.asarray(vals)[:, None], kind="zoh"), substeps=8)
    assert np.abs(got - held).max() <= 1e-6, np.abs(got - held).max()
    np.testing.assert_allclose(got, _numpy_rk4(hold, PEND_TS, PEND_Y0, 8), rtol=0, atol=1e-12)


def test_array_inputs_are_linear_signals(pend):
    """An array of samples (1-D for a one-input system) is the same as Signal(ts, values[:, None])."""
    a = _pend_sim(pend, jnp.asarray(PEND_TAU), solver="midpoint")
    b = _pend_sim(pend, Signal(jnp.asarray(PEND_TS), jnp.asarray(PEND_TAU)[:, None]), solver="midpoint")
    np.testing.assert_array_equal(a, b)
    c = _pend_sim(pend, None, solver="midpoint")
    assert np.abs(a - c).max() > 1e-3


def test_callable_input_matches_scipy(pend, ivp):
    """A smooth callable torque u(t) = 0.5 sin 3t. RK4 with 8 substeps vs DOP853: measured 1.6e-7;
    vs RK4 in numpy: roundoff."""
    torque = _pend_ode(pend.defaults, lambda t, i: 0.5 * np.sin(3.0 * t))
    got = _pend_sim(pend, lambda t: 0.5 * jnp.sin(3.0 * t), substeps=8)
    ref = ivp.smooth(lambda t, y: torque(t, y, 0), PEND_TS, PEND_Y0)
    assert np.abs(got - ref).max() <= 1e-6, np.abs(got - ref).max()
    np.testing.assert_allclose(got, _numpy_rk4(torque, PEND_TS, PEND_Y0, 8), rtol=0, atol=1e-12)
