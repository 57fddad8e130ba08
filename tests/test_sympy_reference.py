"""Equations of motion derived independently with sympy.physics.mechanics (LagrangesMethod).

Each model is rebuilt from its physical description in the model's module docstring — points,
particles, rigid bodies and the *physical* forces/torques acting on them — never from jaxlag's
generalized forces, and sympy's mass matrix and forcing are lambdified and compared with jaxlag at
random states, inputs and parameters.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sm
import sympy.physics.mechanics as me

import jaxlag

N_SAMPLES = 24
RTOL = 1e-12


def _lambdify(LM, qs, inputs, params):
    """Lambdify (M, forcing) of a LagrangesMethod as functions of (q, qd, u, p) with plain symbols."""
    M = LM.mass_matrix
    f = LM.forcing
    qd = [sm.Symbol(f"{q.name}_d") for q in qs]
    qq = [sm.Symbol(f"{q.name}_q") for q in qs]
    sub = {q.diff(me.dynamicsymbols._t): v for q, v in zip(qs, qd, strict=True)}
    sub.update(dict(zip(qs, qq, strict=True)))
    M = me.msubs(M, sub)
    f = me.msubs(f, sub)
    args = [*qq, *qd, *inputs, *params]
    free = (M.free_symbols | f.free_symbols) - set(args)
    assert not free, f"unexpected symbols {free}"
    fM = sm.lambdify(args, M, "numpy")
    ff = sm.lambdify(args, f, "numpy")

    def evaluate(q, qd_, u, p):
        a = [*q, *qd_, *u, *(p[s.name] for s in params)]
        return np.asarray(fM(*a), dtype=float), np.asarray(ff(*a), dtype=float).reshape(-1)

    return evaluate


def _double_pendulum_sympy():
    """Absolute angles; shoulder torque τ1 on link A (from ground), elbow torque τ2 on B and −τ2 on A."""
    th1, th2 = me.dynamicsymbols("theta1 theta2")
    m1, m2, l1, l2, g, tau1, tau2 = sm.symbols("m1 m2 l1 l2 g tau1 tau2")
    N = me.ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [th1, N.z])
    B = N.orientnew("B", "Axis", [th2, N.z])
    O = me.Point("O")
    O.set_vel(N, 0)
    P1 = O.locatenew("P1", l1 * (sm.sin(th1) * N.x - sm.cos(th1) * N.y))
    P2 = P1.locatenew("P2", l2 * (sm.sin(th2) * N.x - sm.cos(th2) * N.y))
    for P in (P1, P2):
        P.set_vel(N, P.pos_from(O).dt(N))
    pa1, pa2 = me.Particle("pa1", P1, m1), me.Particle("pa2", P2, m2)
    pa1.potential_energy = m1 * g * P1.pos_from(O).dot(N.y)
    pa2.potential_energy = m2 * g * P2.pos_from(O).dot(N.y)
    L = me.Lagrangian(N, pa1, pa2)
    loads = [(A, tau1 * N.z - tau2 * N.z), (B, tau2 * N.z)]
    LM = me.LagrangesMethod(L, [th1, th2], forcelist=loads, frame=N)
    LM.form_lagranges_equations()
    return _lambdify(LM, [th1, th2], [tau1, tau2], [m1, m2, l1, l2, g])


def _cart_pole_sympy():
    """θ = 0 upright, +θ tips the pole toward +x; point mass mp at distance l; force F N.x on the cart."""
    x, th = me.dynamicsymbols("x theta")
    mc, mp, l, g, F = sm.symbols("mc mp l g F")
    N = me.ReferenceFrame("N")
    O = me.Point("O")
    O.set_vel(N, 0)
    C = O.locatenew("C", x * N.x)
    P = C.locatenew("P", l * (sm.sin(th) * N.x + sm.cos(th) * N.y))
    for pt in (C, P):
        pt.set_vel(N, pt.pos_from(O).dt(N))
    cart = me.Particle("cart", C, mc)
    bob = me.Particle("bob", P, mp)
    bob.potential_energy = mp * g * P.pos_from(O).dot(N.y)
    L = me.Lagrangian(N, cart, bob)
    LM = me.LagrangesMethod(L, [x, th], forcelist=[(C, F * N.x)], frame=N)
    LM.form_lagranges_equations()
    return _lambdify(LM, [x, th], [F], [mc, mp, l, g])


def _cart_pendulum_sympy():
    """Cart m1 on spring k and dashpot b; uniform rod (mass m2, length l) pinned at the cart, θ from
    hanging down; F1 horizontal on the cart, F2 horizontal at the rod tip."""
    x, th = me.dynamicsymbols("x theta")
    xd = x.diff(me.dynamicsymbols._t)
    m1, m2, k, b, l, g, F1, F2 = sm.symbols("m1 m2 k b l g F1 F2")
    N = me.ReferenceFrame("N")
    R = N.orientnew("R", "Axis", [th, N.z])
    O = me.Point("O")
    O.set_vel(N, 0)
    C = O.locatenew("C", x * N.x)
    G = C.locatenew("G", (l / 2) * (sm.sin(th) * N.x - sm.cos(th) * N.y))
    tip = C.locatenew("tip", l * (sm.sin(th) * N.x - sm.cos(th) * N.y))
    for pt in (C, G, tip):
        pt.set_vel(N, pt.pos_from(O).dt(N))
    cart = me.Particle("cart", C, m1)
    rod = me.RigidBody("rod", G, R, m2, (me.inertia(R, 0, 0, m2 * l**2 / 12), G))
    cart.potential_energy = k * x**2 / 2
    rod.potential_energy = m2 * g * G.pos_from(O).dot(N.y) + m2 * g * l / 2  # zero when hanging
    L = me.Lagrangian(N, cart, rod)
    loads = [(C, F1 * N.x - b * xd * N.x), (tip, F2 * N.x)]
    LM = me.LagrangesMethod(L, [x, th], forcelist=loads, frame=N)
    LM.form_lagranges_equations()
    return _lambdify(LM, [x, th], [F1, F2], [m1, m2, k, b, l, g])


CASES = {
    "double_pendulum": (
        _double_pendulum_sympy,
        {"m1": (0.2, 3.0), "m2": (0.2, 3.0), "l1": (0.3, 2.0), "l2": (0.3, 2.0), "g": (1.0, 20.0)},
    ),
    "cart_pole": (_cart_pole_sympy, {"mc": (0.3, 3.0), "mp": (0.05, 2.0), "l": (0.2, 2.0), "g": (1.0, 20.0)}),
    "cart_pendulum": (
        _cart_pendulum_sympy,
        {"m1": (0.3, 3.0), "m2": (0.1, 2.0), "k": (1.0, 60.0), "b": (0.05, 2.0), "l": (0.2, 2.0), "g": (1.0, 20.0)},
    ),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    name = request.param
    derive, ranges = CASES[name]
    system = jaxlag.models.REGISTRY[name]()
    assert set(system.parameter_names) == set(ranges)
    rng = np.random.default_rng(sum(map(ord, name)))
    n, m = system.n, system.n_inputs
    q = rng.uniform(-np.pi, np.pi, (N_SAMPLES, n))
    qd = rng.uniform(-3.0, 3.0, (N_SAMPLES, n))
    u = rng.uniform(0.5, 4.0, (N_SAMPLES, m)) * rng.choice([-1.0, 1.0], (N_SAMPLES, m))
    p = {k: rng.uniform(lo, hi, N_SAMPLES) for k, (lo, hi) in ranges.items()}
    t = np.zeros(N_SAMPLES)

    def one(t, q, qd, p, u):
        return system.mass_matrix(q, qd, p), system.forcing(t, q, qd, p, u), system.accelerations(t, q, qd, p, u)

    jax_M, jax_f, jax_a = jax.jit(jax.vmap(one))(t, q, qd, p, u)
    ref = derive()
    ref_M, ref_f = [], []
    for i in range(N_SAMPLES):
        Mi, fi = ref(q[i], qd[i], u[i], {k: v[i] for k, v in p.items()})
        ref_M.append(Mi)
        ref_f.append(fi)
    ref_M, ref_f = np.array(ref_M), np.array(ref_f)
    ref_a = np.linalg.solve(ref_M, ref_f[..., None])[..., 0]
    return {
        "name": name,
        "M": (np.asarray(jax_M), ref_M),
        "f": (np.asarray(jax_f), ref_f),
        "a": (np.asarray(jax_a), ref_a),
    }


def _rel(a, ref):
    a, ref = a.reshape(len(a), -1), ref.reshape(len(ref), -1)
    return np.linalg.norm(a - ref, axis=1) / np.linalg.norm(ref, axis=1)


def test_mass_matrix_matches_sympy(case):
    err = _rel(*case["M"])
    assert err.max() <= RTOL, f"{case['name']}: worst relative error of M {err.max():.2e}"


def test_forcing_matches_sympy(case):
    err = _rel(*case["f"])
    assert err.max() <= RTOL, f"{case['name']}: worst relative error of forcing {err.max():.2e}"


def test_accelerations_match_sympy(case):
    err = _rel(*case["a"])
    assert err.max() <= RTOL, f"{case['name']}: worst relative error of qdd {err.max():.2e}"


def test_sympy_reference_is_not_trivial(case):
    """Guard against a vacuous comparison: the reference varies across samples and is not zero."""
    ref_a = case["a"][1]
    assert np.all(np.isfinite(ref_a)) and np.std(ref_a, axis=0).min() > 1e-3


def test_jaxlag_and_sympy_agree_single_sample():
    """Spot check of the documented virtual work on the double pendulum: τ2 alone, at rest, straight
    down: Q = (−τ2, τ2) so M q̈ = (−τ2, τ2)."""
    system = jaxlag.models.double_pendulum()
    ref = _double_pendulum_sympy()
    q, qd, u = np.zeros(2), np.zeros(2), np.array([0.0, 1.0])
    M, f = ref(q, qd, u, system.defaults)
    np.testing.assert_allclose(f, [-1.0, 1.0], atol=1e-15)
    fj = jax.jit(system.forcing)(0.0, jnp.asarray(q), jnp.asarray(qd), system.defaults, jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(fj), f, atol=1e-15)
