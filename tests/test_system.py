"""LagrangianSystem against the hand-derived cart-pendulum closed form, and definition checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from jaxlag import LagrangianSystem, PointForce

N_SAMPLES = 200


@pytest.fixture(scope="module")
def samples():
    """Random states, non-zero inputs and random parameter sets (all six parameters varied, b > 0)."""
    rng = np.random.default_rng(20240601)
    n = N_SAMPLES
    q = np.stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-np.pi, np.pi, n)], axis=1)
    qd = np.stack([rng.uniform(-2.0, 2.0, n), rng.uniform(-4.0, 4.0, n)], axis=1)
    u = rng.uniform(0.5, 5.0, (n, 2)) * rng.choice([-1.0, 1.0], (n, 2))
    p = {
        "m1": rng.uniform(0.3, 3.0, n),
        "m2": rng.uniform(0.1, 2.0, n),
        "k": rng.uniform(1.0, 60.0, n),
        "b": rng.uniform(0.05, 2.0, n),
        "l": rng.uniform(0.2, 2.0, n),
        "g": rng.uniform(1.0, 20.0, n),
    }
    t = rng.uniform(0.0, 10.0, n)
    assert np.all(np.abs(u) >= 0.5) and np.all(p["b"] > 0)
    return t, q, qd, p, u


@pytest.fixture(scope="module")
def batched(cart, samples):
    """All methods at all samples: one vmapped, jitted program (one compile for the module)."""

    def one(t, q, qd, p, u):
        return {
            "acc": cart.accelerations(t, q, qd, p, u),
            "Q": cart.generalized_forces_at(t, q, qd, p, u),
            "M": cart.mass_matrix(q, qd, p),
            "f": cart.forcing(t, q, qd, p, u),
            "E": cart.energy(q, qd, p),
        }

    out = jax.jit(jax.vmap(one))(*samples)
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def single(cart):
    """Unbatched methods, jitted once for the module."""
    return {"acc": jax.jit(cart.accelerations), "Q": jax.jit(cart.generalized_forces_at)}


def _rel_rows(a, ref):
    """Per-sample error relative to the norm of the reference row."""
    a, ref = np.asarray(a), np.asarray(ref)
    return np.linalg.norm((a - ref).reshape(len(ref), -1), axis=1) / np.linalg.norm(ref.reshape(len(ref), -1), axis=1)


def test_parameter_names_and_defaults(cart):
    assert cart.parameter_names == ("m1", "m2", "k", "b", "l", "g")
    assert cart.defaults == {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}
    assert cart.coordinates == ("x", "theta") and cart.inputs == ("F1", "F2")
    assert cart.n == 2 and cart.n_inputs == 2


def test_accelerations_match_closed_form(cart, closed_form, samples, batched):
    t, q, qd, p, u = samples
    acc = batched["acc"]
    ref = closed_form.accelerations(q, qd, p, u)
    assert acc.shape == (N_SAMPLES, 2)
    err = _rel_rows(acc, ref)
    assert err.max() <= 1e-12, f"worst relative error {err.max():.3e} at sample {err.argmax()}"


def test_forcing_matches_closed_form(closed_form, samples, batched):
    t, q, qd, p, u = samples
    f = batched["f"]
    err = _rel_rows(f, closed_form.forcing(q, qd, p, u))
    assert err.max() <= 1e-12, f"worst relative error {err.max():.3e}"


def test_generalized_forces_are_virtual_work(closed_form, samples, batched):
    """Q_x = F1 − b ẋ + F2 and Q_θ = F2 l cos θ, to the last couple of ulps (only the summation order differs)."""
    t, q, qd, p, u = samples
    Q = batched["Q"]
    ref = closed_form.generalized_forces(q, qd, p, u)
    scale_x = np.abs(u[:, 0]) + np.abs(p["b"] * qd[:, 0]) + np.abs(u[:, 1])
    assert np.all(np.abs(Q[:, 0] - ref[:, 0]) <= 4 * np.finfo(float).eps * scale_x)
    assert np.all(np.abs(Q[:, 1] - ref[:, 1]) <= 2 * np.finfo(float).eps * np.abs(ref[:, 1]))


def test_generalized_forces_each_input_alone(cart, single):
    """F1 only enters Q_x; F2 enters both; with ẋ = 0 the dashpot is silent."""
    p = cart.defaults
    q = jnp.array([0.3, 0.7])
    qd = jnp.array([0.0, 1.5])
    Q1 = np.asarray(single["Q"](0.0, q, qd, p, jnp.array([2.0, 0.0])))
    Q2 = np.asarray(single["Q"](0.0, q, qd, p, jnp.array([0.0, 2.0])))
    np.testing.assert_allclose(Q1, [2.0, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Q2, [2.0, 2.0 * 0.8 * np.cos(0.7)], rtol=1e-15, atol=0)


def test_mass_matrix_matches_closed_form(closed_form, samples, batched):
    t, q, qd, p, u = samples
    M = batched["M"]
    ref = closed_form.mass_matrix(q, p)
    np.testing.assert_allclose(M, ref, rtol=1e-14, atol=1e-15 * np.abs(ref).max())
    # symmetric up to roundoff (forward-over-reverse Hessian entries are computed separately)
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=0, atol=4 * np.finfo(float).eps * np.abs(M).max())


def test_energy_is_T_plus_V(closed_form, samples, batched):
    t, q, qd, p, u = samples
    E = batched["E"]
    ref = closed_form.energy(q, qd, p)
    scale = np.abs(ref) + 1e-300
    assert np.max(np.abs(E - ref) / scale) <= 1e-13


def test_unbatched_call_equals_closed_form(closed_form, single):
    """The unbatched path (no vmap) with Python-float parameters."""
    p = {"m1": 1.7, "m2": 0.35, "k": 12.0, "b": 0.6, "l": 1.3, "g": 9.0}
    q, qd, u = np.array([0.4, -2.1]), np.array([-0.7, 2.2]), np.array([1.5, -0.8])
    a = np.asarray(single["acc"](0.3, jnp.asarray(q), jnp.asarray(qd), p, jnp.asarray(u)))
    ref = closed_form.accelerations(q, qd, p, u)
    assert np.linalg.norm(a - ref) <= 1e-12 * np.linalg.norm(ref)


# ---------------------------------------------------------------------------------------------- params matter
def _generic_point(system):
    n, m = system.n, system.n_inputs
    q = jnp.asarray([0.37, -0.61, 0.52, -0.23, 0.71, -0.45, 0.15][:n])
    qd = jnp.asarray([0.83, 1.27, -0.45, 0.62, -1.1, 0.34, 0.9][:n])
    u = jnp.asarray([0.9, -1.4, 0.6, -0.8, 1.1, -0.5, 0.7][:m])
    return q, qd, u


@pytest.mark.parametrize("model", sorted(jaxlag.models.REGISTRY))
def test_every_parameter_and_input_changes_accelerations(model):
    """Perturbing any declared parameter by 10% (or any input by 0.5) changes q̈ at a generic state."""
    system = jaxlag.models.REGISTRY[model]()
    assert system.parameter_names, model
    assert set(system.parameter_names) == set(system.defaults)
    acc = jax.jit(system.accelerations)
    q, qd, u = _generic_point(system)
    p0 = system.defaults
    a0 = np.asarray(acc(0.0, q, qd, p0, u))
    assert np.all(np.isfinite(a0)) and np.linalg.norm(a0) > 0
    dead = {}
    for name in system.parameter_names:
        bumped = 1.1 * p0[name] if p0[name] != 0 else 0.1 * max(abs(v) for v in p0.values())  # zero default
        a1 = np.asarray(acc(0.0, q, qd, {**p0, name: bumped}, u))
        rel = np.linalg.norm(a1 - a0) / np.linalg.norm(a0)
        if not rel > 1e-6:
            dead[name] = rel
    for j, name in enumerate(system.inputs):
        a1 = np.asarray(acc(0.0, q, qd, p0, u.at[j].add(0.5)))
        rel = np.linalg.norm(a1 - a0) / np.linalg.norm(a0)
        if not rel > 1e-6:
            dead[name] = rel
    assert not dead, f"{model}: perturbing these leaves q̈ unchanged (relative change): {dead}"


# ---------------------------------------------------------------------------------------------- bad definitions
def test_kinetic_returning_vector_raises():
    with pytest.raises(ValueError, match=r"kinetic") as exc:
        LagrangianSystem(
            kinetic=lambda q, qd, p: 0.5 * p["m"] * qd**2,
            potential=lambda q, p: 0.5 * p["k"] * q @ q,
            coordinates=("a", "b"),
        )
    assert "(2,)" in str(exc.value) and "scalar" in str(exc.value)


def test_potential_returning_vector_raises():
    with pytest.raises(ValueError, match=r"potential") as exc:
        LagrangianSystem(
            kinetic=lambda q, qd, p: 0.5 * qd @ qd, potential=lambda q, p: p["k"] * q**2, coordinates=("a", "b", "c")
        )
    assert "(3,)" in str(exc.value)


def test_lagrangian_returning_vector_raises():
    with pytest.raises(ValueError, match=r"lagrangian") as exc:
        LagrangianSystem(lagrangian=lambda q, qd, p: qd * q, coordinates=("a", "b"))
    assert "(2,)" in str(exc.value)


def test_point_force_dimension_mismatch_raises():
    force = PointForce(
        point=lambda q, p: jnp.stack([q[0], q[1]]),
        force=lambda t, q, qd, p, u: jnp.stack([u[0], 0.0 * u[0], 0.0 * u[0]]),
        name="bad push",
    )
    with pytest.raises(ValueError, match=r"forces\[0\]") as exc:
        LagrangianSystem(kinetic=lambda q, qd, p: 0.5 * qd @ qd, forces=(force,), coordinates=("a", "b"), inputs=("F",))
    msg = str(exc.value)
    assert "(2,)" in msg and "(3,)" in msg and "bad push" in msg


def test_generalized_forces_wrong_length_raises():
    with pytest.raises(ValueError, match=r"generalized_forces") as exc:
        LagrangianSystem(
            kinetic=lambda q, qd, p: 0.5 * qd @ qd,
            generalized_forces=lambda t, q, qd, p, u: jnp.concatenate([u, u]),
            coordinates=("a", "b", "c"),
            inputs=("u1", "u2"),
        )
    msg = str(exc.value)
    assert "(3,)" in msg and "(4,)" in msg


def test_forces_must_be_point_forces():
    with pytest.raises(TypeError, match="PointForce"):
        LagrangianSystem(kinetic=lambda q, qd, p: 0.5 * qd @ qd, forces=(lambda q: q,), coordinates=("a",))


def test_undeclared_parameter_read_raises():
    with pytest.raises(KeyError, match="stiffness"):
        LagrangianSystem(
            kinetic=lambda q, qd, p: 0.5 * p["m"] * qd @ qd,
            potential=lambda q, p: 0.5 * p["stiffness"] * q @ q,
            coordinates=("a",),
            parameters={"m": 1.0},
        )


def test_check_params_names_missing_and_unknown_names_also_on_traced_values():
    """One check for every public function that takes params: missing and unknown names, listed with
    the valid ones; the keys alone are read, so traced values are checked too; other pytrees pass."""
    from jaxlag.system import ParameterError, check_param_names

    sys_ = LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd @ qd, potential=lambda q, p: 0.5 * p["k"] * q @ q, coordinates=("a",)
    )  # names by tracing
    sys_.check_params({"m": 1.0, "k": 2.0})
    with pytest.raises(ParameterError) as exc:
        sys_.check_params({"m": 1.0, "kk": 2.0}, "my_function")
    assert str(exc.value) == (
        "my_function: LagrangianSystem: params lack ['k'] and have unknown name(s) ['kk']; "
        "the system's parameters are ['m', 'k']"
    )
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, KeyError)
    with pytest.raises(ValueError, match=r"^LagrangianSystem: params have unknown name\(s\) \['c'\]"):
        sys_.check_params({"m": 1.0, "k": 2.0, "c": 0.0})

    def traced(p):
        sys_.check_params(p)
        return p["m"]

    jax.jit(traced)({"m": 1.0, "k": 2.0})
    with pytest.raises(ValueError, match=r"lack \['k'\]"):
        jax.jit(traced)({"m": 1.0})
    sys_.check_params(jnp.array([1.0, 2.0]))  # not a mapping: not checked (any pytree works)
    with pytest.raises(ValueError, match=r"^vector: params lack \['b'\]"):
        check_param_names({"a": 1.0}, ("a", "b"), "vector")


def test_parameter_names_found_by_tracing():
    sys_ = LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd @ qd,
        potential=lambda q, p: 0.5 * p["k"] * q @ q,
        dissipation=lambda q, qd, p: 0.5 * p["c"] * qd @ qd,
        coordinates=("a",),
    )
    assert sys_.parameter_names == ("m", "k", "c")
    a = jax.jit(sys_.accelerations)(0.0, jnp.array([0.5]), jnp.array([2.0]), {"m": 2.0, "k": 3.0, "c": 0.5})
    np.testing.assert_allclose(np.asarray(a), [(-3.0 * 0.5 - 0.5 * 2.0) / 2.0], rtol=1e-15)
