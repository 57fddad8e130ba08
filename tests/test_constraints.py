"""Holonomic constraints (jaxlag.constraints): the four-bar and the slider-crank against independent references.

* Four-bar: accelerations and multipliers against sympy's ``LagrangesMethod`` with holonomic constraints, the
  mechanism rebuilt from its physical description (rigid bodies, frames, the motor torque and the bearing's
  friction as torques on the crank), at random consistent states and parameters; a trajectory against scipy's
  DOP853 at rtol 1e-12 on the sympy equations.
* Slider-crank: against an independent one-coordinate model written with the closed-form kinematics
  ``φ(θ), x(θ)`` (no constraints at all), and its trajectory against scipy's DOP853; the slider's position and
  the rod's angle along the simulated motion against the closed form.
* Drift over 10⁴ RK4 steps with and without Baumgarte, and with projection; energy of the undamped four-bar;
  every parameter (and the Baumgarte rates, off the manifold only) changes the dynamics; jit, vmap, grad;
  bad input.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sm
import sympy.physics.mechanics as me
from scipy.integrate import solve_ivp

import jaxlag
from jaxlag.constraints import Constraints, consistent_state, project, simulate_projected

FB_NAMES = ("m1", "m2", "m3", "l0", "l1", "l2", "l3", "b", "g")
#: one tight adaptive solver for every reference comparison (equal objects share compiled programs)
TIGHT = jaxlag.Dopri5(rtol=1e-11, atol=1e-12, max_steps=200)
TS = np.linspace(0.0, 2.0, 201)


# ---------------------------------------------------------------------------------------------- references
def _four_bar_sympy():
    """sympy: three rigid bars in the plane, the loop cut at B and closed by two holonomic constraints."""
    q = me.dynamicsymbols("th1 th2 th3")
    m1, m2, m3, l0, l1, l2, l3, b, g, tau = sm.symbols("m1 m2 m3 l0 l1 l2 l3 b g tau")
    N = me.ReferenceFrame("N")
    frames = [N.orientnew(f"F{i}", "Axis", [q[i], N.z]) for i in range(3)]
    O = me.Point("O")
    O.set_vel(N, 0)
    D = O.locatenew("D", l0 * N.x)
    D.set_vel(N, 0)
    A = O.locatenew("A", l1 * frames[0].x)
    G1 = O.locatenew("G1", l1 / 2 * frames[0].x)
    G2 = A.locatenew("G2", l2 / 2 * frames[1].x)
    G3 = D.locatenew("G3", l3 / 2 * frames[2].x)
    B_coupler = A.locatenew("Bc", l2 * frames[1].x)
    B_rocker = D.locatenew("Br", l3 * frames[2].x)
    for P in (A, G1, G2, G3):
        P.set_vel(N, P.pos_from(O).dt(N))
    bodies = []
    for i, (G, m, length) in enumerate(((G1, m1, l1), (G2, m2, l2), (G3, m3, l3))):
        body = me.RigidBody(f"bar{i}", G, frames[i], m, (me.inertia(frames[i], 0, 0, m * length**2 / 12), G))
        body.potential_energy = m * g * G.pos_from(O).dot(N.y)
        bodies.append(body)
    L = me.Lagrangian(N, *bodies)
    gap = B_coupler.pos_from(O) - B_rocker.pos_from(O)
    coneqs = [gap.dot(N.x), gap.dot(N.y)]
    torque = (frames[0], (tau - b * q[0].diff(me.dynamicsymbols._t)) * N.z)
    LM = me.LagrangesMethod(L, q, forcelist=[torque], frame=N, hol_coneqs=coneqs)
    LM.form_lagranges_equations()
    qd = [sm.Symbol(f"w{i}") for i in range(3)]
    qq = [sm.Symbol(f"q{i}") for i in range(3)]
    sub = {qi.diff(me.dynamicsymbols._t): v for qi, v in zip(q, qd, strict=True)}
    sub.update(dict(zip(q, qq, strict=True)))
    Mf = me.msubs(LM.mass_matrix_full, sub)
    ff = me.msubs(LM.forcing_full, sub)
    lam = list(LM.lam_vec)
    free = (Mf.free_symbols | ff.free_symbols) - set(qq + qd + [m1, m2, m3, l0, l1, l2, l3, b, g, tau]) - set(lam)
    assert not free, free
    args = [*qq, *qd, tau, m1, m2, m3, l0, l1, l2, l3, b, g]
    fM, fF = sm.lambdify(args, Mf, "numpy"), sm.lambdify(args, ff, "numpy")

    def solve(qv, qdv, tau_v, p):
        a = [*qv, *qdv, tau_v, *(p[k] for k in FB_NAMES)]
        x = np.linalg.solve(np.asarray(fM(*a), float), np.asarray(fF(*a), float).ravel())
        return x[3:6], x[6:8]  # (q̈, λ) after the kinematic rows q̇

    return solve


def _circle_assembly(theta1, p):
    """Open four-bar assembly by intersecting the circles about A (radius l2) and D (radius l3)."""
    A = p["l1"] * np.array([math.cos(theta1), math.sin(theta1)])
    D = np.array([p["l0"], 0.0])
    d = np.linalg.norm(D - A)
    # law of cosines for the angle at A between AD and AB, B above the line from A to D
    cos_a = (p["l2"] ** 2 + d**2 - p["l3"] ** 2) / (2 * p["l2"] * d)
    ang = math.atan2(*(D - A)[::-1]) + math.acos(cos_a)
    B = A + p["l2"] * np.array([math.cos(ang), math.sin(ang)])
    return np.array([theta1, ang, math.atan2(B[1], B[0] - p["l0"])])


def _four_bar_velocity(q, w1, p):
    """(ω1, ω2, ω3) with the loop closed at velocity level, from the hand-written Jacobian."""
    J23 = np.array(
        [[-p["l2"] * math.sin(q[1]), p["l3"] * math.sin(q[2])], [p["l2"] * math.cos(q[1]), -p["l3"] * math.cos(q[2])]]
    )
    rhs = -w1 * p["l1"] * np.array([-math.sin(q[0]), math.cos(q[0])])
    return np.array([w1, *np.linalg.solve(J23, rhs)])


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module")
def fb():
    return jaxlag.models.four_bar()


@pytest.fixture(scope="module")
def fb_sympy():
    return _four_bar_sympy()


@pytest.fixture(scope="module")
def phi_max():
    def worst(system, traj, params):
        return float(jnp.max(jnp.abs(jax.vmap(lambda q: system.constraints.phi(q, params))(traj.q))))

    return worst


# ---------------------------------------------------------------------------------------------- four-bar vs sympy
def test_four_bar_accelerations_and_multipliers_match_sympy(fb, fb_sympy):
    rng = np.random.default_rng(4)
    both = jax.jit(
        lambda q, qd, p, u: (fb.accelerations(0.0, q, qd, p, u), fb.constraint_forces(0.0, q, qd, p, u).multipliers)
    )
    worst_a = worst_l = 0.0
    for _ in range(16):
        p = {k: v * rng.uniform(0.9, 1.1) for k, v in fb.defaults.items()}
        q = _circle_assembly(rng.uniform(0.0, 2 * np.pi), p)
        qd = _four_bar_velocity(q, rng.uniform(-4.0, 4.0), p)
        tau = rng.uniform(-2.0, 2.0)
        ref_a, ref_l = fb_sympy(q, qd, tau, p)
        a, lam = both(jnp.asarray(q), jnp.asarray(qd), p, jnp.array([tau]))
        worst_a, worst_l = max(worst_a, _rel(a, ref_a)), max(worst_l, _rel(lam, ref_l))
        assert np.linalg.norm(ref_l) > 1e-2  # the loop carries force: not vacuous
    assert worst_a <= 1e-10 and worst_l <= 1e-10, (worst_a, worst_l)


def test_four_bar_trajectory_matches_scipy_dop853_on_the_sympy_equations(fb, fb_sympy):
    p = fb.defaults
    q0 = _circle_assembly(1.0, p)
    qd0 = _four_bar_velocity(q0, 1.5, p)
    tau = 0.4
    ts = TS

    def field(t, y):
        qdd, _ = fb_sympy(y[:3], y[3:], tau, p)
        return np.concatenate([y[3:], qdd])

    ref = solve_ivp(field, (0.0, 2.0), np.concatenate([q0, qd0]), method="DOP853", rtol=1e-12, atol=1e-12, t_eval=ts)
    u = np.full((ts.size, 1), tau)
    traj = jaxlag.simulate(fb, p, q0, qd0, ts, u, solver=TIGHT, throw=True)
    assert np.max(np.abs(np.asarray(traj.q) - ref.y[:3].T)) <= 1e-8
    assert np.max(np.abs(np.asarray(traj.qd) - ref.y[3:].T)) <= 1e-7
    assert np.ptp(ref.y[0]) > 1.0  # the crank really turns


# ---------------------------------------------------------------------------------------------- slider-crank
def _reduced_slider_crank():
    """One coordinate θ; rod angle and slider from the closed form; no constraints anywhere."""

    def config(th, p):
        s = p["r"] * jnp.sin(th) / p["l"]
        ph = -jnp.arcsin(s)
        x = p["r"] * jnp.cos(th) + p["l"] * jnp.sqrt(1.0 - s * s)
        gx = p["r"] * jnp.cos(th) + 0.5 * p["l"] * jnp.cos(ph)
        gy = p["r"] * jnp.sin(th) + 0.5 * p["l"] * jnp.sin(ph)
        return jnp.stack([ph, x, gx, gy])

    def rates(q, qd, p):
        return jax.jvp(lambda th: config(th, p), (q[0],), (qd[0],))

    def kinetic(q, qd, p):
        _, (phd, xd, gxd, gyd) = rates(q, qd, p)
        return (
            0.5 * p["m1"] * p["r"] ** 2 / 3 * qd[0] ** 2
            + 0.5 * p["m2"] * (gxd**2 + gyd**2)
            + 0.5 * p["m2"] * p["l"] ** 2 / 12 * phd**2
            + 0.5 * p["m3"] * xd**2
        )

    def potential(q, p):
        _, _, _, gy = config(q[0], p)
        return p["g"] * (p["m1"] * 0.5 * p["r"] * jnp.sin(q[0]) + p["m2"] * gy)

    def dissipation(q, qd, p):
        return 0.5 * p["c"] * rates(q, qd, p)[1][1] ** 2

    def forces(t, q, qd, p, u):
        dx = jax.grad(lambda th: config(th, p)[1])(q[0])
        return jnp.stack([u[0] + u[1] * dx])

    return (
        jaxlag.LagrangianSystem(
            kinetic=kinetic,
            potential=potential,
            dissipation=dissipation,
            generalized_forces=forces,
            coordinates=("theta",),
            inputs=("tau", "F"),
            parameters=jaxlag.models.slider_crank().defaults,
            name="reduced_slider_crank",
        ),
        config,
    )


def test_slider_crank_matches_the_reduced_model_and_the_closed_form():
    sc = jaxlag.models.slider_crank()
    red, config = _reduced_slider_crank()
    rng = np.random.default_rng(7)
    B = 12
    P = {k: v * rng.uniform(0.8, 1.2, B) for k, v in sc.defaults.items()}
    th, thd, U = rng.uniform(0.0, 2 * np.pi, B), rng.uniform(-5.0, 5.0, B), rng.uniform(-2.0, 2.0, (B, 2))

    @jax.jit
    def both(th, thd, p, u):
        (ph, x, _, _), (phd, xd, _, _) = jax.jvp(partial(config, p=p), (th,), (thd,))
        q, qd = jnp.stack([th, ph, x]), jnp.stack([thd, phd, xd])
        return sc.accelerations(0.0, q, qd, p, u)[0], red.accelerations(0.0, q[:1], qd[:1], p, u)[0]

    a, a_red = (np.asarray(v) for v in jax.vmap(both)(th, thd, P, U))
    worst = np.max(np.abs(a - a_red) / np.maximum(np.abs(a_red), 1.0))
    assert worst <= 1e-10, worst
    assert np.std(a_red) > 1.0  # varied states

    # a motion: the crank driven by a torque, the slider pushed back by a force
    p = sc.defaults
    ts = TS
    u = np.stack([0.8 + 0.0 * ts, -0.5 + 0.0 * ts], axis=1)
    q0 = np.asarray(sc.metadata["q0"])
    traj = jaxlag.simulate(sc, p, q0, np.zeros(3), ts, u, solver=TIGHT, throw=True)
    rhs = jax.jit(lambda y: red.rhs(0.0, y, p, jnp.array([0.8, -0.5])))
    ref = solve_ivp(
        lambda t, y: np.asarray(rhs(jnp.asarray(y))),
        (0.0, 2.0),
        [q0[0], 0.0],
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        t_eval=ts,
    )
    assert np.max(np.abs(np.asarray(traj.q[:, 0]) - ref.y[0])) <= 1e-8
    assert np.ptp(ref.y[0]) > 1.0
    closed = np.asarray(jax.vmap(lambda th: config(th, p))(traj.q[:, 0]))
    assert np.max(np.abs(np.asarray(traj.q[:, 1]) - closed[:, 0])) <= 1e-10  # rod angle
    assert np.max(np.abs(np.asarray(traj.q[:, 2]) - closed[:, 1])) <= 1e-10  # slider position


# ---------------------------------------------------------------------------------------------- drift, energy
def test_drift_over_ten_thousand_steps_with_and_without_stabilisation(phi_max):
    """RK4 at h = 0.01 s over 10⁴ steps (100 s) of the undamped, unforced four-bar from rest."""
    stab = jaxlag.models.four_bar()
    bare = dataclasses.replace(stab, constraints=Constraints(stab.constraints.phi, baumgarte=None))
    p = {**stab.defaults, "b": 0.0}
    q0 = jnp.asarray(stab.metadata["q0"])
    ts = jnp.linspace(0.0, 100.0, 10_001)
    drift = {}
    for label, system in (("baumgarte", stab), ("none", bare)):
        traj = jaxlag.simulate(system, p, q0, jnp.zeros(3), ts, throw=True)
        drift[label] = phi_max(system, traj, p)
    traj = simulate_projected(bare, p, q0, jnp.zeros(3), ts)
    assert int(traj.status) == 0
    drift["projected"] = phi_max(bare, traj, p)
    assert drift["baumgarte"] <= 2e-6, drift  # the stated bound (measured 1.1e-6 m)
    assert drift["projected"] <= 1e-14, drift  # measured 3.9e-16 m
    assert drift["none"] >= 1e4 * drift["baumgarte"], drift  # unstabilised: measured 0.11 m


def test_energy_of_the_undamped_four_bar_is_conserved_and_constraint_forces_do_no_work(fb):
    p = {**fb.defaults, "b": 0.0}
    q0 = _circle_assembly(1.0, p)
    qd0 = _four_bar_velocity(q0, 3.0, p)
    u = np.zeros((TS.size, 1))
    traj = jaxlag.simulate(fb, p, q0, qd0, TS, u, solver=TIGHT, throw=True)  # the program of the sympy comparison

    @jax.jit
    def energy_and_power(q, qd):
        Qc = jax.vmap(lambda a, b: fb.constraint_forces(0.0, a, b, p).generalized)(q, qd)
        return jax.vmap(lambda a, b: fb.energy(a, b, p))(q, qd), jnp.sum(Qc * qd, axis=1), jnp.max(jnp.abs(Qc))

    E, power, Qc_max = (np.asarray(a) for a in energy_and_power(traj.q, traj.qd))
    T0 = 0.5 * qd0 @ np.asarray(fb.mass_matrix(jnp.asarray(q0), jnp.asarray(qd0), p)) @ qd0
    assert np.max(np.abs(E - E[0])) <= 1e-9 * T0, np.max(np.abs(E - E[0])) / T0
    assert np.max(np.abs(power)) <= 1e-8 * Qc_max and Qc_max > 1.0  # ideal constraints do no work


# ---------------------------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("name", ["four_bar", "slider_crank"])
def test_every_parameter_changes_the_motion_at_a_given_crank_state(name):
    """Each parameter, perturbed by 10 %, changes the crank's acceleration at the same crank angle and speed
    (the dependent coordinates re-assembled for the new parameters: l0 enters only the constraints)."""
    system = jaxlag.models.REGISTRY[name]()
    acc = jax.jit(system.accelerations)
    guess = jnp.asarray(system.metadata["q0"])
    u = jnp.asarray([0.3, 0.2][: system.n_inputs])

    def crank_acc(p):
        q, qd = consistent_state(system, p, guess, jnp.array([1.3, 0.0, 0.0]))
        return float(acc(0.0, q, qd, p, u)[0])

    a0 = crank_acc(system.defaults)
    dead = {}
    for k, v in system.defaults.items():
        rel = abs(crank_acc({**system.defaults, k: 1.1 * v}) - a0) / abs(a0)
        if not rel > 1e-6:
            dead[k] = rel
    assert not dead, dead


def test_baumgarte_rates_act_off_the_manifold_only(fb):
    p = fb.defaults
    q, qd = consistent_state(fb, p, jnp.asarray(fb.metadata["q0"]), jnp.array([1.0, 0.0, 0.0]))
    Q = jnp.stack([q, q + jnp.array([0.0, 1e-3, 0.0])])  # on the manifold, and off it
    QD = jnp.stack([qd, qd + jnp.array([0.0, 0.0, 1e-2])])

    def accelerations(ab):
        s = dataclasses.replace(fb, constraints=Constraints(fb.constraints.phi, baumgarte=ab))
        return np.asarray(jax.jit(jax.vmap(lambda a, b: s.accelerations(0.0, a, b, p)))(Q, QD))

    base = accelerations((10.0, 10.0))
    for ab in ((11.0, 10.0), (10.0, 11.0)):
        other = accelerations(ab)
        assert _rel(other[0], base[0]) <= 1e-12  # on the manifold: the same motion
        assert _rel(other[1], base[1]) > 1e-4  # off it: each rate acts


# ---------------------------------------------------------------------------------------------- jit / vmap / grad
def test_vmap_and_derivatives_through_constrained_simulation(fb):
    """One vmapped program of values and reverse-mode gradients (RK4) at m2 = 1 ± h: its central difference
    checks its gradient. (Forward mode through Dopri5 works too, but its program alone took ~3x this test's
    compile time; the constrained right-hand side is a scalar program like any other, whose Dopri5 derivatives
    tests/test_simulate.py checks (test_dopri5_jacfwd_while_matches_finite_differences).)"""
    p0 = fb.defaults
    q0 = jnp.asarray(fb.metadata["q0"])
    ts = jnp.linspace(0.0, 0.4, 11)

    def final_crank(m2, solver):
        return jaxlag.simulate_core(fb, {**p0, "m2": m2}, q0, jnp.zeros(3), ts, solver=solver).q[-1, 0]

    h = 1e-5
    values, grads = jax.jit(jax.vmap(jax.value_and_grad(lambda m2: final_crank(m2, jaxlag.RK4(substeps=4)))))(
        jnp.array([1.0 - h, 1.0, 1.0 + h])
    )
    values, grads = np.asarray(values), np.asarray(grads)
    fd = (values[2] - values[0]) / (2 * h)
    assert abs(values[1] - values[0]) > 1e-7  # m2 moves the crank
    assert abs(grads[1] - fd) <= 1e-6 * abs(fd), (grads, fd)


# ---------------------------------------------------------------------------------------------- consistency helpers
def test_consistent_state_and_project(fb):
    p = fb.defaults
    q, qd = consistent_state(fb, p, jnp.array([2.0, 0.5, 1.0]), jnp.array([1.5, 0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(q), _circle_assembly(2.0, p), atol=1e-12)  # the open branch from this guess
    np.testing.assert_allclose(np.asarray(qd), _four_bar_velocity(np.asarray(q), 1.5, p), atol=1e-12)
    # by name, another fixed coordinate: the rocker held, the crank solved
    q2, _ = consistent_state(fb, p, q + jnp.array([0.05, 0.0, 0.0]), fixed="theta3")
    assert abs(float(q2[2]) - float(q[2])) == 0.0 and abs(float(q2[0]) - float(q[0])) < 1e-10
    # projection from a perturbed state back to the manifold, jitted
    qp, qdp = jax.jit(lambda a, b: project(fb, a, b, p))(q + 1e-4, qd + 1e-2)
    phi, phid = fb.constraint_residuals(qp, qdp, p)
    assert float(jnp.max(jnp.abs(phi))) <= 1e-15 and float(jnp.max(jnp.abs(phid))) <= 1e-13
    assert float(jnp.max(jnp.abs(qp - q))) < 1e-3  # a small correction


# ---------------------------------------------------------------------------------------------- bad input
def test_bad_constraint_definitions_raise_clear_errors():
    base = dict(kinetic=lambda q, qd, p: 0.5 * qd @ qd, coordinates=("a", "b", "c"), name="toy")
    with pytest.raises(ValueError, match=r"constraints phi\(q, params\) must return a vector of shape \(m,\)") as e:
        jaxlag.LagrangianSystem(**base, constraints=lambda q, p: q[0] - q[1])
    assert "shape ()" in str(e.value)
    with pytest.raises(ValueError, match=r"1 <= m < n = 3") as e:
        jaxlag.LagrangianSystem(**base, constraints=lambda q, p: q - 1.0)
    assert "shape (3,)" in str(e.value)
    with pytest.raises(ValueError, match="shape"):
        jaxlag.LagrangianSystem(**base, constraints=lambda q, p: jnp.outer(q, q)[:2, :2])
    with pytest.raises(TypeError, match="constraints= takes a function"):
        jaxlag.LagrangianSystem(**base, constraints=3.0)
    with pytest.raises(ValueError, match="2 names for 1 constraints"):
        jaxlag.LagrangianSystem(**base, constraints=Constraints(lambda q, p: q[:1] - q[1:2], names=("a", "b")))
    with pytest.raises(ValueError, match="baumgarte must be a pair"):
        Constraints(lambda q, p: q[:1], baumgarte=(1.0,))
    with pytest.raises(ValueError, match="alpha must be a finite number >= 0"):
        Constraints(lambda q, p: q[:1], baumgarte=(-1.0, 1.0))
    with pytest.raises(ValueError, match="tol must be positive"):
        Constraints(lambda q, p: q[:1], tol=0.0)
    with pytest.raises(ValueError, match="has no constraints"):
        jaxlag.models.cart_pendulum().constraint_forces(
            0.0, jnp.zeros(2), jnp.zeros(2), jaxlag.models.cart_pendulum().defaults
        )


def test_singular_and_inconsistent_states_are_rejected():
    # l1 + l2 = l0 + l3: every link on the x axis closes the loop, and there Φ_q has rank 1 (a change point)
    fb = jaxlag.models.four_bar(l3=0.3)
    p = fb.defaults
    assert float(jnp.max(jnp.abs(fb.constraints.phi(jnp.zeros(3), p)))) < 1e-15
    with pytest.raises(ValueError, match="rank-deficient") as e:
        jaxlag.simulate(fb, p, np.zeros(3), np.zeros(3), np.linspace(0.0, 0.1, 3))
    assert "singular configuration" in str(e.value)
    fb = jaxlag.models.four_bar()
    p = fb.defaults
    q0 = np.asarray(fb.metadata["q0"])
    with pytest.raises(ValueError, match=r"violates the constraints.*consistent_state") as e:
        jaxlag.simulate(fb, p, q0 + np.array([0.0, 0.01, 0.0]), np.zeros(3), np.linspace(0.0, 0.1, 3))
    assert "loop_x" in str(e.value)
    with pytest.raises(ValueError, match=r"max\|Phi_q qd0\|"):  # consistent positions, inconsistent velocities
        jaxlag.simulate(fb, p, q0, np.array([1.0, 0.0, 0.0]), np.linspace(0.0, 0.1, 3))
    with pytest.raises(ValueError, match="no consistent state found"):  # the loop cannot close
        consistent_state(fb, {**p, "l2": 0.2, "l3": 0.2}, q0)
    with pytest.raises(ValueError, match="at most 1 of its 3 coordinates"):
        consistent_state(fb, p, q0, fixed=("theta1", "theta2"))


def test_engines_that_do_not_handle_constraints_say_so(fb):
    import identification as idf
    from identification.equation_error import EquationErrorData, required_forces

    q0 = np.asarray(fb.metadata["q0"])
    with pytest.raises(ValueError, match="implicit midpoint"):
        jaxlag.simulate(fb, fb.defaults, q0, np.zeros(3), np.linspace(0.0, 0.1, 3), solver=jaxlag.ImplicitMidpoint())
    data = EquationErrorData(
        np.arange(4) * 0.01, np.tile(q0, (4, 1)), np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 1))
    )
    with pytest.raises(ValueError, match="holonomic constraints.*output error"):
        required_forces(fb, fb.defaults, data)
    assert idf is not None
