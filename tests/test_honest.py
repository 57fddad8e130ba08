"""Issue 16, "no silent failures" and multiple shooting that does what it says (identification side):

* the identifiability verdict takes the 95 % intervals into account (practically non-identifiable);
* a bounded parameter that runs into its bound gives a result that says so, never a LinAlgError;
* multiple shooting records what produced the estimate; without the polish ``predicted`` is the segments'
  own simulation (never the data) and every segment's initial state is returned;
* equal experiments are traced once (vmapped), not once each;
* the initial-state guess adapts to the noise, and an implausible estimated initial state is reported
  with the advice to give q0/qd0 or use multiple shooting.

References are independent of the code under test: jaxlag.simulate from the returned states, numpy
arithmetic on the intervals, the true initial state of synthetic data.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification.problem import initial_state_guess, noise_level, prepare
from identification.residuals import make_residual
from identification.result import _implausible_initial_states, _verdicts

jax.config.update("jax_enable_x64", True)


# ---------------------------------------------------------------------- practical identifiability
def test_verdict_rules_on_intervals():
    """The documented rule, on hand-made intervals: a factor above 10, or containing 0, is practically
    non-identifiable; an infinite standard error is structural; a parameter at a bound is at bound."""
    spec = idf.parameters.ParameterSpec(
        free=("a", "b", "c", "d", "e"), fixed=(), transforms=(idf.Log(),) * 5
    )  # transforms unused by the rule
    ci = {
        "a": (np.array(2.6e-9), np.array(1.7e8)),  # the interval
        "b": (np.array(0.9), np.array(1.1)),
        "c": (np.array(-0.1), np.array(0.2)),  # contains 0
        "d": (np.array(1.0), np.array(9.9)),  # just under a factor 10
        "e": (np.array(1.0), np.array(2.0)),
    }
    se = np.array([1.0, 0.01, 0.1, 0.5, np.inf])
    bound = np.array([0, 0, 0, 0, 0])
    v, r = _verdicts(spec, se, bound, ci, 10.0)
    assert v == {
        "a": "practically non-identifiable",
        "b": "identifiable",
        "c": "practically non-identifiable",
        "d": "identifiable",
        "e": "structurally non-identifiable",
    }
    np.testing.assert_allclose(r["a"], 1.7e8 / 2.6e-9)
    assert np.isposinf(r["c"])
    v, _ = _verdicts(spec, se, np.array([0, -1, 0, 0, 0]), ci, 10.0)
    assert v["b"] == "at bound"


@pytest.fixture(scope="module")
def noisy_cart(cart):
    """The issue's case: cart_pendulum data at σ = 0.1, 50 Hz, 5 s."""
    return idf.synthetic_experiment(cart, cart.defaults, duration=5.0, rate=50.0, noise=0.1, seed=3)


@pytest.fixture(scope="module")
def short_noisy_cart(cart):
    """3 s at σ = 0.1: the damping b is barely excited."""
    return idf.synthetic_experiment(cart, cart.defaults, duration=3.0, rate=50.0, noise=0.1, seed=3)


LG = {"l": 0.8, "g": 9.81}
FREE4 = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3}


def test_wide_intervals_are_not_called_identifiable(cart, short_noisy_cart):
    """3 s at σ = 0.1: the singular values pass the structural test, but b's interval spans orders of
    magnitude ([~0, 767]); b is named practically non-identifiable, and ``identifiable`` is False (it said
    True beside such intervals)."""
    res = idf.fit(cart, short_noisy_cart, guess=FREE4, fixed=LG)
    assert res.structurally_identifiable
    ratios = {k: res.ci95[k][1] / res.ci95[k][0] for k in res.free}
    wide = sorted(k for k, q in ratios.items() if not (0 < q <= 10.0))
    assert wide, ratios  # the case exists
    assert sorted(k for k, v in res.identifiability.items() if v != "identifiable") == wide
    assert not res.identifiable
    for k in wide:
        assert k in res.message
    assert "Practically non-identifiable" in res.message
    assert wide == ["b"]
    # the same data, a well-posed subset: every interval within a factor 10 -> identifiable
    ok = idf.fit(cart, short_noisy_cart, guess={"m1": 1.0, "k": 20.0}, fixed={"m2": 0.5, "b": 0.3, **LG})
    assert ok.identifiable and set(ok.identifiability.values()) == {"identifiable"}
    assert all(ok.ci95[k][1] / ok.ci95[k][0] < 10.0 for k in ok.free)


def test_batch_verdicts_per_element(cart, short_noisy_cart):
    """fit_batch: per element, vectorised, equal to fit's verdicts."""
    data = [
        short_noisy_cart,
        idf.synthetic_experiment(cart, cart.defaults, duration=3.0, rate=50.0, noise=1e-3, seed=1),
    ]
    res = idf.fit_batch(cart, data, guess=FREE4, fixed=LG)
    assert res.identifiability["b"].tolist() == ["practically non-identifiable", "identifiable"]
    assert res.identifiable.tolist() == [False, True]
    for i, e in enumerate(data):
        one = idf.fit(cart, e, guess=FREE4, fixed=LG)
        assert {k: str(v[i]) for k, v in res.identifiability.items()} == one.identifiability
        assert bool(res.identifiable[i]) == one.identifiable
    assert res.identifiability["m1"].shape == (2,)


# ---------------------------------------------------------------------- a parameter at its bound
@pytest.fixture(scope="module")
def msd():
    """A user's mass-spring-damper (not from the model library)."""
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        dissipation=lambda q, qd, p: 0.5 * p["c"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u,
        coordinates=("x",),
        inputs=("F",),
        parameters={"m": 1.0, "k": 4.0, "c": 0.005},
        name="msd",
    )


def _msd_data(msd):
    t = np.arange(501) * 0.02
    u = (np.sin(1.3 * t) + 0.5 * np.sin(3.1 * t))[:, None]
    return idf.synthetic_experiment(
        msd, msd.defaults, duration=10.0, rate=50.0, noise=1e-2, seed=0, q0=(0.5,), qd0=(0.0,), inputs=u
    )


def test_analysis_of_a_parameter_past_its_bound(msd):
    """The cause, at its level: z = -800 makes the logistic's dp/dz exactly 0, so |p|/(dp/dz) = inf and
    0·inf = NaN entered the SVD (LinAlgError: SVD did not converge). Now the parameter is at its bound
    (NaN standard error, no covariance), and the others' analysis is that of the Jacobian without its
    column (the reference: numpy's own inverse of the reduced normal matrix)."""
    from identification.uncertainty import analyse

    spec = idf.parameters.ParameterSpec(
        free=("m", "k", "c"), fixed=(), transforms=(idf.Log(), idf.Log(), idf.Bounded(0.02, 1.0))
    )
    rng = np.random.default_rng(0)
    J = rng.normal(size=(40, 5))
    J[:, 2] = 0.0  # dr/dz of c: dp/dz underflowed
    z = np.array([0.1, np.log(4.0), -800.0, 0.3, -0.2])
    with np.errstate(invalid="raise", over="ignore"):
        an = analyse(spec, z, None, J, 0.5, 40, True, 1e-7, xp=np)
    assert an.at_bound.tolist() == [0, 0, -1]
    assert np.isnan(an.se_z[2]) and np.all(np.isfinite(an.se_z[:2]))
    # reference: the parameter block of inv(JᵀJ) with c's column dropped (m, k, then the nuisance)
    Jr = J[:, [0, 1, 3, 4]]
    ref = np.linalg.inv(Jr.T @ Jr)[:2, :2]
    np.testing.assert_allclose(an.cov_z[:2, :2], ref, rtol=1e-10)
    assert bool(an.identifiable)


def test_parameter_at_its_bound_is_reported_not_a_crash(msd):
    """True damping 0.005 below the lower bound 0.02, start at c = 0.02005: c runs into the bound. The
    result says so (it reported stderr 1e-3 and the interval [0.02, 1], or crashed with LinAlgError)."""
    e = _msd_data(msd)
    with np.errstate(invalid="raise"):  # no invalid-value warning (0·inf) on the way either
        res = idf.fit(msd, e, guess={"m": 1.1, "k": 4.2, "c": 0.02005}, bounds={"c": (0.02, 1.0)})
    assert res.at_bound == ["c"] and res.identifiability["c"] == "at bound"
    assert res.ci95["c"][0] == 0.02 and np.isnan(res.ci95["c"][1])  # one-sided: the bound, the other end open
    assert np.isnan(res.stderr["c"])
    assert "c at its lower bound 0.02" in res.message and not res.identifiable
    assert abs(res.params["c"] - 0.02) < 1e-6
    # the other parameters keep finite intervals (their covariance with c held at the bound)
    for k in ("m", "k"):
        lo, hi = res.ci95[k]
        assert np.isfinite(res.stderr[k]) and lo < res.params[k] < hi
        assert res.identifiability[k] == "identifiable"


def test_at_bound_analysis_equals_the_fit_with_the_parameter_fixed(msd):
    """At the bound, the others' standard errors are those of the fit with c fixed at its value (the
    reference: the analysis of the problem without c)."""
    e = _msd_data(msd)
    res = idf.fit(msd, e, guess={"m": 1.1, "k": 4.2, "c": 0.02005}, bounds={"c": (0.02, 1.0)})
    ref = idf.fit(msd, e, guess={"m": res.params["m"], "k": res.params["k"]}, fixed={"c": res.params["c"]})
    for k in ("m", "k"):  # to the degrees of freedom (c counts as an unknown in res: sqrt(497/496) = 1.001)
        np.testing.assert_allclose(res.stderr[k], ref.stderr[k], rtol=3e-3)


# ---------------------------------------------------------------------- multiple shooting
@pytest.fixture(scope="module")
def record(cart):
    return idf.synthetic_experiment(cart, cart.defaults, duration=8.0, rate=50.0, noise=1e-3, seed=5)


def test_settings_say_what_was_returned(cart, record):
    kw = dict(guess={"m1": 1.2, "k": 24.0}, fixed={"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81})
    pol = idf.fit(cart, record, shooting=idf.MultipleShooting(segments=4), **kw)
    raw = idf.fit(cart, record, shooting=idf.MultipleShooting(segments=4, polish=False), **kw)
    single = idf.fit(cart, record, **kw)
    assert pol.settings["shooting"] == "multiple" and pol.settings["polish"] is True
    assert pol.settings["estimate_from"] == "single-shooting polish"
    assert raw.settings["estimate_from"] == "multiple shooting" and raw.settings["polish"] is False
    assert single.settings["estimate_from"] == "single shooting"
    assert pol.settings["continuity_weight"] == 10.0
    assert "polish" in idf.fit.__doc__ and "continuity_weight" in idf.fit.__doc__
    assert "segments" not in pol.initial_states[0]  # the polished estimate has one simulation


def test_unpolished_prediction_is_each_segments_own_simulation(cart):
    """4 windows on 401 samples, polish=False: the prediction at the boundaries 100, 200, 300 is not the
    data (it was, bit for bit, at 100, 201, 302), and every window's simulation from the returned starts
    (jaxlag.simulate, independent of the fit's residual bookkeeping) reproduces ``predicted`` and the
    continuity defects."""
    e = idf.synthetic_experiment(cart, cart.defaults, duration=8.0, rate=50.0, noise=1e-2, seed=2)
    assert e.n_samples == 401
    res = idf.fit(
        cart,
        e,
        guess={"m1": 1.2, "k": 24.0},
        fixed={"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81},
        shooting=idf.MultipleShooting(segments=4, polish=False),
    )
    x0 = res.initial_states[0]
    segs, starts = x0["segments"], x0["segment_start_index"]
    assert segs.shape == (4, 4) and starts.tolist() == [0, 100, 200, 300]
    np.testing.assert_array_equal(segs[0], np.concatenate([x0["q0"], x0["qd0"]]))
    y = {k: np.asarray(v) for k, v in e.observations.items()}
    for k in ("x", "theta"):
        for i in (100, 200, 300, 201, 302):
            assert res.predicted[0][k][i] != y[k][i], (k, i)
    t = np.asarray(e.t)
    u = np.stack([np.asarray(e.inputs[n]) for n in cart.inputs], axis=1)
    for s in range(4):
        a, b = starts[s], min(starts[s] + 100, e.n_samples - 1)
        sig = jaxlag.Signal(t[a : b + 1], u[a : b + 1])
        tr = jaxlag.simulate(cart, res.all_params, segs[s][:2], segs[s][2:], t[a : b + 1], sig)
        sim = np.stack([np.asarray(tr.q[:, 0]), np.asarray(tr.q[:, 1])], axis=1)
        end = b + 1 if s == 3 else b  # the boundary sample belongs to the next window
        np.testing.assert_allclose(res.predicted[0]["x"][a:end], sim[: end - a, 0], atol=1e-9)
        np.testing.assert_allclose(res.predicted[0]["theta"][a:end], sim[: end - a, 1], atol=1e-9)
        if s < 3:
            x_end = np.concatenate([np.asarray(tr.q[-1]), np.asarray(tr.qd[-1])])
            np.testing.assert_allclose(x0["continuity_defect"][s], x_end - segs[s + 1], atol=1e-9)
    # fit quality from that prediction
    rms = np.sqrt(np.mean((y["theta"] - res.predicted[0]["theta"]) ** 2))
    np.testing.assert_allclose(res.fit_quality["theta"]["rms"], rms, rtol=1e-12)


def _count_loops(closed) -> int:
    """Time loops (scan / while) in a jaxpr, nested ones included (from its printed form)."""
    text = str(closed)
    return len(re.findall(r"\bscan\[", text)) + len(re.findall(r"\bwhile\[", text))


def test_equal_experiments_are_traced_once(cart, record):
    """Windows given as a list of equal experiments: one simulation in the residual's program (vmapped),
    not one per experiment, and the same residual as each experiment's own (plain concatenation)."""
    t = np.asarray(record.t)
    windows = []
    for s in range(5):
        sl = slice(50 * s, 50 * s + 51)
        windows.append(
            idf.Experiment(
                t=t[sl] - t[sl][0] + 0.0,
                observations={k: np.asarray(v)[sl] for k, v in record.observations.items()},
                inputs={k: np.asarray(v)[sl] for k, v in record.inputs.items()},
            )
        )
    kw = dict(guess={"m1": 1.2, "k": 24.0}, fixed={"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81})
    prob, _, fixed_v, data, z0 = prepare(cart, windows, **kw)
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    fun = make_residual(prob, data, fixed_j)
    n_many = _count_loops(jax.make_jaxpr(fun)(z0))
    p1, _, _, d1, z1 = prepare(cart, windows[:1], **kw)
    n_one = _count_loops(jax.make_jaxpr(make_residual(p1, d1, fixed_j))(z1))
    assert n_many == n_one >= 1, (n_many, n_one)
    r = np.asarray(fun(z0))
    parts = []
    for i in range(5):
        pi, _, _, di, zi = prepare(cart, windows[i : i + 1], **kw)
        parts.append(np.asarray(make_residual(pi, di, fixed_j)(zi)))
    np.testing.assert_allclose(r, np.concatenate(parts), rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------- initial-state guesses
def test_initial_velocity_guess_on_noisy_data(cart, noisy_cart):
    """σ = 0.1: the guess of qd0 is within the noise-limited accuracy of the truth (0, 0); a 7-sample window
    put it at (-3.4, -7.1)-like values."""
    a = noisy_cart.arrays(cart)
    g = initial_state_guess(a, cart.n)
    true = np.concatenate([cart.metadata["q0"], cart.metadata["qd0"]])
    assert np.all(np.abs(g[2:] - true[2:]) < 1.5), g
    np.testing.assert_allclose(noise_level(a["y"]), [0.1, 0.1], rtol=0.25)
    clean = idf.synthetic_experiment(cart, cart.defaults, duration=5.0, rate=50.0, seed=3).arrays(cart)
    # clean data: the window stays short (the 7-sample quadratic's own bias at the record's start, ~0.03)
    g7 = idf.problem._local_fits(clean["t"], clean["y"], np.array([0]), 7, clean["t"].shape[0])[0][0]
    np.testing.assert_array_equal(initial_state_guess(clean, cart.n), np.concatenate([g7[:, -1], g7[:, -2]]))
    np.testing.assert_allclose(initial_state_guess(clean, cart.n), true, atol=0.05)


def test_noisy_fit_with_defaults_converges(cart, noisy_cart):
    """The issue's case, fitted with defaults, converges (it stopped at max_iter)."""
    res = idf.fit(cart, noisy_cart)
    assert res.converged, res.message
    true = np.concatenate([cart.metadata["q0"], cart.metadata["qd0"]])
    np.testing.assert_allclose(res.initial_states[0]["qd0"], true[2:], atol=0.3)


def test_implausible_initial_state_advice(cart, noisy_cart):
    prob, *_ = prepare(
        cart, [noisy_cart], guess={"m1": 1.0}, fixed={k: v for k, v in cart.defaults.items() if k != "m1"}
    )
    ok = _implausible_initial_states(prob, [noisy_cart], [np.array([0.05, 0.2, 0.0, 0.0])])
    assert ok == []
    bad = _implausible_initial_states(prob, [noisy_cart], [np.array([0.05, 0.2, -3.4, -25.0])])
    assert len(bad) == 1 and "theta_dot = -25" in bad[0]
    assert "q0=" in bad[0] and "qd0=" in bad[0] and "shooting='multiple'" in bad[0]
