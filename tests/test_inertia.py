"""Physically consistent inertia (identification.inertia) against independent references.

* The maps: θ -> parameters -> θ and parameters -> θ -> parameters round trip to 1e-12 (spatial and planar,
  both conventions); every θ gives a physical body, checked here with NumPy (m > 0, eigenvalues of Ī > 0,
  triangle inequalities of its principal moments); a solid box's θ is its closed form; the Jacobian agrees
  with central finite differences; the delta-method covariance is ``G Σ Gᵀ`` with ``G`` by differences.
* ``consistent``: a spatial URDF arm (``jaxlag.bodies``, physical parametrisation) reparametrised in both
  links has Pinocchio's mass matrix and RNEA at random states.
* A light link with little excitation and noisy torques: the unconstrained (linear) equation-error fit is
  not physical, the log-Cholesky fit of the same data is, and ``to_physical`` reports it with finite errors.
* Bad input gives errors that name the problem.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from identification import inertia
from identification.equation_error import EquationErrorData, fit_equation_error

RNG = np.random.default_rng(20261217)


def rotation(rng):
    Q, R = np.linalg.qr(rng.standard_normal((3, 3)))
    return Q * np.sign(np.diag(R))


def random_body(rng, convention):
    """A physical spatial body: principal second moments s > 0 (so Ī's principal moments s_j + s_k obey the
    triangle inequalities), a random rotation and COM."""
    m = rng.uniform(0.1, 5.0)
    s = m * rng.uniform(0.001, 0.05, 3)
    R = rotation(rng)
    Ibar = R @ np.diag([s[1] + s[2], s[0] + s[2], s[0] + s[1]]) @ R.T
    c = rng.uniform(-0.3, 0.3, 3)
    if convention == "standard":
        Io = Ibar + m * ((c @ c) * np.eye(3) - np.outer(c, c))
        return np.array([m, *(m * c), Io[0, 0], Io[1, 1], Io[2, 2], Io[0, 1], Io[0, 2], Io[1, 2]])
    return np.array([m, *c, Ibar[0, 0], Ibar[1, 1], Ibar[2, 2], Ibar[0, 1], Ibar[0, 2], Ibar[1, 2]])


def random_planar(rng, convention):
    m, c, Ibar = rng.uniform(0.1, 5.0), rng.uniform(-0.3, 0.3, 2), rng.uniform(1e-4, 0.1)
    return np.array([m, *(m * c), Ibar + m * (c @ c)]) if convention == "standard" else np.array([m, *c, Ibar])


def physical_by_numpy(v, convention):
    """m > 0, Ī ≻ 0 and the triangle inequalities, computed here (not by the module)."""
    m = v[0]
    if len(v) == 4:
        c = v[1:3] / m if convention == "standard" else v[1:3]
        Ibar = v[3] - m * (c @ c) if convention == "standard" else v[3]
        return m > 0 and Ibar > 0
    c = v[1:4] / m if convention == "standard" else v[1:4]
    Ixx, Iyy, Izz, Ixy, Ixz, Iyz = v[4:]
    I = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
    Ibar = I - m * ((c @ c) * np.eye(3) - np.outer(c, c)) if convention == "standard" else I
    J = np.linalg.eigvalsh(Ibar)
    return m > 0 and J[0] > 0 and J[2] < J[0] + J[1]


@pytest.mark.parametrize("convention", ["physical", "standard"])
@pytest.mark.parametrize("kind", ["spatial", "planar"])
def test_maps_round_trip_and_every_theta_is_physical(kind, convention):
    make = random_body if kind == "spatial" else random_planar
    size = 10 if kind == "spatial" else 4
    bodies = np.array([make(RNG, convention) for _ in range(40)])
    back = np.asarray(inertia.from_theta(np.array([inertia.to_theta(v, convention) for v in bodies]), convention))
    np.testing.assert_allclose(back, bodies, rtol=1e-12, atol=1e-15)
    wide = RNG.normal(0.0, 1.5, (300, size))  # bodies of size ratios up to ~1e4
    for th, v in zip(wide, np.asarray(inertia.from_theta(wide, convention)), strict=True):
        assert physical_by_numpy(v, convention), (th, v)
        assert inertia.violations(v, convention) == []
    # θ -> values -> θ: unique (positive Cholesky diagonal); machine-like bodies (extents ~0.02-0.4 m)
    loc = [0.0, -2.0, -2.0, -2.0, 0, 0, 0, 0, 0, 0] if size == 10 else [0.0, -2.0, 0, 0]
    spread = [1.0, 0.5, 0.5, 0.5, 0.05, 0.05, 0.05, 0.3, 0.3, 0.3] if size == 10 else [1.0, 0.5, 0.3, 0.3]
    thetas = RNG.normal(loc, spread, (40, size))
    for th, v in zip(thetas, np.asarray(inertia.from_theta(thetas, convention)), strict=True):
        np.testing.assert_allclose(inertia.to_theta(v, convention), th, rtol=1e-12, atol=1e-12)


def test_a_solid_box_has_its_closed_form_theta():
    m, (a, b, c) = 2.5, (0.3, 0.2, 0.1)
    Ibar = m / 12 * np.array([b**2 + c**2, a**2 + c**2, a**2 + b**2])
    th = inertia.to_theta([m, 0.1, -0.2, 0.05, *Ibar, 0.0, 0.0, 0.0])
    # Σ_c / m = diag(a², b², c²) / 12, so U₃ = diag(a, b, c) / √12 and no off-diagonal terms
    expected = [0.5 * np.log(m), *np.log(np.array([a, b, c]) / np.sqrt(12)), 0.0, 0.0, 0.0, 0.1, -0.2, 0.05]
    np.testing.assert_allclose(th, expected, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("convention", ["physical", "standard"])
@pytest.mark.parametrize("size", [10, 4])
def test_jacobian_and_delta_method_against_central_differences(size, convention):
    th = RNG.normal(0.0, 0.7, size)
    h = 1e-6
    E = h * np.eye(size)
    G_fd = (np.asarray(inertia.from_theta(th + E, convention)) - np.asarray(inertia.from_theta(th - E, convention))).T
    G_fd /= 2 * h
    G = inertia.jacobian(th, convention)
    np.testing.assert_allclose(G, G_fd, rtol=1e-7, atol=1e-9 * np.abs(G_fd).max())


def test_to_physical_propagates_a_covariance_by_the_delta_method():
    body = {"m": "m", "mx": "mx", "my": "my", "Izz": "I"}
    pend = jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["I"] * qd[0] ** 2,
        potential=lambda q, p: -9.81 * (p["mx"] * jnp.cos(q[0]) - p["my"] * jnp.sin(q[0])),
        coordinates=("theta",),
        parameters={"m": 1.2, "mx": 0.3, "my": 0.05, "I": 0.2, "k": 0.1},
    )
    lc = inertia.consistent(pend, {"bob": body})
    assert lc.parameter_names == ("bob.lc_alpha", "bob.lc_d", "bob.lc_t1", "bob.lc_t2", "k")
    A = RNG.standard_normal((5, 5))
    cov = 1e-4 * A @ A.T
    est = inertia.to_physical(lc.defaults, lc, covariance=cov)
    th = np.array([lc.defaults[k] for k in lc.parameter_names[:4]])
    h = 1e-6
    G = np.zeros((5, 5))
    G[0, 4] = 1.0  # k passes through, listed first
    E = h * np.eye(4)
    G[1:, :4] = (
        np.asarray(inertia.from_theta(th + E, "standard")) - np.asarray(inertia.from_theta(th - E, "standard"))
    ).T
    G[1:, :4] /= 2 * h
    assert est.free == ("k", "m", "mx", "my", "I")
    np.testing.assert_allclose(est.covariance, G @ cov @ G.T, rtol=1e-7, atol=1e-14)
    assert est.params == pytest.approx(pend.defaults, rel=1e-12)


# ---------------------------------------------------------------------- consistent() on a URDF arm, vs Pinocchio
ARM2 = """<?xml version="1.0"?>
<robot name="arm2">
  <link name="base"/>
  <link name="l1">
    <inertial><origin xyz="0.01 0.02 0.15" rpy="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.03" ixy="0.001" ixz="-0.002" iyy="0.035" iyz="0.0015" izz="0.012"/></inertial>
  </link>
  <link name="l2">
    <inertial><origin xyz="0.2 -0.01 0.03" rpy="0.2 -0.1 0.3"/><mass value="1.5"/>
      <inertia ixx="0.004" ixy="-0.0003" ixz="0.0005" iyy="0.025" iyz="0.0002" izz="0.024"/></inertial>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.02 0.05 0.3" rpy="0.1 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
</robot>
"""


def test_consistent_urdf_arm_has_pinocchios_dynamics():
    import jax
    import pinocchio as pin  # the test extra's `pin`

    import jaxlag.bodies

    arm = jaxlag.bodies.from_urdf(ARM2)  # physical parametrisation: m, com, inertia about the COM
    lc = inertia.consistent(arm, ["l1", "l2"])
    assert lc.parameter_names[:3] == ("l1.lc_alpha", "l1.lc_d1", "l1.lc_d2") and len(lc.parameter_names) == 20
    assert inertia.physical_params(lc, lc.defaults) == pytest.approx(arm.defaults, rel=1e-12, abs=1e-15)

    def md(q, qd, qdd, p):
        M, f = lc.mass_matrix_and_forcing(0.0, q, qd, p, jnp.zeros(2))
        return M, M @ qdd - f

    q, qd, qdd = (RNG.uniform(-2, 2, (20, 2)) for _ in range(3))
    M, tau = jax.jit(jax.vmap(md, in_axes=(0, 0, 0, None)))(q, qd, qdd, lc.defaults)
    model = pin.buildModelFromXML(ARM2)
    data = model.createData()
    for i in range(20):
        np.testing.assert_allclose(M[i], pin.crba(model, data, q[i]), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(tau[i], pin.rnea(model, data, q[i], qd[i], qdd[i]), rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------- a light link, noisy torques
L1, G = 0.3, 9.81
LINK1 = {"mx1": 0.25, "I1": 0.06}
LIGHT = {**LINK1, "m2": 0.03, "mx2": 0.03 * 0.05, "my2": 0.0, "I2": 3e-5 + 0.03 * 0.05**2}  # Ī2 = 3e-5
LINK2 = {"m": "m2", "mx": "mx2", "my": "my2", "Izz": "I2"}


def light_pendulum():
    def T(q, qd, p):
        w1, w12 = qd[0], qd[0] + qd[1]
        return (
            0.5 * p["I1"] * w1**2
            + 0.5 * p["m2"] * L1**2 * w1**2
            + 0.5 * p["I2"] * w12**2
            + L1 * w1 * w12 * (p["mx2"] * jnp.cos(q[1]) - p["my2"] * jnp.sin(q[1]))
        )

    def V(q, p):
        s1, s12, c12 = jnp.sin(q[0]), jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
        return G * (p["mx1"] * s1 + p["m2"] * L1 * s1 + p["mx2"] * s12 + p["my2"] * c12)

    return jaxlag.LagrangianSystem(
        kinetic=T,
        potential=V,
        generalized_forces=lambda t, q, qd, p, u: u,
        coordinates=("q1", "q2"),
        inputs=("tau1", "tau2"),
        parameters=LIGHT,
        name="light_link",
    )


def closed_form_tau(q, qd, qdd, p):
    a = L1 * (p["mx2"] * np.cos(q[:, 1]) - p["my2"] * np.sin(q[:, 1]))
    da = -L1 * (p["mx2"] * np.sin(q[:, 1]) + p["my2"] * np.cos(q[:, 1]))
    M11, M12, M22 = p["I1"] + p["m2"] * L1**2 + p["I2"] + 2 * a, p["I2"] + a, p["I2"]
    s12, c12 = np.sin(q[:, 0] + q[:, 1]), np.cos(q[:, 0] + q[:, 1])
    G2 = G * (p["mx2"] * c12 - p["my2"] * s12)
    G1 = G * (p["mx1"] + p["m2"] * L1) * np.cos(q[:, 0]) + G2
    tau1 = M11 * qdd[:, 0] + M12 * qdd[:, 1] + 2 * da * qd[:, 0] * qd[:, 1] + da * qd[:, 1] ** 2 + G1
    tau2 = M12 * qdd[:, 0] + M22 * qdd[:, 1] - da * qd[:, 0] ** 2 + G2
    return np.stack([tau1, tau2], axis=1)


def test_light_link_estimate_is_physical_where_the_unconstrained_one_is_not():
    sys_ = light_pendulum()
    t = np.linspace(0.0, 2.0, 200)  # small, slow motion: little excitation
    q = np.stack([0.2 * np.sin(2 * t), 0.3 * np.sin(3 * t + 1)], 1)
    qd = np.stack([0.4 * np.cos(2 * t), 0.9 * np.cos(3 * t + 1)], 1)
    qdd = np.stack([-0.8 * np.sin(2 * t), -2.7 * np.sin(3 * t + 1)], 1)
    tau = closed_form_tau(q, qd, qdd, LIGHT) + 0.02 * np.random.default_rng(0).standard_normal((200, 2))
    data = EquationErrorData(t, q, qd, qdd, tau)
    free = ("m2", "mx2", "my2", "I2")
    un = fit_equation_error(sys_, data, fixed=LINK1, positive=())
    assert un.method == "linear"
    v_un = np.array([un.params[k] for k in free])
    assert not physical_by_numpy(v_un, "standard")  # the case is what it claims: Ī2 < 0 unconstrained
    assert inertia.violations(v_un, "standard")
    lc = inertia.consistent(sys_, {"link2": LINK2})
    res = fit_equation_error(lc, data, fixed=LINK1, max_iter=200)
    assert res.method == "lm"
    est = inertia.to_physical(res, lc, data=data)
    v = np.array([est.params[k] for k in free])
    assert physical_by_numpy(v, "standard") and est.bodies["link2"]["physical"]
    # the constrained optimum is no better than the unconstrained least squares, and close to it in cost
    assert un.cost <= res.cost <= 1.01 * un.cost
    assert est.free == free and all(np.isfinite(est.stderr[k]) and est.stderr[k] > 0 for k in free)
    # the estimated mass and first moment are those of the data (the consistent fit moves Ī2 to ≈ 0+)
    assert abs(est.params["m2"] - un.params["m2"]) < 3 * un.stderr["m2"]


def test_output_error_fit_of_a_consistent_system_reports_physical_parameters():
    import identification as idf

    bob = jaxlag.LagrangianSystem(  # a planar body on a pin, standard parameters, viscous damping
        kinetic=lambda q, qd, p: 0.5 * p["I"] * qd[0] ** 2,
        potential=lambda q, p: -9.81 * (p["mx"] * jnp.cos(q[0]) - p["my"] * jnp.sin(q[0])),
        dissipation=lambda q, qd, p: 0.5 * p["b"] * qd[0] ** 2,
        coordinates=("theta",),
        parameters={"m": 0.8, "mx": 0.24, "my": 0.016, "I": 0.09, "b": 0.02},
    )
    lc = inertia.consistent(bob, {"bob": {"m": "m", "mx": "mx", "my": "my", "Izz": "I"}})
    true = lc.defaults
    data = idf.synthetic_experiment(lc, true, duration=6.0, rate=50.0, noise=1e-3, seed=1, q0=[1.2], qd0=[0.0])
    guess = {"bob.lc_d": true["bob.lc_d"] + 0.2, "bob.lc_t1": 0.25, "bob.lc_t2": 0.0}
    res = idf.fit(lc, data, guess=guess, fixed={"bob.lc_alpha": true["bob.lc_alpha"], "b": 0.02}, positive=())
    assert res.converged
    est = inertia.to_physical(res, lc)  # the FitResult's covariance, by the delta method
    assert est.bodies["bob"]["physical"] and est.free == ("m", "mx", "my", "I")
    assert est.stderr["m"] == 0.0  # α fixed: the mass is known
    for k in ("mx", "my", "I"):
        assert abs(est.params[k] - bob.defaults[k]) < 5 * est.stderr[k] + 1e-12, k


# ---------------------------------------------------------------------- bad input
def test_bad_input_is_an_error_that_names_it():
    with pytest.raises(ValueError, match="not a physically consistent body: the mass is not positive"):
        inertia.to_theta([-1.0, 0, 0, 0.1])
    with pytest.raises(ValueError, match="triangle inequality"):
        inertia.to_theta([1.0, 0, 0, 0, 0.1, 0.1, 0.3, 0, 0, 0])
    with pytest.raises(ValueError, match="not positive definite"):
        inertia.to_theta([1.0, 0, 0, 0, -0.1, 0.2, 0.2, 0, 0, 0])
    with pytest.raises(ValueError, match="10 entries .* or 4"):
        inertia.from_theta(np.zeros(6))
    with pytest.raises(ValueError, match="convention must be 'physical' or 'standard'"):
        inertia.jacobian(np.zeros(4), "urdf")
    sys_ = light_pendulum()
    with pytest.raises(ValueError, match="no complete set of inertial parameters 'link2.<role>'"):
        inertia.consistent(sys_, ["link2"])
    with pytest.raises(ValueError, match=r"the roles \['Izz', 'm'\] are none of the sets"):
        inertia.consistent(sys_, {"link2": {"m": "m2", "Izz": "I2"}})
    with pytest.raises(ValueError, match="claimed by bodies 'a' and 'b'"):
        inertia.consistent(sys_, {"a": LINK2, "b": LINK2})
    bad = jaxlag.LagrangianSystem(**_fields(sys_), parameters={**LIGHT, "I2": 1e-5})  # Ī2 < 0
    with pytest.raises(ValueError, match="defaults of body 'link2'.*not physical.*not positive"):
        inertia.consistent(bad, {"link2": LINK2})
    lc = inertia.consistent(sys_, {"link2": LINK2})
    with pytest.raises(ValueError, match="carries no covariance; pass data="):
        inertia.to_physical(_FakeResult(dict(lc.defaults)), lc)
    with pytest.raises(ValueError, match="not made by identification.inertia.consistent"):
        inertia.to_physical(LIGHT, sys_, covariance=np.eye(6))
    with pytest.raises(ValueError, match=r"covariance must be \(6, 6\)"):
        inertia.to_physical(dict(lc.defaults), lc, covariance=np.eye(3))


class _FakeResult:
    """What an EquationErrorResult offers: params, free, fixed, no covariance."""

    def __init__(self, params):
        self.params, self.free, self.fixed = params, tuple(params), {}


def _fields(system):
    keep = ("kinetic", "potential", "generalized_forces", "coordinates", "inputs", "name")
    return {k: getattr(system, k) for k in keep}
