"""CasADi as the second engine: jaxpr -> SX translation, CasADi-derived equations of motion, C export,
and estimation with IPOPT.

Every comparison is JAX-derived (``system.accelerations`` etc., JAX autodiff) against CasADi-derived
(``jaxlag.casadi.CasadiModel``: the user functions translated, derivatives by CasADi's own AD).
"""

import ctypes
import os
import shutil
import subprocess
import zlib
from functools import partial

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification.ipopt import cache_info, clear_cache, fit_ipopt
from jaxlag.casadi import CasadiModel, UnsupportedPrimitiveError, export_c, sx_elements, to_sx, translate

RTOL = 1e-12
N_STATES = 25


# ---------------------------------------------------------------------- a user-defined mechanism
@jax.custom_jvp
def logcosh(x):
    return jnp.log(jnp.cosh(x))


logcosh.defjvp(lambda primals, tangents: (logcosh(primals[0]), jnp.tanh(primals[0]) * tangents[0]))


@jax.custom_vjp
def sqnorm(v):
    return jnp.sum(v * v)


sqnorm.defvjp(lambda v: (sqnorm(v), v), lambda v, g: (2.0 * g * v,))


@jax.jit
def bob_position(q, l):
    """Nested jitted helper: the bob of a spherical pendulum (theta from hanging down, phi azimuth)."""
    th, ph = q[0], q[1]
    return l * jnp.stack([jnp.sin(th) * jnp.cos(ph), jnp.sin(th) * jnp.sin(ph), -jnp.cos(th)])


def _kinetic(q, qd, p):
    s = jnp.sin(q[0])
    ml2 = p["m"] * p["l"] ** 2
    Mq = jnp.array([[ml2, 0.0], [0.0, ml2 * s**2]])
    # einsum (dot_general) and a gather
    return 0.5 * jnp.einsum("i,ij,j->", qd, Mq, qd) + 0.5 * p["I"] * jnp.sum(qd[jnp.array([1])] ** 2)


def _potential(q, p):
    r = bob_position(q, p["l"])
    v = jnp.zeros(2).at[1].set(q[1])  # scatter
    return p["m"] * p["g"] * r[2] + p["k"] * logcosh(v[1]) + 0.1 * p["k"] * jnp.clip(jnp.sin(q[1]), -0.5, 0.5) ** 2


def _dissipation(q, qd, p):
    # a custom_vjp here (JAX differentiates D in reverse mode only), a norm and a where
    return (
        0.5 * p["c"] * sqnorm(qd)
        + 0.05 * p["c"] * jnp.linalg.norm(qd) ** 2
        + 0.01 * p["c"] * jnp.where(qd[0] > 0, qd[0] ** 2, 0.5 * qd[0] ** 2)
    )


def user_system():
    """Spherical pendulum on a turntable of inertia ``I``, with a torsion spring on the azimuth, a
    time-dependent push at the bob and a direct torque (not part of the library)."""
    return jaxlag.LagrangianSystem(
        kinetic=_kinetic,
        potential=_potential,
        dissipation=_dissipation,
        forces=(
            jaxlag.PointForce(
                point=lambda q, p: bob_position(q, p["l"]),
                force=lambda t, q, qd, p, u: jnp.array([u[0] * jnp.cos(2.0 * t), 0.3 * u[0], -0.1 * p["c"] * qd[0]]),
                name="push at the bob",
            ),
        ),
        generalized_forces=lambda t, q, qd, p, u: jnp.stack([jnp.zeros_like(u[1]), u[1] * jnp.tanh(t)]),
        coordinates=("theta", "phi"),
        inputs=("Fx", "tau"),
        parameters={"m": 0.7, "l": 1.3, "g": 9.81, "I": 0.4, "k": 0.8, "c": 0.15},
        name="turntable_spherical_pendulum",
    )


ALL_SYSTEMS = {**{k: f for k, f in jaxlag.models.REGISTRY.items()}, "user": user_system}


def _rel(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(np.max(np.abs(a)), np.max(np.abs(b)))
    return 0.0 if scale == 0 else float(np.max(np.abs(a - b)) / scale)


@partial(jax.jit, static_argnums=0)
def _jax_reference(system, t, q, qd, p, u):
    def one(t_, q_, qd_, p_, u_):
        return (
            system.accelerations(t_, q_, qd_, p_, u_),
            system.mass_matrix(q_, qd_, p_),
            system.generalized_forces_at(t_, q_, qd_, p_, u_),
        )

    return jax.vmap(one)(t, q, qd, p, u)


def _random_points(system, seed, B=N_STATES):
    rng = np.random.default_rng(seed)
    n, m = system.n, system.n_inputs
    q = rng.uniform(-1.2, 1.2, (B, n))
    q[:, 0] = np.where(np.abs(q[:, 0]) < 0.2, 0.2, q[:, 0])  # the spherical pendulum away from its pole
    qd = rng.uniform(-2.0, 2.0, (B, n))
    u = rng.uniform(-3.0, 3.0, (B, m))
    t = rng.uniform(0.0, 5.0, B)
    p = {k: v * rng.uniform(0.5, 1.5, B) for k, v in system.defaults.items()}
    return t, q, qd, p, u


@pytest.fixture(scope="module")
def models():
    out = {}
    for name, factory in ALL_SYSTEMS.items():
        s = factory()
        out[name] = (s, CasadiModel(s))
    return out


# ---------------------------------------------------------------------- agreement
@pytest.mark.parametrize("name", list(ALL_SYSTEMS))
def test_casadi_equations_of_motion_agree_with_jax(models, name):
    system, cm = models[name]
    t, q, qd, p, u = _random_points(system, seed=zlib.crc32(name.encode()))
    acc, M, Q = (
        np.asarray(a)
        for a in _jax_reference(
            system,
            jnp.asarray(t),
            jnp.asarray(q),
            jnp.asarray(qd),
            {k: jnp.asarray(v) for k, v in p.items()},
            jnp.asarray(u),
        )
    )
    worst = {"accelerations": 0.0, "mass_matrix": 0.0, "generalized_forces": 0.0}
    for i in range(t.shape[0]):
        pi = {k: v[i] for k, v in p.items()}
        worst["accelerations"] = max(
            worst["accelerations"], _rel(acc[i], cm.evaluate("accelerations", t[i], q[i], qd[i], pi, u[i]))
        )
        worst["mass_matrix"] = max(worst["mass_matrix"], _rel(M[i], cm.evaluate("mass_matrix", q[i], qd[i], pi)))
        worst["generalized_forces"] = max(
            worst["generalized_forces"], _rel(Q[i], cm.evaluate("generalized_forces", t[i], q[i], qd[i], pi, u[i]))
        )
    assert max(worst.values()) <= RTOL, worst
    assert np.max(np.abs(acc)) > 1e-3 and np.max(np.abs(M)) > 1e-6  # not vacuous (small arms have small M)


def _count_translations(monkeypatch):
    """Calls of jaxlag.casadi.translate (CasadiModel translates each user function through it)."""
    calls = []
    orig = jaxlag.casadi.translate

    def counting(fn, *args, **kw):
        calls.append(kw.get("label"))
        return orig(fn, *args, **kw)

    monkeypatch.setattr(jaxlag.casadi, "translate", counting)
    return calls


@pytest.mark.parametrize("name", ["cart_pendulum", "user"])
def test_model_translates_each_user_function_once(name, monkeypatch):
    """Deterministic in place of a wall-clock bound: a model translates each user function exactly once
    (energy or T and V, D, each force's point and force, the direct forces); derivatives are CasADi's."""
    system = ALL_SYSTEMS[name]()
    calls = _count_translations(monkeypatch)
    CasadiModel(system)
    expected = (
        (1 if system.lagrangian is not None else 1 + (system.potential is not None))
        + (system.dissipation is not None)
        + 2 * len(system.forces)
        + (system.generalized_forces is not None)
    )
    assert len(calls) == expected and len(set(calls)) == expected, calls


def test_user_system_exercises_time_inputs_and_rhs(models):
    system, cm = models["user"]
    assert cm.time_dependent
    x = np.array([0.7, -0.4, 0.3, 1.1])
    p = system.defaults
    u = np.array([1.5, -0.8])
    ref = np.asarray(jax.jit(system.rhs)(1.3, jnp.asarray(x), p, jnp.asarray(u)))
    assert _rel(ref, cm.evaluate("rhs", 1.3, x, p, u)) <= RTOL
    # the function objects take the parameter vector in system.parameter_names order
    out = np.asarray(cm.accelerations(1.3, x[:2], x[2:], cm.param_vector(p), u)).ravel()
    assert _rel(ref[2:], out) <= RTOL


# ---------------------------------------------------------------------- the torture model through the scalarizer
def _close(a, b, tol):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=tol, atol=tol)


def test_user_system_through_the_scalarizer():
    """The same interpreter's other target: the user mechanism (custom_jvp, custom_vjp, nested jit, einsum,
    gather, scatter, clip, where, norm) scalarized equals plain JAX, its rhs on values and first derivatives
    (state, parameters, inputs), and each user function on values and first derivatives.

    The rhs differentiates the dissipation's custom_vjp, which JAX differentiates in reverse mode only, so
    the reference Jacobian of the original rhs is jacrev; the scalarized rhs (a plain scalar program, the
    custom_vjp's fwd/bwd traced into it) is differentiated by jacfwd, as simulate's sensitivities do."""
    from jaxlag.scalarize import scalarize

    system = user_system()
    t, q, qd, p, u = _random_points(system, seed=11, B=3)
    fast = scalarize(system.rhs)

    @partial(jax.jit, static_argnums=(0, 1))
    def rhs_and_jac(f, jac, t_, x, pp, uu):
        return f(t_, x, pp, uu), jac(lambda *a: f(t_, *a), argnums=(0, 1, 2))(x, pp, uu)

    @partial(jax.jit, static_argnums=(0, 1))
    def value_and_jac(f, jac, *args):
        return f(*args), jac(f, argnums=tuple(range(len(args))))(*args)

    f0 = system.forces[0]
    user_fns = (
        (_kinetic, "q qd p", jax.jacfwd),
        (_potential, "q p", jax.jacfwd),
        (_dissipation, "q qd p", jax.jacrev),
        (f0.point, "q p", jax.jacfwd),
        (f0.force, "t q qd p u", jax.jacfwd),
        (system.generalized_forces, "t q qd p u", jax.jacfwd),
    )
    scalarized = [scalarize(fn) for fn, _, _ in user_fns]
    for i in range(3):
        x = jnp.asarray(np.concatenate([q[i], qd[i]]))
        vals = {
            "t": jnp.asarray(t[i]),
            "q": jnp.asarray(q[i]),
            "qd": jnp.asarray(qd[i]),
            "u": jnp.asarray(u[i]),
            "p": {k: jnp.asarray(v[i]) for k, v in p.items()},
        }
        _close(
            rhs_and_jac(fast, jax.jacfwd, vals["t"], x, vals["p"], vals["u"]),
            rhs_and_jac(system.rhs, jax.jacrev, vals["t"], x, vals["p"], vals["u"]),
            1e-12,
        )
        for (fn, sig, jac), g in zip(user_fns, scalarized, strict=True):
            args = [vals[a] for a in sig.split()]
            (gv, gj), (fv, fj) = value_and_jac(g, jac, *args), value_and_jac(fn, jac, *args)
            np.testing.assert_allclose(gv, fv, rtol=1e-13, atol=1e-13)
            _close(gj, fj, 1e-12)
    # custom derivatives kept (not inlined) in the scalar programs of the user functions
    from jaxlag._jaxpr import primitive_names

    qi, qdi = jnp.asarray(q[0]), jnp.asarray(qd[0])
    pi = {k: jnp.asarray(v[0]) for k, v in p.items()}
    assert "custom_jvp_call" in primitive_names(jax.make_jaxpr(scalarize(_potential))(qi, pi))
    assert "custom_vjp_call" in primitive_names(jax.make_jaxpr(scalarize(_dissipation))(qi, qdi, pi))


def test_translate_elementwise_and_structural_primitives():
    consts = jnp.array([0.5, -1.0, 2.0, 0.25])

    def f(x):
        a = jnp.stack(
            [
                jnp.tan(x[0]),
                jnp.arcsin(x[1]),
                jnp.arccos(x[2]),
                jnp.arctan(x[3]),
                jnp.sinh(x[0]),
                jnp.cosh(x[1]),
                jnp.tanh(x[2]),
                jnp.arcsinh(x[3]),
                jnp.arccosh(1.0 + x[0]),
                jnp.arctanh(x[1]),
                jnp.arctan2(x[2], -x[3]),
                jnp.abs(x[0] - 0.5),
                jnp.sign(x[1] - 0.5),
                jnp.maximum(x[0], x[1]),
                jnp.minimum(x[2], x[3]),
                jnp.log1p(x[0]),
                jnp.expm1(x[1]),
                jax.lax.rsqrt(x[2]),
                x[3] ** 2.5,
                x[0] ** 3,
                x[1] ** -2,
                jnp.sqrt(x[2]),
                jnp.exp(x[3]),
                jnp.log(x[0]),
                jnp.square(x[1]),
                jnp.cbrt(x[2]),
                jax.nn.sigmoid(x[3]),
                jnp.exp2(x[0]),
                jax.lax.erf(x[1]),
                jnp.remainder(x[2], 0.3),
                jnp.logaddexp(x[0], x[1]),
            ]
        )
        A = x.reshape(2, 2)
        B = jnp.concatenate([A.T @ A, jnp.flip(A, axis=1)], axis=0)  # (4, 2)
        left, right = jnp.split(jnp.pad(x, (1, 2)), [3])
        idx = jnp.arange(4.0)
        c = jnp.stack(
            [
                jnp.max(x),
                jnp.min(x),
                jnp.prod(x),
                idx @ x,
                consts @ x,
                jnp.sum(left) * jnp.sum(right),
                jax.lax.dynamic_slice(x, (1,), (2,)).sum(),
                jnp.where(x[0] > x[1], x[2], x[3]),
                jnp.clip(x[0], 0.3, 0.6),
                jnp.sum(B),
                x[jnp.array([2, 0])] @ x[1:3],
            ]
        )
        return jnp.concatenate([a, c, B.ravel()])

    xs = ca.SX.sym("x", 4)
    out = translate(f, sx_elements(xs), label="f(x)")
    fx = ca.Function("f", [xs], [to_sx(out)])
    jf = ca.Function("jf", [xs], [ca.jacobian(to_sx(out), xs)])
    value_and_jac = jax.jit(jax.jacfwd(lambda x: (f(x), f(x)), has_aux=True))  # one compile
    rng = np.random.default_rng(7)
    for _ in range(3):
        x = rng.uniform(0.1, 0.9, 4)
        J, value = value_and_jac(jnp.asarray(x))
        assert _rel(value, np.asarray(fx(x)).ravel()) <= RTOL
        assert _rel(J, np.asarray(jf(x))) <= 1e-11


def test_unsupported_primitive_names_primitive_and_function():
    cs = jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * jnp.cumsum(qd**2)[-1],
        potential=lambda q, p: p["k"] * jnp.sum(q**2),
        coordinates=("a", "b"),
        parameters={"m": 1.0, "k": 1.0},
        name="cumsum_model",
    )
    with pytest.raises(
        NotImplementedError, match=r"primitive 'cumsum' in kinetic\(q, qd, params\).* is not supported by the CasADi"
    ):
        CasadiModel(cs)
    cond = jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: jax.lax.cond(q[0] > 0, lambda: p["k"] * q[0] ** 2, lambda: 2 * p["k"] * q[0] ** 2),
        coordinates=("x",),
        parameters={"m": 1.0, "k": 1.0},
        name="cond_model",
    )
    with pytest.raises(
        UnsupportedPrimitiveError, match=r"cond_model: primitive 'cond' in potential\(q, params\)"
    ) as info:
        CasadiModel(cond)
    assert info.value.primitive == "cond" and info.value.function == "potential(q, params)"


# ---------------------------------------------------------------------- C export
def _compiler():
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def _load_c_function(so_path, name, n_in):
    """Call a CasADi-generated C function through ctypes (no CasADi involved)."""
    lib = ctypes.CDLL(str(so_path))
    ci = ctypes.c_longlong
    assert lib[f"{name}_casadi_int_size"]() == ctypes.sizeof(ci)
    sz = [ci() for _ in range(4)]
    assert lib[f"{name}_work"](*[ctypes.byref(s) for s in sz]) == 0
    sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sz)
    fn = lib[name]
    dptr = ctypes.POINTER(ctypes.c_double)

    def call(*args, n_out):
        ins = [np.ascontiguousarray(a, dtype=np.float64) for a in args]
        out = np.zeros(n_out)
        arg = (dptr * max(sz_arg, n_in))(*[a.ctypes.data_as(dptr) for a in ins])
        res = (dptr * max(sz_res, 1))(out.ctypes.data_as(dptr))
        iw = (ci * max(sz_iw, 1))()
        w = (ctypes.c_double * max(sz_w, 1))()
        assert fn(arg, res, iw, w, 0) == 0
        return out

    return call


@pytest.mark.skipif(_compiler() is None, reason="no C compiler")
def test_export_c_compiles_and_agrees_with_jax(tmp_path, models):
    cc = _compiler()
    rng = np.random.default_rng(3)
    for key, name, with_time in (("cart_pendulum", "cart_rhs", False), ("user", "user_rhs", True)):
        system, cm = models[key]
        if with_time:
            with pytest.raises(ValueError, match="with_time=True"):
                export_c(system, tmp_path / "bad.c", model=cm)
        src = export_c(system, tmp_path / f"{name}.c", name=name, with_time=with_time, model=cm)
        so = tmp_path / f"lib{name}.so"
        subprocess.run(
            [cc, "-shared", "-fPIC", "-O1", "-o", str(so), str(src), "-lm"],
            check=True,
            capture_output=True,
            timeout=120,
        )
        call = _load_c_function(so, name, 4 if with_time else 3)
        rhs = jax.jit(system.rhs)
        n = system.n
        for _ in range(10):
            x = np.concatenate([rng.uniform(0.2, 1.2, n), rng.uniform(-2.0, 2.0, n)])
            p = {k: v * rng.uniform(0.5, 1.5) for k, v in system.defaults.items()}
            u = rng.uniform(-3.0, 3.0, system.n_inputs)
            t = rng.uniform(0.0, 5.0)
            ref = np.asarray(rhs(t, jnp.asarray(x), p, jnp.asarray(u)))
            pv = cm.param_vector(p)
            got = call(np.array([t]), x, pv, u, n_out=2 * n) if with_time else call(x, pv, u, n_out=2 * n)
            assert _rel(ref, got) <= RTOL


# ---------------------------------------------------------------------- IPOPT
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}


@pytest.fixture(scope="module")
def cart_data(cart):
    return idf.synthetic_experiment(cart, cart.defaults, duration=5.0, rate=50.0, noise=0.0, substeps=1)


def test_ipopt_agrees_with_levenberg_marquardt(cart, cart_data):
    # identification.fit does not trace under the suite's strict rank promotion yet (see tests/test_fit.py);
    # fit_ipopt does, so only the reference runs with promotion allowed
    with jax.numpy_rank_promotion("allow"):
        lm = idf.fit(cart, cart_data, guess=GUESS, fixed=FIXED, method="lm")
    ip = fit_ipopt(cart, cart_data, guess=GUESS, fixed=FIXED)
    assert lm.converged and ip.converged, (lm.reason, ip.reason)
    assert ip.reason == "Solve_Succeeded"
    for k in GUESS:
        assert abs(ip.params[k] - lm.params[k]) <= 1e-6 * abs(lm.params[k]), (k, ip.params[k], lm.params[k])
        assert abs(ip.params[k] - cart.defaults[k]) <= 1e-6 * cart.defaults[k]
    assert ip.settings["segments"] == [cart_data.n_samples - 1]  # one node per sample interval
    assert ip.free == lm.free and set(ip.stderr) == set(GUESS)
    assert ip.cost < 1e-16 and ip.identifiable
    np.testing.assert_allclose(ip.initial_states[0]["q0"], lm.initial_states[0]["q0"], rtol=0, atol=1e-8)


def test_ipopt_reports_non_convergence_honestly(cart, cart_data):
    res = fit_ipopt(cart, cart_data, guess=GUESS, fixed=FIXED, max_iter=1)
    assert res.converged is False
    assert res.reason == "Maximum_Iterations_Exceeded"
    assert res.iterations == 1 and res.status == 5
    assert "converged" not in res.reason.lower()


def test_ipopt_segments_bounds_known_initial_state_and_two_experiments(cart, cart_data):
    # a second record of the same shape (no new simulate compile), with its initial state given
    e2 = idf.synthetic_experiment(
        cart,
        cart.defaults,
        duration=5.0,
        rate=50.0,
        noise=0.0,
        substeps=1,
        q0=(-0.1, 0.5),
        qd0=(0.2, 0.0),
        give_initial_state=True,
    )
    res = fit_ipopt(
        cart,
        [cart_data, e2],
        guess=GUESS,
        fixed=FIXED,
        segments=7,
        bounds={"b": (0.05, 1.0)},
        ipopt_options={"tol": 1e-12},
    )
    assert res.converged, res.reason
    assert res.settings["segments"] == [7, 7]
    assert res.settings["estimate_initial_state"] == [True, False]
    assert res.settings["transforms"]["b"] == "bounded"
    for k in GUESS:
        assert abs(res.params[k] - cart.defaults[k]) <= 1e-6 * cart.defaults[k], (k, res.params[k])
    np.testing.assert_allclose(res.initial_states[1]["q0"], [-0.1, 0.5])
    with pytest.raises(ValueError, match="RK4 only"):
        fit_ipopt(cart, cart_data, guess=GUESS, fixed=FIXED, solver="dopri5")
    with pytest.raises(ValueError, match="unknown parameter"):
        fit_ipopt(cart, cart_data, guess={"m": 1.0}, fixed=FIXED)


def test_ipopt_solver_is_built_once_and_new_data_enter_as_parameters(cart, cart_data, monkeypatch):
    # same structure, other data: a different truth, and a different value of a fixed parameter
    truth = dict(cart.defaults, m1=1.2, k=25.0, g=9.0)
    other = idf.synthetic_experiment(cart, truth, duration=5.0, rate=50.0, noise=0.0, substeps=1)
    fixed = dict(FIXED, g=9.0)
    clear_cache()
    built, translated = [], _count_translations(monkeypatch)
    nlpsol = ca.nlpsol
    monkeypatch.setattr(ca, "nlpsol", lambda *a, **k: built.append(a[0]) or nlpsol(*a, **k))
    first = fit_ipopt(cart, cart_data, guess=GUESS, fixed=FIXED)
    per_model = len(translated)
    assert len(built) == 1 and per_model >= 2  # one solver, one translation of each user function
    second = fit_ipopt(cart, other, guess=GUESS, fixed=fixed)
    assert not first.timings["solver_cached"] and second.timings["solver_cached"]
    assert len(built) == 1 and len(translated) == per_model  # nothing built or translated again
    assert cache_info() == {"models": 1, "solvers": 1}
    fresh = fit_ipopt(cart, other, guess=GUESS, fixed=fixed, cache=False)
    assert not fresh.timings["solver_cached"] and cache_info()["solvers"] == 1
    assert len(built) == 2 and len(translated) == 2 * per_model
    assert first.converged and second.converged and fresh.converged
    for k in GUESS:
        assert abs(first.params[k] - cart.defaults[k]) <= 1e-6 * cart.defaults[k], (k, first.params[k])
        assert abs(second.params[k] - truth[k]) <= 1e-6 * truth[k], (k, second.params[k])
        assert abs(second.params[k] - fresh.params[k]) <= 1e-10 * abs(fresh.params[k])
    assert second.iterations == fresh.iterations


@pytest.mark.skipif(shutil.which("gcc") is None, reason="CasADi's shell compiler needs gcc")
def test_jit_build_files_stay_out_of_the_working_directory(cart, tmp_path, monkeypatch):
    # CasADi writes jit_tmp*.c and tmp_casadi_compiler_shell*.o/.so into the working directory by default
    # (an nlpsol's C even when told another directory); they must land in jaxlag.casadi.jit_directory()
    from jaxlag.casadi import jit_directory, jit_options

    monkeypatch.chdir(tmp_path)
    small = idf.synthetic_experiment(cart, cart.defaults, duration=1.0, rate=20.0, noise=0.0, substeps=1)
    plain = fit_ipopt(cart, small, guess=GUESS, fixed=FIXED, cache=False)
    compiled = fit_ipopt(cart, small, guess=GUESS, fixed=FIXED, cache=False, jit=True)
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.sin(x) * x], jit_options())
    np.testing.assert_allclose(np.asarray(f([1.0, 2.0])).ravel(), np.sin([1.0, 2.0]) * [1.0, 2.0], rtol=1e-14)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    built = sorted(os.listdir(jit_directory()))
    assert any(n.startswith("jit_tmp") and n.endswith(".c") for n in built), built
    assert any(n.startswith("tmp_casadi_compiler_shell") and n.endswith(".so") for n in built), built
    assert plain.converged and compiled.converged, (plain.reason, compiled.reason)
    for k in GUESS:
        assert abs(compiled.params[k] - plain.params[k]) <= 1e-9 * abs(plain.params[k]), k
