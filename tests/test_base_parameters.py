"""Base parameters (identification.base_parameters) against independent references.

* A planar double pendulum written here in standard parameters (first moments, inertias about the joints,
  viscous and smoothed-Coulomb friction): the base set, its names and its regrouping coefficients are the
  textbook ones (``mx1 + l1·m2``, ``I1 + l1²·m2``, ``m1`` does not act; 10 base parameters), the
  unidentifiable directions leave the hand-derived closed-form inverse dynamics unchanged, and a fit to
  noise-free torques of the closed form recovers the closed-form base parameters to 1e-8.
* Pinocchio (``computeJointTorqueRegressor``, ``rnea``) on a spatial two-link URDF loaded by
  ``jaxlag.bodies`` in the standard parametrisation: the number of base parameters is the rank of
  Pinocchio's stacked regressor, our base regressor spans the same columns, and it reproduces RNEA.
* Covariances: Monte-Carlo coverage of the 95 % intervals over 200 noisy data sets (linear least squares).
* The data path through ``equation_error_data`` on a simulated trajectory, and the errors for bad input.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

import identification as idf
import jaxlag
from identification.equation_error import EquationErrorData, equation_error_data

L1, G, EPS = 0.3, 9.81, 0.05
TRUE = dict(
    m1=1.3, mx1=0.25, my1=0.02, I1=0.06, m2=0.6, mx2=0.18, my2=-0.015, I2=0.035, b1=0.04, b2=0.02, cf1=0.08, cf2=0.05
)
FIXED = {"l1": L1, "g": G}
NAMES = ("mx1 + 0.3*m2", "my1", "I1 + 0.09*m2", "mx2", "my2", "I2", "b1", "b2", "cf1", "cf2")


def closed_form_beta(p):
    return np.array(
        [
            p["mx1"] + L1 * p["m2"],
            p["my1"],
            p["I1"] + L1**2 * p["m2"],
            p["mx2"],
            p["my2"],
            p["I2"],
            p["b1"],
            p["b2"],
            p["cf1"],
            p["cf2"],
        ]
    )


def closed_form_tau(q, qd, qdd, p):
    """The inverse dynamics derived by hand: M(q) q̈ + c(q, q̇) + G(q) + b q̇ + cf tanh(q̇/ε), (N, 2)."""
    q1, q2 = q[:, 0], q[:, 1]
    w1, w2 = qd[:, 0], qd[:, 1]
    a = L1 * (p["mx2"] * np.cos(q2) - p["my2"] * np.sin(q2))
    da = -L1 * (p["mx2"] * np.sin(q2) + p["my2"] * np.cos(q2))
    M11 = p["I1"] + p["m2"] * L1**2 + p["I2"] + 2 * a
    M12 = p["I2"] + a
    M22 = p["I2"]
    c1 = 2 * da * w1 * w2 + da * w2**2
    c2 = -da * w1**2
    s1, c1_, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q1 + q2), np.cos(q1 + q2)
    G1 = G * (p["mx1"] * c1_ - p["my1"] * s1 + p["m2"] * L1 * c1_ + p["mx2"] * c12 - p["my2"] * s12)
    G2 = G * (p["mx2"] * c12 - p["my2"] * s12)
    tau1 = M11 * qdd[:, 0] + M12 * qdd[:, 1] + c1 + G1 + p["b1"] * w1 + p["cf1"] * np.tanh(w1 / EPS)
    tau2 = M12 * qdd[:, 0] + M22 * qdd[:, 1] + c2 + G2 + p["b2"] * w2 + p["cf2"] * np.tanh(w2 / EPS)
    return np.stack([tau1, tau2], axis=1)


def _link(jnp, m, mx, my, I, origin, v_origin, theta, omega, g):
    """½ m|v_O|² + m v_O·(ω × c) + ½ I_O ω² and g·(m y_O + (R h)_y) of a planar link in standard parameters."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    hx, hy = c * mx - s * my, s * mx + c * my  # first moment in world axes
    T = 0.5 * m * (v_origin @ v_origin) + omega * (v_origin[1] * hx - v_origin[0] * hy) + 0.5 * I * omega**2
    V = g * (m * origin[1] + hy)
    return T, V


def double_pendulum():
    import jax.numpy as jnp

    def parts(q, qd, p):
        zero = jnp.zeros(2)
        o2 = p["l1"] * jnp.stack([jnp.cos(q[0]), jnp.sin(q[0])])
        v2 = p["l1"] * qd[0] * jnp.stack([-jnp.sin(q[0]), jnp.cos(q[0])])
        T1, V1 = _link(jnp, p["m1"], p["mx1"], p["my1"], p["I1"], zero, zero, q[0], qd[0], p["g"])
        T2, V2 = _link(jnp, p["m2"], p["mx2"], p["my2"], p["I2"], o2, v2, q[0] + q[1], qd[0] + qd[1], p["g"])
        return T1 + T2, V1 + V2

    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: parts(q, qd, p)[0],
        potential=lambda q, p: parts(q, jnp.zeros(2), p)[1],
        dissipation=lambda q, qd, p: 0.5 * p["b1"] * qd[0] ** 2 + 0.5 * p["b2"] * qd[1] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u - jnp.stack([p["cf1"], p["cf2"]]) * jnp.tanh(qd / EPS),
        coordinates=("q1", "q2"),
        inputs=("tau1", "tau2"),
        parameters={**TRUE, **FIXED},
        name="double_pendulum_standard",
    )


@pytest.fixture(scope="module")
def dp():
    return double_pendulum()


@pytest.fixture(scope="module")
def base(dp):
    return idf.base_parameters(dp, fixed=FIXED)


def states(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-3, 3, (n, 2)), rng.uniform(-8, 8, (n, 2))


def record(q, qd, qdd, tau):
    return EquationErrorData(np.arange(len(q)) * 0.01, q, qd, qdd, tau)


# ---------------------------------------------------------------------- the closed-form double pendulum
def test_names_count_and_regrouping_are_the_textbook_ones(base):
    assert base.names == NAMES
    assert base.rank == 10 and base.dependent == ("m1", "m2")
    K = dict(zip(base.dependent, base.K.T, strict=True))
    assert np.all(K["m1"] == 0.0)  # a link on a fixed joint: its mass does not act
    expected = np.zeros(10)
    expected[0], expected[2] = L1, L1**2  # m2 acts as l1 of link 1's first moment and l1² of its inertia
    np.testing.assert_allclose(K["m2"], expected, rtol=1e-12, atol=0.0)
    assert base.unidentifiable[0] == {"m1": 1.0}
    assert base.dependency_residual < 1e-12
    pi = np.array([TRUE[k] for k in base.free])
    np.testing.assert_allclose(base.P @ pi, closed_form_beta(TRUE), rtol=1e-13)
    assert list(base.values(TRUE).values()) == pytest.approx(list(closed_form_beta(TRUE)), rel=1e-13)
    # every unidentifiable direction leaves the hand-derived inverse dynamics unchanged
    q, qd, qdd = states(50, 3)
    tau = closed_form_tau(q, qd, qdd, TRUE)
    for j in range(base.null_space.shape[1]):
        moved = {k: TRUE[k] + 0.7 * base.null_space[i, j] for i, k in enumerate(base.free)}
        np.testing.assert_allclose(closed_form_tau(q, qd, qdd, moved), tau, rtol=1e-12, atol=1e-12)
    assert "do not act: m1" in base.summary()


def test_noise_free_torques_give_the_base_parameters_to_1e_8(base):
    t = np.linspace(0.0, 8.0, 800)
    w = np.array([[0.7, 1.9, 3.1], [1.1, 2.3, 4.3]])
    amp = np.array([[1.2, 0.5, 0.3], [1.5, 0.6, 0.4]])
    q = np.stack([(amp[j] * np.sin(np.outer(t, w[j]) + j)).sum(1) for j in range(2)], axis=1)
    qd = np.stack([(amp[j] * w[j] * np.cos(np.outer(t, w[j]) + j)).sum(1) for j in range(2)], axis=1)
    qdd = np.stack([(-amp[j] * w[j] ** 2 * np.sin(np.outer(t, w[j]) + j)).sum(1) for j in range(2)], axis=1)
    tau = closed_form_tau(q, qd, qdd, TRUE)
    fit = base.fit(EquationErrorData(t, q, qd, qdd, tau))
    beta = closed_form_beta(TRUE)
    assert np.max(np.abs(fit.values - beta) / np.abs(beta)) <= 1e-8
    assert all(1.0 - r2 < 1e-12 for r2 in fit.r2.values())
    np.testing.assert_allclose(fit.predict(EquationErrorData(t, q, qd, qdd, tau)), tau, rtol=0, atol=1e-9)
    # the pivoted choice has the same rank and fits the same torques
    piv = idf.base_parameters(base.system, fixed=FIXED, order="pivoted")
    assert piv.rank == 10
    d2 = EquationErrorData(t, q, qd, qdd, tau)
    np.testing.assert_allclose(piv.fit(d2).predict(d2), tau, rtol=0, atol=1e-9)
    # a priority order keeps the preferred parameter: m2 independent, I1 regrouped into it
    pref = idf.base_parameters(base.system, fixed=FIXED, order=("m2",))
    assert "m2" in pref.independent and "I1" in pref.dependent and pref.rank == 10


def test_intervals_cover_the_truth_95_percent_of_the_time(base):
    q, qd, qdd = states(100, 11)
    tau = closed_form_tau(q, qd, qdd, TRUE)
    sigma = np.array([0.03, 0.01])
    beta = closed_form_beta(TRUE)
    rng = np.random.default_rng(5)
    n_sets = 200
    est, se, cover = [], [], []
    for _ in range(n_sets):
        fit = base.fit(record(q, qd, qdd, tau + sigma * rng.standard_normal(tau.shape)), weights=1.0 / sigma)
        lo = np.array([fit.ci95[k][0] for k in fit.names])
        hi = np.array([fit.ci95[k][1] for k in fit.names])
        cover.append((lo <= beta) & (beta <= hi))
        est.append(fit.values)
        se.append([fit.stderr[k] for k in fit.names])
    cover = np.mean(cover, axis=0)
    lo_b, hi_b = scipy.stats.binom.interval(0.999, n_sets, 0.95)
    assert np.all((cover >= lo_b / n_sets) & (cover <= hi_b / n_sets)), cover
    # the reported standard errors are the spread of the estimates
    ratio = np.std(est, axis=0, ddof=1) / np.mean(se, axis=0)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    assert abs(fit.sigma2 - 1.0) < 0.3  # whitened by the known noise levels
    # weights='auto' estimates those noise levels per joint
    auto = base.fit(record(q, qd, qdd, tau + sigma * rng.standard_normal(tau.shape)), weights="auto")
    np.testing.assert_allclose(1.0 / auto.weights, sigma, rtol=0.25)


def test_rtol_decides_which_weak_directions_count(base):
    q, qd, qdd = states(300, 7)
    qd[:, 0] = qdd[:, 0] / 8.0 + 1e-7 * np.random.default_rng(0).standard_normal(300)  # b1 ≈ a multiple of I1
    data = record(q, qd, qdd, np.zeros((300, 2)))
    tight = idf.base_parameters(base.system, data, fixed=FIXED, rtol=1e-10)
    loose = idf.base_parameters(base.system, data, fixed=FIXED, rtol=1e-4)
    assert tight.rank == 10
    assert loose.rank < 10 and "b1" in loose.dependent


# ---------------------------------------------------------------------- Pinocchio, on a URDF via jaxlag.bodies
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


def test_base_count_is_the_rank_of_pinocchios_regressor():
    import pinocchio as pin  # the test extra's `pin`

    import jaxlag.bodies

    arm = jaxlag.bodies.from_urdf(ARM2, parametrization="standard")
    inertial = [k for k in arm.parameter_names if k.split(".")[0] in ("l1", "l2")]
    assert len(inertial) == 20
    base = idf.base_parameters(arm, free=inertial)
    model = pin.buildModelFromXML(ARM2)
    data = model.createData()
    q, qd, qdd = states(60, 2)
    W = np.vstack([pin.computeJointTorqueRegressor(model, data, q[i], qd[i], qdd[i]) for i in range(60)])
    norms = np.linalg.norm(W, axis=0)
    Ws = W[:, norms > 1e-12 * norms.max()] / norms[norms > 1e-12 * norms.max()]
    S = np.linalg.svd(Ws, compute_uv=False)
    rank_pin = int(np.sum(S > 1e-8 * S[0]))
    assert base.rank == rank_pin == 8
    # our base regressor spans Pinocchio's column space, and reproduces its RNEA
    d = EquationErrorData(np.zeros(60), q, qd, qdd, np.zeros((60, arm.n_inputs)))
    Y, r0 = base.regressor_on(d, inputs=False)
    YB = Y.reshape(120, -1)
    both = np.hstack([Ws, YB / np.linalg.norm(YB, axis=0)])
    S2 = np.linalg.svd(both, compute_uv=False)
    assert int(np.sum(S2 > 1e-8 * S2[0])) == rank_pin
    tau = Y @ np.array(list(base.values(arm.defaults).values())) + r0
    tau_pin = np.array([pin.rnea(model, data, q[i], qd[i], qdd[i]) for i in range(60)])
    assert np.max(np.abs(tau - tau_pin)) <= 1e-10 * np.max(np.abs(tau_pin))


# ---------------------------------------------------------------------- the data path
def test_simulated_experiment_through_equation_error_data(base):
    import jax.numpy as jnp

    dp = base.system
    ts = np.linspace(0.0, 10.0, 5001)
    u = np.stack(
        [jaxlag.multisine(ts, 1.5, freqs=(0.3, 0.8, 1.3, 2.1)), jaxlag.multisine(ts, 0.5, freqs=(0.5, 1.1, 1.7))], 1
    )
    tr = jaxlag.simulate(dp, dp.defaults, jnp.array([0.2, -0.3]), jnp.zeros(2), jnp.asarray(ts), inputs=jnp.asarray(u))
    exp = idf.Experiment(
        t=ts,
        observations={"q1": np.asarray(tr.q[:, 0]), "q2": np.asarray(tr.q[:, 1])},
        inputs={"tau1": u[:, 0], "tau2": u[:, 1]},
    )
    data = equation_error_data(dp, exp, window=7, order=4)  # 14 ms: link 2 spins at up to 29 rad/s
    fit = idf.fit_base_parameters(base, data)
    beta = closed_form_beta(TRUE)
    assert min(fit.r2.values()) > 0.9999
    np.testing.assert_allclose(fit.values[:6], beta[:6], rtol=3e-4)  # inertial: filter error only
    np.testing.assert_allclose(fit.values[6:], beta[6:], rtol=2e-2)  # friction: smoothed at velocity reversals


# ---------------------------------------------------------------------- bad input
def test_nonlinear_parameters_are_named_with_what_to_fix():
    pend = jaxlag.models.damped_pendulum()  # m l² θ̈ + m g l sin θ: products of m and l
    with pytest.raises(ValueError, match=r"not linear in \['m', 'l'\].*m·l.*fixing \['l'\]"):
        idf.base_parameters(pend, fixed={"g": 9.81})
    assert idf.base_parameters(pend, fixed={"g": 9.81, "l": 1.0}).rank == 2


def test_bad_input_is_an_error_that_names_it(dp, base):
    with pytest.raises(ValueError, match="too few samples: 3 samples × 2 coordinates = 6 equations for 12"):
        idf.base_parameters(dp, 3, fixed=FIXED)
    for bad in (0.0, 1.0, -1e-3, "1e-8", True):
        with pytest.raises(ValueError, match="rtol must be a number with 0 < rtol < 1"):
            idf.base_parameters(dp, fixed=FIXED, rtol=bad)
    with pytest.raises(ValueError, match="order must be 'given', 'pivoted'"):
        idf.base_parameters(dp, fixed=FIXED, order="qr")
    with pytest.raises(ValueError, match=r"order names \['l1'\] that are not free"):
        idf.base_parameters(dp, fixed=FIXED, order=("l1",))
    with pytest.raises(ValueError, match=r"\['mass2'\] are not parameters"):
        idf.base_parameters(dp, fixed={**FIXED, "mass2": 1.0})
    with pytest.raises(ValueError, match=r"\['g'\] are both free and fixed"):
        idf.base_parameters(dp, free=("I1", "g"), fixed=FIXED)
    with pytest.raises(TypeError, match="must be an EquationErrorData"):
        idf.base_parameters(dp, np.zeros((10, 2)), fixed=FIXED)
    with pytest.raises(ValueError, match="holonomic constraints"):
        idf.base_parameters(jaxlag.models.four_bar())
    q, qd, qdd = states(40, 1)
    still = record(q, np.zeros_like(qd), qdd, np.zeros((40, 2)))  # no velocity: friction not excited
    with pytest.raises(ValueError, match="do not excite the base parameter"):
        base.fit(still)
    moving = record(q, qd, qdd, closed_form_tau(q, qd, qdd, TRUE))
    with pytest.raises(ValueError, match="weights must be 2 positive finite numbers"):
        base.fit(moving, weights=[1.0, -1.0])
    with pytest.raises(ValueError, match="weights='auto' found residuals exactly zero"):
        base.fit(moving, weights="auto")
    with pytest.raises(ValueError, match="data.q has 1 column"):
        base.fit(EquationErrorData(np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5), np.zeros((5, 2))))
    with pytest.raises(TypeError, match="apply only when a system is given"):
        idf.fit_base_parameters(base, moving, free=("I1",))
