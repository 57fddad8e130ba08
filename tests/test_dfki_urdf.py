"""The DFKI double pendulum read from its authors' URDF (jaxlag.models.rigs.dfki_urdf, via jaxlag.bodies):
the same dynamics as the hand-written model at equal parameter values, what the files say, and a
base-parameter fit on the measured torques that predicts the swing-ups at least as well as the
hand-written model's equation-error fit (the split of examples/dfki_double_pendulum.py).

References: the hand-written jaxlag.models.dfki_double_pendulum (itself checked term by term against the
rig's published M, C, G in tests/test_real_rigs.py), the closed-form mass matrix of the rig's model, and
the measured torques.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
from identification.equation_error import equation_error_data, fit_equation_error, predict_inputs, r2_score
from jaxlag.models.rigs import dfki
from jaxlag.models.rigs import dfki_urdf as du

EXCITATION = ("20230629-143339", "20230629-143524", "20230629-143601", "20230629-143704", "20230629-144115")
SWING_UP = ("20230629-154220", "20230629-154548")


@pytest.fixture(scope="module")
def systems():
    return du.dfki_urdf(), dfki.dfki_double_pendulum()


def _dynamics(system):
    @jax.jit
    def f(q, qd, qdd, p):
        M, f0 = system.mass_matrix_and_forcing(0.0, q, qd, p, jnp.zeros(2))
        return M, M @ qdd - f0

    return jax.vmap(f, in_axes=(0, 0, 0, None))


def test_urdf_equals_the_hand_written_model_at_equal_parameters(systems):
    urdf, hand = systems
    rng = np.random.default_rng(1)
    n = 100
    q, qd, qdd = rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-3, 3, (n, 2)), rng.uniform(-10, 10, (n, 2))
    for name in ("model_1.0", "model_2.0"):
        ph = dfki.PUBLISHED[name]
        pu = du.from_hand_parameters(ph, urdf)
        Mu, tu = _dynamics(urdf)(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd), pu)
        Mh, th = _dynamics(hand)(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd), ph)
        np.testing.assert_allclose(Mu, Mh, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(tu, th, rtol=1e-11, atol=1e-12)  # incl. gravity, rotors and friction
        # gravity torque alone (q̇ = q̈ = 0, friction off) against the closed form of the rig's G(q)
        p0 = {**pu, "Joint1.coulomb": 0.0, "Joint2.coulomb": 0.0}
        _, g = _dynamics(urdf)(jnp.asarray(q), jnp.zeros((n, 2)), jnp.zeros((n, 2)), p0)
        G1 = 9.81 * (ph["m1"] * ph["r1"] + ph["m2"] * ph["l1"]) * np.sin(q[:, 0]) + 9.81 * ph["m2"] * ph["r2"] * np.sin(
            q.sum(1)
        )
        np.testing.assert_allclose(g[:, 0], G1, rtol=1e-11, atol=1e-12)
        # the mass matrix against the rig's closed form (M11 += gr² Ir + Ir, M12 −= gr Ir, M22 += gr² Ir)
        c2, gr, Ir = np.cos(q[:, 1]), 6.0, ph["Ir"]
        a = ph["m2"] * ph["l1"] * ph["r2"]
        M11 = ph["I1"] + ph["I2"] + ph["m2"] * ph["l1"] ** 2 + 2 * a * c2 + gr**2 * Ir + Ir
        np.testing.assert_allclose(Mu[:, 0, 0], M11, rtol=1e-12)
        np.testing.assert_allclose(Mu[:, 0, 1], ph["I2"] + a * c2 - gr * Ir, rtol=1e-12)
        np.testing.assert_allclose(Mu[:, 1, 1], ph["I2"] + gr**2 * Ir, rtol=1e-12)


def test_what_the_urdf_files_say(systems):
    urdf, hand = systems
    ref = dfki.PUBLISHED["model_1.0"]
    d = urdf.defaults
    # the inertial numbers are model_1.0's: masses, COM distances, and I1, I2 in the about-COM slot
    assert d["Link1.m"] == ref["m1"] and d["Link2.m"] == ref["m2"]
    assert math.isclose(d["Link1.mz"], -ref["m1"] * ref["r1"], rel_tol=1e-12)
    # read as URDF prescribes, Ixx about the joint = I (about the COM) + m r²: not model_1.0's I1 about the joint
    assert math.isclose(d["Link1.Ixx"], ref["I1"] + ref["m1"] * ref["r1"] ** 2, rel_tol=1e-12)
    assert math.isclose(d["Link2.Ixx"], ref["I2"] + ref["m2"] * ref["r2"] ** 2, rel_tol=1e-9)
    assert d["Link1.Ixx"] / ref["I1"] > 1.6 and d["Link2.Ixx"] / ref["I2"] > 1.7
    # acrobot and pendubot (model 1.1) give the same dynamics: both joints carry a torque input here
    pend = du.dfki_urdf(du.urdf_path("1.1", "pendubot"))
    assert pend.inputs == urdf.inputs == ("tau_Joint1", "tau_Joint2") and pend.defaults == urdf.defaults
    # model 1.0's files carry model_1.0's friction; 1.1's are zero (this module's own parameters replace them)
    from jaxlag.bodies import read_urdf

    j10 = {j.name: j for j in read_urdf(du.urdf_path("1.0")).joints}
    j11 = {j.name: j for j in read_urdf(du.urdf_path("1.1")).joints}
    assert (j10["Joint1"].damping, j10["Joint1"].coulomb) == (ref["b1"], ref["cf1"])
    assert (j11["Joint2"].damping, j11["Joint2"].coulomb) == (0.0, 0.0)
    # the -3.1416 roll: the file's link 2 is turned by RPY_OFFSET; with the file's COM (on link 2's z axis)
    # the dynamics at (q1, q2) are the exactly-flipped model's at q2 + RPY_OFFSET
    assert abs(du.RPY_OFFSET + 7.35e-6) < 1e-8
    q = jnp.array([0.4, 1.1])
    pu = {**d, "Joint1.coulomb": 0.0, "Joint2.coulomb": 0.0}
    g = urdf.forcing(0.0, q, jnp.zeros(2), pu)
    p_exact = du.from_hand_parameters({**ref, "I1": d["Link1.Ixx"], "I2": d["Link2.Ixx"], "cf1": 0, "cf2": 0}, urdf)
    p_exact = {**p_exact, "Joint1.damping": d["Joint1.damping"], "Joint2.damping": d["Joint2.damping"]}
    g_exact = urdf.forcing(0.0, q + jnp.array([0.0, du.RPY_OFFSET]), jnp.zeros(2), p_exact)
    np.testing.assert_allclose(g, g_exact, rtol=1e-10)
    # visible: link 2's gravity torque m2 g r2 sin(q1 + q2) moves by its derivative times the offset
    dg = float(g[1] - urdf.forcing(0.0, q, jnp.zeros(2), p_exact)[1])
    slope = -9.81 * d["Link2.m"] * ref["r2"] * math.cos(float(q.sum()))
    np.testing.assert_allclose(dg, slope * du.RPY_OFFSET, rtol=1e-3)


def _data(system, run):
    d = dfki.load_run(run)
    q = np.stack([d["pos_meas1"], d["pos_meas2"]], axis=1)
    u = np.stack([d["tau_meas1"], d["tau_meas2"]], axis=1)
    return equation_error_data(system, t=d["time"], q=q, u=u, window=121, order=4)


def test_base_parameter_fit_predicts_the_swing_ups_as_well_as_the_hand_written_model(systems):
    urdf, hand = systems
    data = {r: _data(urdf, r) for r in (*EXCITATION, *SWING_UP)}
    fixed = {k: 0.0 for k in urdf.parameter_names if k.startswith("Weight.")}
    base = idf.base_parameters(urdf, free=[k for k in urdf.parameter_names if k not in fixed], fixed=fixed)
    # 6 inertial (Ixx, my, mz of link 1 with link 2's mass regrouped; of link 2), 1 rotor regrouped into
    # link 1's Ixx and 1 on its own, 2 damping, 2 Coulomb
    assert base.rank == 11, base.names
    assert base.names == (
        "Link1.my",
        "Link1.mz - 0.2*Link2.m",
        "Link1.Ixx + 0.04*Link2.m + 36*Joint1.rotor_inertia",
        "Link2.my",
        "Link2.mz",
        "Link2.Ixx",
        "Joint1.damping",
        "Joint1.coulomb",
        "Joint2.damping",
        "Joint2.coulomb",
        "Joint2.rotor_inertia",
    ), base.names
    fit = base.fit([data[r] for r in EXCITATION])
    # the hand-written model's equation-error fit (as in examples/dfki_double_pendulum.py)
    free = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")
    ref = dfki.PUBLISHED["model_2.0"]
    ee = fit_equation_error(
        hand,
        [data[r] for r in EXCITATION],
        guess={k: ref[k] for k in free},
        fixed={k: v for k, v in ref.items() if k not in free},
        positive=(),
    )
    r2_urdf = np.array([r2_score(data[r].info["u_raw"], fit.predict(data[r])) for r in SWING_UP])
    r2_hand = np.array([r2_score(data[r].info["u_raw"], predict_inputs(hand, ee.params, data[r])) for r in SWING_UP])
    # equal within 0.015 per joint and run (measured: 0.874/0.941, 0.877/0.940 against 0.885/0.946,
    # 0.871/0.933), equal on average
    assert np.all(r2_urdf > r2_hand - 0.015), (r2_urdf, r2_hand)
    assert r2_urdf.mean() > r2_hand.mean() - 0.005, (r2_urdf, r2_hand)
    assert np.all(r2_urdf > 0.85), r2_urdf
    # the hand-written model's identified base parameters are the URDF fit's, within a few standard errors
    # where both models have them (first moments along the links, link 2's inertia, rotor, friction): within 2 %
    bh = dfki.base_parameters(ee.params)
    pairs = (
        ("Link2.mz", "m2*r2", 1),
        ("Link2.Ixx", "I2", 1),
        ("Link1.mz - 0.2*Link2.m", "m1*r1+m2*l1", -1),
        ("Joint2.rotor_inertia", "Ir", 1),
        ("Joint2.damping", "b2", 1),
        ("Joint1.coulomb", "cf1", 1),
        ("Joint2.coulomb", "cf2", 1),
    )
    for ours, theirs, sign in pairs:
        assert abs(fit.params[ours] - sign * bh[theirs]) < 0.02 * abs(bh[theirs]), (ours, fit.params[ours], bh[theirs])
    # link 1's combination holds the rotors as the hand-written I1 + m2 l1² + (gr² + 1) Ir
    lead = "Link1.Ixx + 0.04*Link2.m + 36*Joint1.rotor_inertia"
    assert abs(fit.params[lead] - (bh["I1+m2*l1^2"] + 37 * bh["Ir"])) < 0.02 * fit.params[lead]
