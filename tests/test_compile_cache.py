"""Stable compile caches (issue 16, deliverable 5): equal systems share compiled programs.

A :class:`jaxlag.LagrangianSystem` is a static argument of every compiled program, so its ``==``/``hash``
decide reuse. Two systems built from the same definitions compare equal by content (code, defaults,
closure values and the globals their functions read; see "Equality and compiled programs" in
``jaxlag/system.py``), so a second ``cart_pendulum()`` or a re-run notebook cell (an ``exec`` of the same
source, which makes new function objects) reuses the programs, and anything that could change the numbers
makes a different system, re-checked when a global is rebound or an array changed in place.

Compilations are counted, not timed: the entries of ``jaxlag.simulate``'s jitted program
(``_simulate_jit._cache_size()``) and ``identification._program.compile_count()`` for the fits. Each test
uses its own sample count so that its first call compiles whatever ran before it in the session. The
numbers are checked against closed forms (a harmonic oscillator ``x(t) = cos ωt``) and the true parameters
of the data, never against another run of the code.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification._program import compile_count
from jaxlag.simulate import _simulate_jit

jax.config.update("jax_enable_x64", True)


def _added(run):
    """(result of run(), number of programs ``jaxlag.simulate`` compiled for it)."""
    before = _simulate_jit._cache_size()
    out = run()
    return out, _simulate_jit._cache_size() - before


def _oscillator_end(system, n, T=1.0):
    """x(T) of ``system`` (an oscillator with m = 1) from x = 1, v = 0, by RK4 on ``n`` samples."""
    ts = jnp.linspace(0.0, T, n)
    traj = jaxlag.simulate(
        system, system.defaults, jnp.array([1.0]), jnp.array([0.0]), ts, solver=jaxlag.RK4(substeps=4)
    )
    return float(traj.q[-1, 0])


# RK4 with h = 1/(4·(n-1)) at ω ≤ 3 (ωh ≤ 0.02): the global error is ~1e-9.
TOL = 1e-7


def _exec(source, namespace=None):
    """Run ``source`` as a notebook cell does (new function objects each time) and return its namespace."""
    ns = {} if namespace is None else namespace
    exec(compile(source, "<notebook cell>", "exec"), ns)
    return ns


CELL = """
import jax.numpy as jnp
import numpy as np
import jaxlag

G = 9.81

def arm(q, p):
    return p["l"] * jnp.stack([jnp.sin(q[0]), -jnp.cos(q[0])])

def power(x, k):  # a recursive helper: the content key follows it through its own global name
    return 1.0 if k == 0 else x * power(x, k - 1)

def kinetic(q, qd, p):
    return 0.5 * p["m"] * p["l"] ** 2 * power(qd[0], 2)

def potential(q, p):
    return p["m"] * G * arm(q, p)[1]

system = jaxlag.LagrangianSystem(
    kinetic=kinetic,
    potential=potential,
    dissipation=lambda q, qd, p: 0.5 * p["b"] * qd[0] ** 2,
    forces=(jaxlag.PointForce(point=arm, force=lambda t, q, qd, p, u: jnp.stack([u[0], 0.0 * u[0]])),),
    coordinates=("theta",),
    inputs=("F",),
    parameters={"m": 1.0, "l": 0.5, "b": 0.0},
    units={"m": "kg", "l": "m", "b": "N m s", "theta": "rad", "F": "N"},
    name="arm",
    metadata={"q0": (0.1,), "table": np.linspace(0.0, 1.0, 5)},
)
"""

OSCILLATOR_DEFS = """
import jaxlag

K = 4.0

def potential(q, p):
    return 0.5 * K * q[0] ** 2
"""

OSCILLATOR_BUILD = """
system = jaxlag.LagrangianSystem(
    kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2, potential=potential, coordinates=("x",),
    parameters={"m": 1.0},
)
"""


# ---------------------------------------------------------------------------------------------- the models
def test_two_cart_pendulums_compile_simulate_once():
    a, b = jaxlag.models.cart_pendulum(), jaxlag.models.cart_pendulum()
    assert a is not b and a.forces[0].point is not b.forces[0].point  # new lambdas in every call
    assert a == b and hash(a) == hash(b)
    ts = jnp.linspace(0.0, 1.0, 37)
    run = lambda s: jaxlag.simulate(s, s.defaults, jnp.array([0.05, 0.2]), jnp.zeros(2), ts)  # noqa: E731
    ta, n_a = _added(lambda: run(a))
    tb, n_b = _added(lambda: run(b))
    assert (n_a, n_b) == (1, 0)
    np.testing.assert_array_equal(np.asarray(ta.q), np.asarray(tb.q))
    # and a system with other defaults is another system (its defaults are user-visible)
    assert jaxlag.models.cart_pendulum(l=1.0) != a


def test_two_cart_pendulums_compile_the_fit_once():
    truth = jaxlag.models.cart_pendulum().defaults
    guess, fixed = {"m1": 1.2, "m2": 0.6, "k": 18.0, "b": 0.4}, {"l": 0.8, "g": 9.81}
    results, compiles = [], []
    for _ in range(2):
        system = jaxlag.models.cart_pendulum()  # rebuilt, as a re-run cell does
        data = idf.synthetic_experiment(system, truth, duration=2.32, rate=25.0)  # 59 samples: a shape of its own
        before = compile_count()
        results.append(idf.fit(system, data, guess=guess, fixed=fixed))
        compiles.append(compile_count() - before)
    assert compiles == [1, 0]
    for res in results:  # noise-free data: the truth is the optimum
        assert res.converged
        for k in guess:
            assert abs(res.params[k] / truth[k] - 1.0) < 1e-6, (k, res.params[k])


@pytest.mark.parametrize("name", sorted(jaxlag.models.REGISTRY))
def test_every_model_built_twice_is_equal(name):
    factory = jaxlag.models.REGISTRY[name]
    a, b = factory(), factory()
    assert a == b and hash(a) == hash(b)
    first = a.parameter_names[0]
    other = factory(**{first: a.defaults[first] * 1.5 + 1.0})
    assert other != a and other.defaults != a.defaults


def test_model_options_that_change_the_equations_make_other_systems():
    assert jaxlag.models.multiarm(2) == jaxlag.models.multiarm(n_arms=2)
    assert jaxlag.models.multiarm(2) != jaxlag.models.multiarm(3)
    # coulomb_slope is a closure value of the friction function (and in the metadata)
    a, b = jaxlag.models.dfki_double_pendulum(), jaxlag.models.dfki_double_pendulum(coulomb_slope=5.0)
    assert a.defaults == b.defaults and a != b


def test_ipopt_model_cache_shared_by_equal_systems():
    from identification.ipopt import _model_for

    a, b = jaxlag.models.duffing(), jaxlag.models.duffing()
    model_a, _ = _model_for(a)
    model_b, cached = _model_for(b)
    assert cached and model_b is model_a


# ---------------------------------------------------------------------------------------------- notebook re-runs
@pytest.mark.parametrize("namespace", ["fresh", "same"])
def test_rerun_cell_does_not_recompile(namespace):
    """The same cell run twice, in a new namespace or (as a notebook does) in the same one."""
    if namespace == "fresh":
        a, b = _exec(CELL)["system"], _exec(CELL)["system"]
    else:  # every global of the cell is rebound to a new object; the first run's system follows them
        ns = _exec(CELL)
        a = ns["system"]
        _exec(CELL, ns)
        b = ns["system"]
    assert b.kinetic is not a.kinetic and b.forces[0].point is not a.forces[0].point
    assert a == b and hash(a) == hash(b)
    ts = jnp.linspace(0.0, 1.0, 71 if namespace == "fresh" else 73)  # the two cases share programs too
    run = lambda s: jaxlag.simulate(s, s.defaults, jnp.array([0.3]), jnp.array([0.0]), ts)  # noqa: E731
    _, n_a = _added(lambda: run(a))
    tb, n_b = _added(lambda: run(b))
    assert (n_a, n_b) == (1, 0)
    # the program is right for b: a pendulum θ'' = -(g/l) sin θ, against scipy
    from scipy.integrate import solve_ivp

    ref = solve_ivp(
        lambda t, y: [y[1], -9.81 / 0.5 * np.sin(y[0])], (0.0, 1.0), [0.3, 0.0], rtol=1e-12, atol=1e-12, t_eval=ts
    )
    np.testing.assert_allclose(np.asarray(tb.q[:, 0]), ref.y[0], atol=2e-6)


def test_rerun_cell_with_an_edit_is_another_system():
    a = _exec(CELL)["system"]
    assert _exec(CELL.replace("G = 9.81", "G = 9.80"))["system"] != a  # a global's value
    assert _exec(CELL.replace('0.5 * p["b"]', '0.25 * p["b"]'))["system"] != a  # a constant in a lambda
    assert _exec(CELL.replace('name="arm"', 'name="arm2"'))["system"] != a
    assert _exec(CELL.replace('"N m s"', '"N s"'))["system"] != a  # units
    assert _exec(CELL.replace("linspace(0.0, 1.0, 5)", "linspace(0.0, 1.0, 6)"))["system"] != a  # metadata array
    assert _exec(CELL.replace("x * power(x, k - 1)", "x * power(x, k - 1) * 1.0"))["system"] != a  # a helper's code
    assert _exec(CELL.replace('"b": 0.0', '"b": -0.0'))["system"] != a  # 0.0 and -0.0 are different values


# ---------------------------------------------------------------------------------------------- closures and globals
def _closure_oscillator(k):
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * k * q[0] ** 2,
        coordinates=("x",),
        parameters={"m": 1.0},
    )


def test_closure_over_another_constant_is_another_system_and_compiles():
    a, a2, b = _closure_oscillator(4.0), _closure_oscillator(4.0), _closure_oscillator(9.0)
    assert a == a2 and a != b
    assert _closure_oscillator(0.0) != _closure_oscillator(-0.0)
    xa, n_a = _added(lambda: _oscillator_end(a, 43))
    _, n_a2 = _added(lambda: _oscillator_end(a2, 43))
    xb, n_b = _added(lambda: _oscillator_end(b, 43))
    assert (n_a, n_a2, n_b) == (1, 0, 1)
    assert abs(xa - np.cos(2.0)) < TOL and abs(xb - np.cos(3.0)) < TOL


def test_rebinding_a_global_makes_the_old_system_unusable_never_stale():
    """The rule: a system is fixed when it is built. A global its functions read, rebound to a different
    value, makes the old system's hash (so every compiled call) raise, naming the global, instead of
    running a program traced with the old value; a system built again compiles for the new value; binding
    an equal value back makes the old system usable again, with its first program."""
    ns = _exec(OSCILLATOR_DEFS + OSCILLATOR_BUILD)
    system = ns["system"]
    h4 = hash(system)
    x4, n4 = _added(lambda: _oscillator_end(system, 47))
    ns["K"] = 9.0
    with pytest.raises(ValueError, match="the global 'K' read by potential was rebound"):
        hash(system)
    with pytest.raises(ValueError, match="build the system again"):
        _oscillator_end(system, 47)
    rebuilt = _exec(OSCILLATOR_BUILD, ns)["system"]
    assert rebuilt != system and system != rebuilt and system == system
    x9, n9 = _added(lambda: _oscillator_end(rebuilt, 47))
    ns["K"] = float("4.0")  # another object with the old value
    assert hash(system) == h4
    x4b, n4b = _added(lambda: _oscillator_end(system, 47))
    assert (n4, n9, n4b) == (1, 1, 0)
    assert abs(x4 - np.cos(2.0)) < TOL and abs(x9 - np.cos(3.0)) < TOL and x4b == x4
    with pytest.raises(ValueError, match="'K'"):  # and now the system built for K = 9 is the stale one
        _oscillator_end(rebuilt, 47)


def _build_oscillator(potential):
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=potential,
        coordinates=("x",),
        parameters={"m": 1.0},
    )


def test_replacing_a_function_default_is_seen():
    ns = _exec("def potential(q, p, k=4.0):\n    return 0.5 * k * q[0] ** 2\n")
    system = _build_oscillator(ns["potential"])
    x4, n4 = _added(lambda: _oscillator_end(system, 53))
    ns["potential"].__defaults__ = (9.0,)
    with pytest.raises(ValueError, match="__defaults__"):
        _oscillator_end(system, 53)
    x9, n9 = _added(lambda: _oscillator_end(_build_oscillator(ns["potential"]), 53))
    assert (n4, n9) == (1, 1)
    assert abs(x4 - np.cos(2.0)) < TOL and abs(x9 - np.cos(3.0)) < TOL


def test_rebinding_a_closure_variable_is_seen():
    def make():
        k = 4.0

        def potential(q, p):
            return 0.5 * k * q[0] ** 2

        def set_k(value):
            nonlocal k
            k = value

        return potential, set_k

    potential, set_k = make()
    system = _build_oscillator(potential)
    assert system == _build_oscillator(potential)
    set_k(9.0)
    with pytest.raises(ValueError, match="the closure variable 'k' of .*potential was rebound"):
        hash(system)
    x9, n9 = _added(lambda: _oscillator_end(_build_oscillator(potential), 53))
    assert n9 == 1 and abs(x9 - np.cos(3.0)) < TOL


def test_array_changed_in_place_is_seen():
    stiffness = np.array([4.0])

    def potential(q, p):
        return 0.5 * stiffness[0] * q[0] ** 2

    system = _build_oscillator(potential)
    x4, n4 = _added(lambda: _oscillator_end(system, 59))
    stiffness[0] = 9.0
    with pytest.raises(ValueError, match=r"an array of shape \(1,\) that .*potential refers to was changed in place"):
        _oscillator_end(system, 59)
    x9, n9 = _added(lambda: _oscillator_end(_build_oscillator(potential), 59))
    assert (n4, n9) == (1, 1)
    assert abs(x4 - np.cos(2.0)) < TOL and abs(x9 - np.cos(3.0)) < TOL


def test_lists_are_read_when_the_system_is_built():
    """The documented limit: a list's contents are keyed when the system is built, not re-checked, so a
    trace counter (a list the function appends to) does not force a new program on every call, and a
    list changed in place takes effect in the systems built after the change."""
    traces = []

    def counted(q, p):
        traces.append(1)
        return 0.5 * 4.0 * q[0] ** 2

    kinetic = lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2  # noqa: E731
    system = jaxlag.LagrangianSystem(kinetic=kinetic, potential=counted, coordinates=("x",), parameters={"m": 1.0})
    x, n_first = _added(lambda: _oscillator_end(system, 61))
    traced = len(traces)
    _, n_again = _added(lambda: _oscillator_end(system, 61, T=2.0))  # new values, the same program
    assert (n_first, n_again) == (1, 0) and len(traces) == traced
    assert abs(x - np.cos(2.0)) < TOL

    coefficients = [4.0]

    def potential(q, p):
        return 0.5 * coefficients[0] * q[0] ** 2

    build = lambda: jaxlag.LagrangianSystem(  # noqa: E731
        kinetic=kinetic, potential=potential, coordinates=("x",), parameters={"m": 1.0}
    )
    before = build()
    assert before == build()
    x4, n4 = _added(lambda: _oscillator_end(before, 61))
    coefficients[0] = 9.0
    after = build()
    assert after != before
    x9, n9 = _added(lambda: _oscillator_end(after, 61))
    assert (n4, n9) == (1, 1)
    assert abs(x4 - np.cos(2.0)) < TOL and abs(x9 - np.cos(3.0)) < TOL


def test_a_global_the_function_assigns_is_not_compared_by_value():
    """A trace counter kept in a global the function itself assigns (``global n; n += 1``)."""
    ns = _exec(
        "import jaxlag\nN = 0\n"
        "def kinetic(q, qd, p):\n    global N\n    N += 1\n    return 0.5 * p['m'] * qd[0] ** 2\n"
        "system = jaxlag.LagrangianSystem(kinetic=kinetic, potential=lambda q, p: 2.0 * q[0] ** 2,"
        " coordinates=('x',), parameters={'m': 1.0})\n"
    )
    system = ns["system"]
    x, n_first = _added(lambda: _oscillator_end(system, 67))
    traced = ns["N"]
    _, n_second = _added(lambda: _oscillator_end(system, 67, T=2.0))
    assert (n_first, n_second) == (1, 0) and ns["N"] == traced
    assert abs(x - np.cos(2.0)) < TOL


# ---------------------------------------------------------------------------------------------- the parts
def test_point_forces_equal_by_content():
    point = lambda q, p: jnp.stack([q[0], 0.0 * q[0]])  # noqa: E731
    force = lambda t, q, qd, p, u: jnp.stack([u[0], 0.0 * u[0]])  # noqa: E731
    a = jaxlag.PointForce(point, force, "F")
    assert a == jaxlag.PointForce(point, force, "F") and hash(a) == hash(jaxlag.PointForce(point, force, "F"))
    assert a != jaxlag.PointForce(point, force, "G")
    assert a != jaxlag.PointForce(point, lambda t, q, qd, p, u: jnp.stack([u[0], 1.0 * u[0]]), "F")
    assert a != "F"


def test_parameters_units_metadata_are_read_only_copies():
    params = {"m": 1.0, "k": 4.0}
    system = jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        coordinates=("x",),
        parameters=params,
        units={"m": "kg"},
        metadata={"q0": (1.0,), "A": np.eye(2)},
    )
    params["k"] = 9.0  # the caller's dict is not the system's
    assert system.defaults == {"m": 1.0, "k": 4.0}
    for mapping in (system.parameters, system.units, system.metadata):
        with pytest.raises(TypeError, match="read-only"):
            mapping["x"] = 1.0
        with pytest.raises(TypeError, match="read-only"):
            mapping.update(x=1.0)
        assert isinstance(mapping, dict)
    assert json.loads(json.dumps(system.units)) == {"m": "kg"}
    changed = dataclasses.replace(system, metadata={**system.metadata, "q0": (2.0,)})
    assert changed != system and changed.metadata["q0"] == (2.0,)
    same = dataclasses.replace(system, metadata={"q0": (1.0,), "A": np.eye(2)})  # arrays by value
    assert same == system and hash(same) == hash(system)
