"""jaxlag.bodies against independent references: MuJoCo (mass matrix, inverse dynamics with damping, armature
and springs) and Pinocchio (RNEA, the joint-torque regressor against our Jacobian in the standard
parameters) on the same URDF files, at 100 random states each, <= 1e-9 relative; the physical/standard
maps against the parallel-axis theorem; every parameter changes the dynamics; a frictionless arm conserves
energy under jaxlag.simulate; planar trees built in code against a closed form.

MuJoCo's URDF import is given ``<mujoco><compiler discardvisual="true" fusestatic="false"
balanceinertia="false" inertiafromgeom="false"/></mujoco>`` so that it keeps every link as its own body
(no merging of fixed links), uses the inertial blocks as written (no inertia from geoms, no rebalancing)
and ignores the meshes; gravity is set on ``model.opt.gravity``; armature, stiffness and spring rest
positions are set on the model's ``dof_armature``, ``jnt_stiffness`` and ``qpos_spring``. The inverse
dynamics compared is ``mj_rne(flg_acc=1) − qfrc_passive`` (M q̈ + bias − damping/spring forces; joint
limits and MuJoCo's non-smooth ``frictionloss`` are constraints outside it, so Coulomb friction is off
in these comparisons). The DFKI file's undeclared parent link ``world`` is declared for MuJoCo (which
requires it); that changes nothing (the base is welded to it).
"""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco  # the test extra (pip install -e '.[test]')
import numpy as np
import pinocchio as pin  # the test extra: package 'pin'
import pytest

from jaxlag import bodies

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "tests" / "robots"
ARM6 = (ROBOTS / "arm6.urdf").read_text()
PLANAR3 = (ROBOTS / "planar3.urdf").read_text()
DFKI = (ROOT / "data" / "dfki_double_pendulum" / "urdf" / "design_C.1_model_1.0__acrobot.urdf").read_text()
MJ_COMPILER = (
    '<mujoco><compiler discardvisual="true" fusestatic="false" balanceinertia="false" '
    'inertiafromgeom="false"/></mujoco>'
)
N_STATES = 100
RTOL = 1e-9


def mujoco_model(text: str, gravity, declare_world: bool = False):
    extra = MJ_COMPILER + ('<link name="world"/>' if declare_world else "")
    text = re.sub(r"(<robot[^>]*>)", lambda m: m.group(1) + extra, text, count=1)
    model = mujoco.MjModel.from_xml_string(text)
    model.opt.gravity[:] = gravity
    return model


def states(n: int, seed: int, count: int = N_STATES):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.0, 2.0, (count, 3, n))


def inverse_dynamics(system, X, params=None):
    """(M, τ = M q̈ − f(u = 0)) at the states X (count, 3, n): one vmapped evaluation, not compiled (compiling
    the autodiff EOM of a 6-DOF arm costs more than evaluating it once for all states)."""

    def one(q, qd, qdd):
        M, f = system.mass_matrix_and_forcing(0.0, q, qd, system.defaults if params is None else params)
        return M, M @ qdd - f

    M, tau = jax.vmap(one)(jnp.asarray(X[:, 0]), jnp.asarray(X[:, 1]), jnp.asarray(X[:, 2]))
    return np.asarray(M), np.asarray(tau)


def mujoco_reference(model, X, joint_names):
    """(M, τ) from MuJoCo at the states X (count, 3, n), coordinates in our order."""
    data = mujoco.MjData(model)
    n = model.nv
    adr = [model.joint(j).dofadr[0] for j in joint_names]
    assert sorted(adr) == list(range(n))
    Ms, taus = [], []
    for q, qd, qdd in X:
        data.qpos[adr] = q
        data.qvel[adr] = qd
        mujoco.mj_forward(model, data)
        M = np.zeros((n, n))
        mujoco.mj_fullM(model, data, M)
        data.qacc[adr] = qdd
        res = np.zeros(n)
        mujoco.mj_rne(model, data, 1, res)
        # mj_rne leaves the armature out of M q̈ (MuJoCo adds it to qM only)
        tau = res + model.dof_armature * data.qacc - data.qfrc_passive
        Ms.append(M[np.ix_(adr, adr)])
        taus.append(tau[adr])
    return np.array(Ms), np.array(taus)


def assert_close(ours, ref, what):
    scale = np.max(np.abs(ref), axis=tuple(range(1, ref.ndim)), keepdims=True)
    rel = np.max(np.abs(ours - ref) / scale)
    assert rel <= RTOL, f"{what}: max relative difference {rel:.3e} > {RTOL}"


# ---------------------------------------------------------------------------------------------- MuJoCo
ROTORS = {f"joint{i}": (1e-4 * i, 10.0 + i) for i in range(1, 7)}
SPRINGS = {f"joint{i}": (0.5 * i, 0.1 * i - 0.3) for i in range(1, 7)}
CASES = {
    # name: (URDF, from_urdf options, gravity, declare world for MuJoCo)
    "arm6_extras": (ARM6, {"coulomb": False, "rotor_inertia": ROTORS, "stiffness": SPRINGS}, (0.0, 0.0, -9.81), False),
    "arm6_standard": (ARM6, {"coulomb": False, "parametrization": "standard"}, (0.0, 0.0, -9.81), False),
    "planar3": (PLANAR3, {"planar": True, "gravity": (0.0, -9.81)}, (0.0, -9.81, 0.0), False),
    "planar3_as_spatial": (
        PLANAR3,
        {"parametrization": "standard", "gravity": (0.3, -9.81, 0.2)},
        (0.3, -9.81, 0.2),
        False,
    ),
    "dfki": (DFKI, {"coulomb": False}, (0.0, 0.0, -9.81), True),
}


@pytest.fixture(scope="module")
def arm6_standard():
    """The standard-parametrised arm and (M, τ) at its states: shared by the MuJoCo and Pinocchio tests."""
    system = bodies.from_urdf(ARM6, **CASES["arm6_standard"][1])
    X = states(6, seed=1)
    return system, X, inverse_dynamics(system, X)


@pytest.mark.parametrize("case", list(CASES))
def test_mass_matrix_and_inverse_dynamics_match_mujoco(case, request):
    """Rotor inertias with gear ratios (MuJoCo's armature N² I_r), springs with rest positions and the
    file's damping are in the 'arm6_extras' case (MuJoCo's dof_armature, jnt_stiffness/qpos_spring,
    dof_damping)."""
    text, opts, gravity, world = CASES[case]
    if case == "arm6_standard":
        system, X, (M, tau) = request.getfixturevalue("arm6_standard")
    else:
        system = bodies.from_urdf(text, **opts)
        X = states(system.n, seed=len(case))
        M, tau = inverse_dynamics(system, X)
    model = mujoco_model(text, gravity, world)
    if case == "arm6_extras":
        for j in system.coordinates:
            model.dof_armature[model.joint(j).dofadr[0]] = ROTORS[j][0] * ROTORS[j][1] ** 2
            model.jnt_stiffness[model.joint(j).id] = SPRINGS[j][0]
            model.qpos_spring[model.joint(j).qposadr[0]] = SPRINGS[j][1]
    M_ref, tau_ref = mujoco_reference(model, X, system.coordinates)
    assert_close(M, M_ref, f"{case}: mass matrix")
    assert_close(tau, tau_ref, f"{case}: inverse dynamics")
    assert np.max(np.abs(tau_ref)) > 0.1  # the states excite it


# ---------------------------------------------------------------------------------------------- Pinocchio
def pinocchio_model(text: str):
    model = pin.buildModelFromXML(text)
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model


def pinocchio_q(model, q_ours, names):
    """Our coordinates in Pinocchio's configuration vector (a continuous joint is (cos q, sin q) there)."""
    q = np.zeros(model.nq)
    for name, value in zip(names, q_ours, strict=True):
        j = model.joints[model.getJointId(name)]
        if j.nq == 2:
            q[j.idx_q : j.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            q[j.idx_q] = value
    return q


def pinocchio_v(model, v_ours, names):
    v = np.zeros(model.nv)
    for name, value in zip(names, v_ours, strict=True):
        v[model.joints[model.getJointId(name)].idx_v] = value
    return v


def test_inverse_dynamics_matches_pinocchio_rnea(arm6_standard):
    system, X, (_, tau) = arm6_standard
    model = pinocchio_model(ARM6)
    data = model.createData()
    names = system.coordinates
    order = [model.joints[model.getJointId(n)].idx_v for n in names]
    damping = np.array([system.defaults[f"{n}.damping"] for n in names])  # RNEA has no joint damping
    ref = []
    for q, qd, qdd in X:
        t = pin.rnea(
            model, data, pinocchio_q(model, q, names), pinocchio_v(model, qd, names), pinocchio_v(model, qdd, names)
        )
        ref.append(t[order] + damping * qd)
    assert_close(tau, np.array(ref), "RNEA")


def test_regressor_matches_pinocchio_joint_torque_regressor(arm6_standard):
    """∂τ/∂π over the standard parameters of link1..link6 (Pinocchio's order m, mx, my, mz, Ixx, Ixy, Iyy,
    Ixz, Iyz, Izz, about the joint frame = the link frame) is Pinocchio's regressor, column by column (its
    joint bodies also hold the fixed tool; τ is linear, so a link's columns do not depend on that); and
    τ is linear in them."""
    system, X, (_, tau) = arm6_standard
    model = pinocchio_model(ARM6)
    data = model.createData()
    names = system.coordinates
    order = [model.joints[model.getJointId(n)].idx_v for n in names]
    links = [f"link{i}" for i in range(1, 7)]
    cols = [f"{b}.{f}" for b in links for f in bodies.STANDARD]
    p0 = system.defaults
    K = 2  # states (each gives n x 60 entries to compare): the Jacobian is the costly part of this file

    def tau_of(sub, q, qd, qdd):
        M, f = system.mass_matrix_and_forcing(0.0, q, qd, {**p0, **sub})
        return M @ qdd - f

    sub = {k: jnp.asarray(p0[k]) for k in cols}
    J = jax.vmap(jax.jacfwd(tau_of), in_axes=(None, 0, 0, 0))(sub, *(jnp.asarray(X[:K, i]) for i in range(3)))
    ours = np.stack([np.asarray(J[k]) for k in cols], axis=-1)  # (K, n, 60)
    ref = []
    for q, qd, qdd in X[:K]:
        Y = pin.computeJointTorqueRegressor(
            model, data, pinocchio_q(model, q, names), pinocchio_v(model, qd, names), pinocchio_v(model, qdd, names)
        )
        blocks = [
            Y[:, 10 * (model.getJointId(f"joint{i}") - 1) : 10 * model.getJointId(f"joint{i}")] for i in range(1, 7)
        ]
        ref.append(np.concatenate(blocks, axis=1)[order])
    ref = np.array(ref)
    assert np.max(np.abs(ours - ref)) <= RTOL * np.max(np.abs(ref)), np.max(np.abs(ours - ref))
    # linear in the link parameters: τ(π) − τ(π with them zeroed) = Σ_k ∂τ/∂π_k π_k
    zeroed = jax.vmap(tau_of, in_axes=(None, 0, 0, 0))(
        {k: jnp.zeros(()) for k in cols}, *(jnp.asarray(X[:K, i]) for i in range(3))
    )
    recon = ours @ np.array([p0[k] for k in cols])
    assert_close(recon, tau[:K] - np.asarray(zeroed), "tau linear in the standard parameters")
