"""Solver objects (``jaxlag.RK4``, ``jaxlag.Dopri5``, ``jaxlag.ImplicitMidpoint``), ``jaxlag.as_solver``
and the status enum ``jaxlag.RESULTS``.

Every option is shown to reach the integrator (no option is silently ignored): changing it changes the
trajectory in the way the method predicts, measured against scipy's DOP853 on the damped pendulum
(1 DOF, so each distinct solver object costs one small compile). Options that do not apply to the
chosen solver raise, naming the option. Compilations are counted (jit cache entries), not timed.
"""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from jaxlag.simulate import Trajectory, _simulate_jit, simulate_core

TS = np.linspace(0.0, 2.0, 21)  # h = 0.1 s
Y0 = np.array([0.6, -0.2])


def _sim(pend, solver=None, ts=TS, params=None, **kw):
    if solver is not None:
        kw["solver"] = solver
    return jaxlag.simulate(
        system=pend,
        params=pend.defaults if params is None else params,
        q0=jnp.asarray(Y0[:1]),
        qd0=jnp.asarray(Y0[1:]),
        ts=ts,
        **kw,
    )


def _state(traj):
    return np.concatenate([np.asarray(traj.q), np.asarray(traj.qd)], axis=1)


@pytest.fixture(scope="module")
def ref(pend, ivp):
    """m l² θ̈ = −m g l sin θ − b θ̇ (no input), DOP853 at rtol = atol = 1e-13."""
    m, l, b, g = (pend.defaults[k] for k in ("m", "l", "b", "g"))

    def f(t, y):
        return [y[1], (-m * g * l * np.sin(y[0]) - b * y[1]) / (m * l * l)]

    return ivp.smooth(f, TS, Y0, rtol=1e-13, atol=1e-13)


def _err(traj, ref):
    return np.abs(_state(traj) - ref).max()


# ---------------------------------------------------------------------------------------- objects
def test_defaults_names_and_fixed_step():
    assert jaxlag.RK4() == jaxlag.RK4(substeps=1) and jaxlag.RK4().name == "rk4" and jaxlag.RK4().fixed_step
    d = jaxlag.Dopri5()
    assert (d.rtol, d.atol, d.max_steps, d.loop) == (1e-8, 1e-10, 64, "while")
    assert d.name == "dopri5" and not d.fixed_step
    m = jaxlag.ImplicitMidpoint()
    assert (m.substeps, m.iterations, m.name, m.fixed_step) == (1, 6, "midpoint", True)
    assert d.options == {"rtol": 1e-8, "atol": 1e-10, "max_steps": 64, "loop": "while"}
    assert isinstance(m, jaxlag.Solver)


def test_objects_are_frozen_hashable_and_compared_by_value():
    a, b = jaxlag.Dopri5(rtol=1e-6), jaxlag.Dopri5(rtol=1e-6)
    assert a == b and hash(a) == hash(b) and len({a, b, jaxlag.Dopri5()}) == 2
    assert jaxlag.RK4(substeps=2.0) == jaxlag.RK4(substeps=2) and type(jaxlag.RK4(substeps=2.0).substeps) is int
    assert jaxlag.RK4(substeps=np.int64(3)) == jaxlag.RK4(substeps=3)
    assert jaxlag.RK4(substeps=1) != jaxlag.ImplicitMidpoint(substeps=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.rtol = 1e-3


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: jaxlag.RK4(substeps=0), r"RK4: substeps must be a positive integer, got 0"),
        (lambda: jaxlag.RK4(substeps=2.5), r"RK4: substeps must be a positive integer, got 2.5"),
        (lambda: jaxlag.RK4(substeps=-1), r"substeps must be a positive integer"),
        (lambda: jaxlag.Dopri5(rtol=0.0), r"Dopri5: rtol must be a positive finite number"),
        (lambda: jaxlag.Dopri5(atol=-1e-9), r"Dopri5: atol must be a positive finite number"),
        (lambda: jaxlag.Dopri5(rtol=float("nan")), r"rtol must be a positive finite number"),
        (lambda: jaxlag.Dopri5(max_steps=0), r"Dopri5: max_steps must be a positive integer"),
        (lambda: jaxlag.Dopri5(loop="for"), r"Dopri5: loop must be 'while' or 'scan', got 'for'"),
        (lambda: jaxlag.ImplicitMidpoint(substeps=0), r"ImplicitMidpoint: substeps must be a positive integer"),
        (lambda: jaxlag.ImplicitMidpoint(iterations=0), r"ImplicitMidpoint: iterations must be a positive integer"),
    ],
)
def test_objects_reject_bad_values(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize(
    "make",
    [
        lambda: jaxlag.RK4(substeps=True),
        lambda: jaxlag.RK4(substeps="2"),
        lambda: jaxlag.Dopri5(rtol="1e-6"),
        lambda: jaxlag.ImplicitMidpoint(iterations=None),
    ],
)
def test_objects_reject_wrong_types(make):
    with pytest.raises(TypeError, match="must be a positive"):
        make()


# ---------------------------------------------------------------------------------------- as_solver
def test_as_solver_aliases_and_flat_options():
    assert jaxlag.as_solver() == jaxlag.RK4()
    assert jaxlag.as_solver("rk4", substeps=3) == jaxlag.RK4(substeps=3)
    assert jaxlag.as_solver("dopri5", rtol=1e-6, atol=1e-9, max_substeps=10, loop="scan") == jaxlag.Dopri5(
        rtol=1e-6, atol=1e-9, max_steps=10, loop="scan"
    )
    assert jaxlag.as_solver("midpoint", substeps=2, iterations=3) == jaxlag.ImplicitMidpoint(2, 3)
    assert jaxlag.as_solver("implicit_midpoint") == jaxlag.ImplicitMidpoint()
    assert jaxlag.as_solver("rk4", rtol=None, substeps=None) == jaxlag.RK4()  # None: not given
    s = jaxlag.Dopri5(rtol=1e-5)
    assert jaxlag.as_solver(s) is s


def test_as_solver_errors():
    with pytest.raises(ValueError, match=r"unknown solver 'euler'; choose one of .*'rk4'.*'dopri5'.*'midpoint'"):
        jaxlag.as_solver("euler")
    with pytest.raises(TypeError, match="solver must be a string alias"):
        jaxlag.as_solver(4)
    with pytest.raises(ValueError, match=r"\['substeps'\] given beside the solver object.*pass options to the solver"):
        jaxlag.as_solver(jaxlag.RK4(), substeps=2)
    with pytest.raises(TypeError, match=r"unknown solver option\(s\) \['tol'\]"):
        jaxlag.as_solver("dopri5", tol=1e-3)
    with pytest.raises(ValueError, match="rtol must be a positive"):
        jaxlag.as_solver("dopri5", rtol=-1.0)


INAPPLICABLE = (
    [("rk4", o) for o in ("rtol", "atol", "max_substeps", "loop", "iterations")]
    + [("dopri5", o) for o in ("substeps", "iterations")]
    + [("midpoint", o) for o in ("rtol", "atol", "max_substeps", "loop")]
)
VALUES = {"rtol": 1e-6, "atol": 1e-9, "max_substeps": 8, "loop": "scan", "iterations": 3, "substeps": 2}
USE = {
    "rtol": r"jaxlag\.Dopri5\(rtol=",
    "atol": r"jaxlag\.Dopri5\(atol=",
    "max_substeps": r"jaxlag\.Dopri5\(max_steps=",
    "loop": r"jaxlag\.Dopri5\(loop=",
    "iterations": r"jaxlag\.ImplicitMidpoint\(iterations=",
    "substeps": r"jaxlag\.RK4\(substeps=.*jaxlag\.ImplicitMidpoint\(substeps=",
}


@pytest.mark.parametrize("solver, option", INAPPLICABLE)
def test_inapplicable_flat_option_is_an_error(pend, solver, option):
    match = rf"{option} does not apply to solver '{solver}'.*use solver={USE[option]}"
    with pytest.raises(ValueError, match=match):
        jaxlag.as_solver(solver, **{option: VALUES[option]})
    with pytest.raises(ValueError, match=match):
        _sim(pend, solver, **{option: VALUES[option]})
    with pytest.raises(ValueError, match=match):
        simulate_core(
            pend,
            pend.defaults,
            jnp.asarray(Y0[:1]),
            jnp.asarray(Y0[1:]),
            jnp.asarray(TS),
            solver=solver,
            **{option: VALUES[option]},
        )


def test_flat_option_beside_object_is_an_error(pend):
    with pytest.raises(ValueError, match="pass options to the solver object"):
        _sim(pend, jaxlag.RK4(substeps=2), substeps=2)
    with pytest.raises(ValueError, match="pass options to the solver object"):
        simulate_core(
            pend,
            pend.defaults,
            jnp.asarray(Y0[:1]),
            jnp.asarray(Y0[1:]),
            jnp.asarray(TS),
            solver=jaxlag.Dopri5(),
            rtol=1e-6,
        )


# ---------------------------------------------------------------------------------------- object == string
@pytest.mark.parametrize(
    "flat, obj",
    [
        ({"solver": "rk4", "substeps": 2}, jaxlag.RK4(substeps=2)),
        ({"solver": "dopri5", "rtol": 1e-6, "atol": 1e-9, "max_substeps": 32}, jaxlag.Dopri5(1e-6, 1e-9, 32)),
        ({"solver": "midpoint", "substeps": 2, "iterations": 4}, jaxlag.ImplicitMidpoint(substeps=2, iterations=4)),
    ],
)
def test_object_form_is_bit_identical_to_string_form(pend, flat, obj):
    a = _sim(pend, **flat)
    before = _simulate_jit._cache_size()
    b = _sim(pend, obj)
    assert _simulate_jit._cache_size() == before  # the same program
    np.testing.assert_array_equal(_state(a), _state(b))
    assert int(a.status) == int(b.status) == 0
    # and simulate_core, traced separately for each form
    args = (pend, pend.defaults, jnp.asarray(Y0[:1]), jnp.asarray(Y0[1:]), jnp.asarray(TS))
    c = jax.jit(lambda: simulate_core(*args, **flat).q)()
    d = jax.jit(lambda: simulate_core(*args, solver=obj).q)()
    np.testing.assert_array_equal(np.asarray(c), np.asarray(d))
    # (here the data are compile-time constants, which XLA folds differently: equal to round-off)
    np.testing.assert_allclose(np.asarray(c), np.asarray(a.q), rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------------------- options are used
def test_rk4_substeps_is_used(pend, ref):
    """RK4(substeps=2) on TS is RK4(substeps=1) on the grid with every interval halved; the error drops
    by ~2⁴ (measured 1.6e-5 -> 1.0e-6)."""
    one, two = _sim(pend, jaxlag.RK4()), _sim(pend, jaxlag.RK4(substeps=2))
    fine = _sim(pend, jaxlag.RK4(), ts=np.linspace(0.0, 2.0, 41))
    np.testing.assert_allclose(_state(two), _state(fine)[::2], rtol=0, atol=1e-13)
    e1, e2 = _err(one, ref), _err(two, ref)
    assert 10 < e1 / e2 < 24, (e1, e2)


def test_dopri5_rtol_atol_max_steps_and_loop_are_used(pend, ref):
    """rtol: error within 10·rtol and 100× smaller for 1e-9 than 1e-4; atol: a loose atol takes fewer steps;
    max_steps: too few steps per interval sets max_steps_reached; loop: "scan" runs the same steps
    through a scan (no while loop in the program)."""
    scale = np.abs(ref).max()
    coarse = _sim(pend, jaxlag.Dopri5(rtol=1e-4, atol=1e-12))
    tight = _sim(pend, jaxlag.Dopri5(rtol=1e-9, atol=1e-12))
    loose_atol = _sim(pend, jaxlag.Dopri5(rtol=1e-4, atol=1e-2))
    for traj, rtol in ((coarse, 1e-4), (tight, 1e-9)):
        assert int(traj.status) == 0 and _err(traj, ref) <= 10 * rtol * scale, (rtol, _err(traj, ref))
    assert _err(tight, ref) < _err(coarse, ref) / 100
    n = {k: int(t.stats["n_steps"]) for k, t in (("coarse", coarse), ("tight", tight), ("loose", loose_atol))}
    assert n["tight"] > n["coarse"] > n["loose"], n
    assert _err(loose_atol, ref) > _err(coarse, ref), (_err(loose_atol, ref), _err(coarse, ref))

    with pytest.warns(RuntimeWarning, match="max_steps reached"):
        short = _sim(pend, jaxlag.Dopri5(rtol=1e-9, atol=1e-12, max_steps=2))
    assert int(short.status) == jaxlag.RESULTS.max_steps_reached

    scan = _sim(pend, jaxlag.Dopri5(rtol=1e-9, atol=1e-12, loop="scan"))
    np.testing.assert_allclose(_state(scan), _state(tight), rtol=0, atol=1e-14)
    assert int(scan.stats["n_steps"]) == n["tight"]
    args = (pend, pend.defaults, jnp.asarray(Y0[:1]), jnp.asarray(Y0[1:]), jnp.asarray(TS))
    jaxpr = {
        loop: str(
            jax.make_jaxpr(lambda s: simulate_core(*args, solver=s).q, static_argnums=0)(jaxlag.Dopri5(loop=loop))
        )
        for loop in ("while", "scan")
    }
    assert "while[" in jaxpr["while"] and "while[" not in jaxpr["scan"]


def test_midpoint_iterations_and_substeps_are_used(pend, ref):
    """iterations: the fixed-point sweeps converge (6 vs 12 sweeps agree far better than 1 vs 12);
    substeps: second order, halving the step quarters the error."""
    it = {k: _state(_sim(pend, jaxlag.ImplicitMidpoint(iterations=k))) for k in (1, 6, 12)}
    d1, d6 = np.abs(it[1] - it[12]).max(), np.abs(it[6] - it[12]).max()
    assert d1 > 1e-5 and d6 < d1 / 100, (d1, d6)
    e1 = np.abs(it[6] - ref).max()
    e2 = _err(_sim(pend, jaxlag.ImplicitMidpoint(substeps=2)), ref)
    assert 3.0 < e1 / e2 < 5.0, (e1, e2)


# ---------------------------------------------------------------------------------------- compile count
def test_one_compile_per_distinct_solver_object(pend):
    """Counted as entries of the jitted program's cache: equal objects (and the equivalent string
    form) share a program; parameter values and initial states never recompile."""

    def added(run):
        before = _simulate_jit._cache_size()
        run()
        return _simulate_jit._cache_size() - before

    assert added(lambda: _sim(pend, jaxlag.RK4(substeps=3))) == 1
    assert added(lambda: _sim(pend, jaxlag.RK4(substeps=3))) == 0
    assert added(lambda: _sim(pend, "rk4", substeps=3)) == 0
    assert added(lambda: _sim(pend, jaxlag.RK4(substeps=3.0))) == 0
    assert added(lambda: _sim(pend, jaxlag.RK4(substeps=3), params={**pend.defaults, "b": 0.3})) == 0
    assert added(lambda: _sim(pend, jaxlag.RK4(substeps=5))) == 1
    assert added(lambda: _sim(pend, jaxlag.ImplicitMidpoint(substeps=3))) == 1
    assert added(lambda: _sim(pend, jaxlag.Dopri5(rtol=1e-7))) == 1
    assert added(lambda: _sim(pend, "dopri5", rtol=1e-7)) == 0
    assert added(lambda: _sim(pend, jaxlag.Dopri5(rtol=1e-7, atol=1e-10, max_steps=64, loop="while"))) == 0


# ---------------------------------------------------------------------------------------- status enum
def test_results_enum_members_and_messages():
    R = jaxlag.RESULTS
    assert [(m.name, int(m)) for m in R] == [
        ("successful", 0),
        ("diverged", 1),
        ("max_steps_reached", 2),
        ("blew_up", 3),
    ]
    assert R(1) is R.diverged and R.diverged == 1 and R["max_steps_reached"] is R(2)
    assert R.successful.message == "successful"
    assert R.diverged.message.startswith("diverged: the state became non-finite")
    assert "jaxlag.RK4(substeps=" in R.diverged.message and "jaxlag.Dopri5()" in R.diverged.message
    assert R.max_steps_reached.message.startswith("max_steps reached")
    assert "jaxlag.Dopri5(max_steps=...)" in R.max_steps_reached.message and "rtol/atol" in R.max_steps_reached.message
    # issue 16: a finite blow-up has its own status, whose text states the criterion and the remedies
    assert R(3) is R.blew_up and jaxlag.solvers.BLOW_UP_FACTOR == 1e6
    assert R.blew_up.message.startswith("blew up: the state stayed finite but grew beyond 1e6 x (1 + max|q0, qd0|)")
    for hint in ("jaxlag.RK4(substeps=", "jaxlag.Dopri5()", "unstable", "BLOW_UP_FACTOR"):
        assert hint in R.blew_up.message, hint


def test_trajectory_message_uses_the_enum():
    z = jnp.zeros(2)
    one = Trajectory(t=z, q=z, qd=z, status=jnp.asarray(2, jnp.int32), stats={})
    assert one.message == jaxlag.RESULTS.max_steps_reached.message and not bool(one.successful)
    batch = Trajectory(t=z, q=z, qd=z, status=jnp.asarray([0, 2, 1], jnp.int32), stats={})
    assert batch.message == f"2 of 3 trajectories failed; first (index 1): {jaxlag.RESULTS.max_steps_reached.message}"
    mixed = Trajectory(t=z, q=z, qd=z, status=jnp.asarray([0, 0, 3], jnp.int32), stats={})
    assert mixed.message == f"1 of 3 trajectories failed; first (index 2): {jaxlag.RESULTS.blew_up.message}"
    ok = Trajectory(t=z, q=z, qd=z, status=jnp.zeros(3, jnp.int32), stats={})
    assert ok.message == "successful"


def test_status_is_an_int32_array_that_vmaps(pend):
    ts = jnp.asarray(TS)
    run = jax.vmap(
        lambda b: (
            jaxlag.simulate(
                system=pend,
                params={**pend.defaults, "b": b},
                q0=jnp.asarray(Y0[:1]),
                qd0=jnp.asarray(Y0[1:]),
                ts=ts,
                solver=jaxlag.RK4(),
            ).status
        )
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # b = -1e6: an exponential instability with λh = 1e5 per step, which RK4 overflows to inf/nan
        status = run(jnp.array([0.1, -1e6]))
    assert status.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(status), [jaxlag.RESULTS.successful, jaxlag.RESULTS.diverged])
