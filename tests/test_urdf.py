"""URDF import/export of jaxlag.bodies and trees built in code, against closed forms.

* Round trip: read → write (into the template, or from scratch) → read gives an equal system (``==``: same
  tree, options and defaults bit for bit), with and without the joint extras URDF has no field for;
  identified values written into a copy come back (to 1e-12 through the standard parametrisation).
* Bad input: every unsupported or malformed thing raises ValueError/TypeError naming it.
* Closed forms: a planar two-link arm built in code (mass matrix, gravity, a point force at the tip by
  virtual work), a mimic joint, the smoothed Coulomb friction and the torque offset.
* The physical/standard maps against the parallel-axis theorem written with NumPy.
* Every parameter changes the dynamics (planar chain with every extra, both parametrisations).
* A frictionless arm (springs and rotors included) conserves energy under jaxlag.simulate.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from jaxlag import bodies

ROOT = Path(__file__).resolve().parents[1]
ARM6 = (ROOT / "tests" / "robots" / "arm6.urdf").read_text()
PLANAR3 = (ROOT / "tests" / "robots" / "planar3.urdf").read_text()
DFKI_DIR = ROOT / "data" / "dfki_double_pendulum" / "urdf"


# ---------------------------------------------------------------------------------------------- round trip
ROUND_TRIPS = {
    "arm6": (ARM6, {}),
    "arm6_standard_extras": (
        ARM6,
        {
            "parametrization": "standard",
            "rotor_inertia": {"joint1": (1e-4, 50.0), "joint5": 2e-5},
            "stiffness": {"joint2": (3.0, 0.25)},
            "offset": ["joint3"],
        },
    ),
    "planar3": (PLANAR3, {"planar": True}),
    **{f"dfki_{p.stem}": (p.read_text(), {}) for p in sorted(DFKI_DIR.glob("*.urdf"))},
}


@pytest.mark.parametrize("case", list(ROUND_TRIPS))
def test_read_write_read_gives_an_equal_system(case):
    text, opts = ROUND_TRIPS[case]
    first = bodies.from_urdf(text, **opts)
    keep = {k: v for k, v in opts.items() if k in ("parametrization", "planar")}  # extras are in the file now
    again = bodies.from_urdf(bodies.to_urdf(first, template=text), **keep)
    assert again == first and hash(again) == hash(first)
    assert again.defaults == first.defaults
    fresh = bodies.from_urdf(bodies.to_urdf(first), **keep)  # written from the tree alone
    assert fresh == first


def test_identified_values_are_written_back():
    sys = bodies.from_urdf(ARM6, parametrization="standard", rotor_inertia=["joint2"])
    rng = np.random.default_rng(3)
    new = {k: v * (1.0 + 0.1 * rng.standard_normal()) for k, v in sys.defaults.items()}
    text = bodies.to_urdf(sys, new, ARM6)
    back = bodies.from_urdf(text, parametrization="standard")
    assert back.parameter_names == sys.parameter_names
    for k, v in new.items():
        assert back.defaults[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    # only the values changed: the template's other content is still there
    assert text.count("<limit") == ARM6.count("<limit") and 'name="tool_mount"' in text


def test_to_urdf_path_and_partial_params(tmp_path):
    sys = bodies.from_urdf(PLANAR3, planar=True)
    out = tmp_path / "p.urdf"
    text = bodies.to_urdf(sys, {"b.m": 1.25, "elbow.damping": 0.5}, PLANAR3, path=out)
    assert out.read_text() == text
    back = bodies.from_urdf(out, planar=True)
    assert back.defaults == {**sys.defaults, "b.m": 1.25, "elbow.damping": 0.5}


# ---------------------------------------------------------------------------------------------- bad input
def _robot(body: str) -> str:
    return f'<robot name="r"><link name="base"/><link name="a"/><link name="b"/>{body}</robot>'


def _joint(name, parent, child, type_="revolute", extra=""):
    return f'<joint name="{name}" type="{type_}"><parent link="{parent}"/><child link="{child}"/>{extra}</joint>'


BAD = {
    "floating": (_robot(_joint("j", "base", "a", "floating") + _joint("k", "a", "b")), "floating"),
    "planar joint": (_robot(_joint("j", "base", "a", "planar") + _joint("k", "a", "b")), "planar"),
    "closed loop": (
        _robot(_joint("j", "base", "a") + _joint("k", "a", "b") + _joint("l", "base", "b")),
        "closed loop: body 'b' is the child of joints",
    ),
    "two roots": (_robot(_joint("j", "base", "a")), r"exactly one root .*'b'"),
    "unknown child": (_robot(_joint("j", "base", "a") + _joint("k", "a", "c")), "child 'c', which is not among"),
    "bad number": (_robot(_joint("j", "base", "a", extra='<origin xyz="0 x 0"/>') + _joint("k", "a", "b")), "xyz"),
    "short vector": (_robot(_joint("j", "base", "a", extra='<axis xyz="0 1"/>') + _joint("k", "a", "b")), "axis"),
    "zero axis": (
        _robot(_joint("j", "base", "a", extra='<axis xyz="0 0 0"/>') + _joint("k", "a", "b")),
        "axis is zero",
    ),
    "no parent": (
        '<robot name="r"><link name="a"/><joint name="j" type="fixed"><child link="a"/></joint></robot>',
        "needs <parent",
    ),
    "no type": (_robot('<joint name="j"><parent link="base"/><child link="a"/></joint>'), "has no type"),
    "mimic unknown": (
        _robot(_joint("j", "base", "a") + _joint("k", "a", "b", extra='<mimic joint="zz"/>')),
        "mimics 'zz', which is not a joint",
    ),
    "not a robot": ("<model/>", "root element is <model>"),
    "not xml": ("<robot", "not well-formed"),
    "extras of unknown joint": (
        _robot(_joint("j", "base", "a") + _joint("k", "a", "b") + '<jaxlag><joint_extras name="q"/></jaxlag>'),
        r"names joints \['q'\]",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_urdf_is_a_clear_error(case):
    text, match = BAD[case]
    with pytest.raises(ValueError, match=match):
        bodies.from_urdf(text)


def test_bad_options_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        bodies.from_urdf(tmp_path / "missing.urdf")
    with pytest.raises(TypeError, match="path or XML text"):
        bodies.from_urdf(3.0)
    with pytest.raises(ValueError, match="fixed_base=False"):
        bodies.from_urdf(ARM6, fixed_base=False)
    with pytest.raises(ValueError, match=r"names \['tool_mount'\], which are not movable joints"):
        bodies.from_urdf(ARM6, damping=["tool_mount"])
    with pytest.raises(ValueError, match="parametrization must be"):
        bodies.from_urdf(ARM6, parametrization="pinocchio")
    with pytest.raises(ValueError, match="a planar tree needs .* turned about z only"):
        bodies.from_urdf(ARM6, planar=True)
    with pytest.raises(ValueError, match=r"actuated joints \['tool_mount'\] are not coordinates"):
        bodies.from_urdf(ARM6, actuated=["tool_mount"])
    with pytest.raises(ValueError, match="does not move"):
        bodies.from_urdf(ARM6, point_forces={"push": ("base_link", (0.0, 0.0, 0.0))})
    with pytest.raises(ValueError, match="coulomb_smoothing must be > 0"):
        bodies.from_urdf(ARM6, coulomb_smoothing=0.0)
    with pytest.raises(ValueError, match="was not made by jaxlag.bodies"):
        bodies.to_urdf(jaxlag.models.cart_pendulum())
    with pytest.raises(ValueError, match="no parameters of"):
        bodies.to_urdf(bodies.from_urdf(ARM6), {"link1.mass": 1.0})


# ---------------------------------------------------------------------------------------------- closed forms
L1, M1, M2, C1, C2, I1, I2, G = 0.7, 1.3, 0.8, 0.3, 0.25, 0.04, 0.02, 9.81


def two_link(**joint2):
    """Planar two-link arm, gravity −y; link i's COM at c_i along its x axis, inertia I_i about the COM."""
    return bodies.Tree(
        [bodies.Body("l1", M1, (C1, 0.0), I1), bodies.Body("l2", M2, (C2, 0.0), I2)],
        [
            bodies.Joint("q1", "world", "l1", "revolute", (0.0, 0.0), 0.0),
            bodies.Joint("q2", "l1", "l2", "revolute", (L1, 0.0), 0.0, **joint2),
        ],
        name="two_link",
    )


def test_planar_two_link_matches_the_textbook_closed_form():
    sys = two_link().system(point_forces={"tip": ("l2", (0.5, 0.0))}, gravity=(0.0, -G))
    rng = np.random.default_rng(5)
    X = rng.uniform(-2, 2, (4, 3, 2))
    U = np.concatenate([np.tile([0.3, -0.2], (4, 1)), X[:, 2]], axis=1)
    MF = jax.vmap(lambda q, qd, u: sys.mass_matrix_and_forcing(0.0, q, qd, sys.defaults, u))
    Ms, fs = (np.asarray(a) for a in MF(jnp.asarray(X[:, 0]), jnp.asarray(X[:, 1]), jnp.asarray(U)))
    for (q, qd, F), u, Mo, f in zip(X, U, Ms, fs, strict=True):
        c2 = np.cos(q[1])
        M = np.array(
            [
                [I1 + I2 + M1 * C1**2 + M2 * (L1**2 + C2**2 + 2 * L1 * C2 * c2), I2 + M2 * (C2**2 + L1 * C2 * c2)],
                [I2 + M2 * (C2**2 + L1 * C2 * c2), I2 + M2 * C2**2],
            ]
        )
        h = M2 * L1 * C2 * np.sin(q[1])
        cor = np.array([h * (2 * qd[0] * qd[1] + qd[1] ** 2), -h * qd[0] ** 2])
        s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
        grav = -G * np.array(
            [(M1 * C1 + M2 * L1) * np.cos(q[0]) + M2 * C2 * np.cos(q[0] + q[1]), M2 * C2 * np.cos(q[0] + q[1])]
        )
        # tip at r = L1 (cos q1, sin q1) + 0.5 (cos(q1+q2), sin(q1+q2)); Q = Jᵀ F
        J = np.array(
            [
                [-L1 * s1 - 0.5 * s12, -0.5 * s12],
                [L1 * np.cos(q[0]) + 0.5 * np.cos(q[0] + q[1]), 0.5 * np.cos(q[0] + q[1])],
            ]
        )
        np.testing.assert_allclose(Mo, M, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(f, cor + grav + u[:2] + J.T @ F, rtol=1e-12, atol=1e-13)
    assert sys.inputs == ("tau_q1", "tau_q2", "tip.fx", "tip.fy")


def test_mimic_coulomb_offset_and_rotor_on_parent_match_closed_forms():
    """q2 = 2 q1 + 0.1 (mimic): one coordinate; T, V written by hand with θ2 = 3 q1 + 0.1 absolute. The
    mimic joint's smoothed Coulomb friction c·tanh(w/ε) and offset act through the multiplier 2; a rotor on
    link 1 driving joint 2 (on_parent) spins at N·2q̇1 + q̇1."""
    tree = two_link(mimic=("q1", 2.0, 0.1), coulomb=0.4, offset=0.05, rotor_inertia=1e-3, gear_ratio=-6.0)
    sys = tree.system(rotor_model="on_parent", coulomb_smoothing=0.02, gravity=(0.0, -G))
    assert sys.coordinates == ("q1",) and sys.inputs == ("tau_q1",)
    Q0 = np.array([0.3, -1.1, 2.0])
    QD0 = np.array([0.7, -0.2, 0.01])
    MF = jax.vmap(lambda q, qd: sys.mass_matrix_and_forcing(0.0, q[None], qd[None], sys.defaults, jnp.array([0.7])))
    Ms, fs = (np.asarray(a) for a in MF(jnp.asarray(Q0), jnp.asarray(QD0)))
    for q, qd, Mo, f in zip(Q0, QD0, Ms, fs, strict=True):
        th2 = 3 * q + 0.1
        M = (
            I1
            + M1 * C1**2
            + I2 * 9
            + M2 * (L1**2 + 9 * C2**2 + 6 * L1 * C2 * np.cos(2 * q + 0.1))
            + 1e-3 * (-12 + 1) ** 2
        )
        dM = M2 * (-12 * L1 * C2 * np.sin(2 * q + 0.1))  # dM/dq
        dV = G * ((M1 * C1 + M2 * L1) * np.cos(q) + 3 * M2 * C2 * np.cos(th2))
        w2 = 2 * qd
        Q = 2 * (-0.4 * np.tanh(w2 / 0.02) - 0.05)
        f_ref = -0.5 * dM * qd**2 - dV + Q + 0.7
        assert float(Mo[0, 0]) == pytest.approx(M, rel=1e-13)
        assert float(f[0]) == pytest.approx(f_ref, rel=1e-12)


def test_standard_and_physical_maps_follow_the_parallel_axis_theorem():
    rng = np.random.default_rng(8)
    m = 1.7
    c = rng.standard_normal(3) * 0.2
    A = rng.standard_normal((3, 3)) * 0.1
    Ic = A @ A.T + 0.01 * np.eye(3)
    phys = {"b.m": m, "b.com_x": c[0], "b.com_y": c[1], "b.com_z": c[2], "j.damping": 0.2}
    phys.update({f"b.I{a}": Ic["xyz".index(a[0]), "xyz".index(a[1])] for a in ("xx", "xy", "xz", "yy", "yz", "zz")})
    std = bodies.physical_to_standard(phys)
    Io = Ic + m * (c @ c * np.eye(3) - np.outer(c, c))
    assert list(std) == [f"b.{f}" for f in bodies.STANDARD] + ["j.damping"]
    np.testing.assert_allclose([std["b.mx"], std["b.my"], std["b.mz"]], m * c, rtol=1e-14)
    for f in ("xx", "xy", "xz", "yy", "yz", "zz"):
        assert std[f"b.I{f}"] == pytest.approx(Io["xyz".index(f[0]), "xyz".index(f[1])], rel=1e-13)
    back = bodies.standard_to_physical(std)
    assert list(back) == [f"b.{f}" for f in bodies.PHYSICAL] + ["j.damping"]
    for k, v in phys.items():
        assert back[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    # massless body: c = 0, I_C = I_O; traced values work too (jit)
    zero = bodies.standard_to_physical({"z.m": 0.0, "z.mx": 0.0, "z.my": 0.0, "z.Izz": 0.3})
    assert zero == {"z.m": 0.0, "z.com_x": 0.0, "z.com_y": 0.0, "z.Izz": 0.3}
    jitted = jax.jit(bodies.physical_to_standard)({k: jnp.asarray(v) for k, v in phys.items()})
    assert float(jitted["b.Ixy"]) == pytest.approx(std["b.Ixy"], rel=1e-14)


# ---------------------------------------------------------------------------------------------- every parameter
@pytest.mark.parametrize("parametrization", ["physical", "standard"])
def test_every_parameter_changes_the_dynamics(parametrization):
    sys = bodies.from_urdf(
        PLANAR3,
        planar=True,
        parametrization=parametrization,
        damping=True,
        coulomb=True,
        rotor_inertia={"shoulder": (2e-3, 5.0), "elbow": (1e-3, -3.0), "wrist": 5e-4},
        stiffness={"elbow": (1.5, 0.2)},
        offset=["wrist"],
        rotor_model="on_parent",
        gravity=(0.0, -9.81),
    )
    assert len(sys.parameter_names) == 12 + 3 + 3 + 3 + 1 + 1
    rng = np.random.default_rng(2)
    X = jnp.asarray(rng.uniform(-2, 2, (3, 3, 3)))

    def tau(p, q, qd, qdd):
        M, f = sys.mass_matrix_and_forcing(0.0, q, qd, p)
        return M @ qdd - f

    J = jax.vmap(jax.jacfwd(tau), in_axes=(None, 0, 0, 0))(
        {k: jnp.asarray(v) for k, v in sys.defaults.items()}, X[:, 0], X[:, 1], X[:, 2]
    )
    dead = [k for k in sys.parameter_names if float(jnp.max(jnp.abs(J[k]))) < 1e-8]
    # the first link turns about the fixed world origin, where its frame sits: in the standard parameters
    # its mass multiplies the (zero) velocity and the (constant) height of that origin, and nothing else
    assert dead == ([] if parametrization == "physical" else ["a.m"]), f"parameters that change nothing: {dead}"


# ---------------------------------------------------------------------------------------------- energy
def test_frictionless_arm_conserves_energy_under_simulate():
    sys = bodies.from_urdf(
        PLANAR3,
        planar=True,
        damping=False,
        rotor_inertia={"elbow": (1e-3, 4.0)},
        stiffness={"wrist": (0.8, 0.3)},
        rotor_model="on_parent",
        gravity=(0.0, -9.81),
    )
    assert sys.dissipation is None
    ts = jnp.linspace(0.0, 1.0, 201)
    q0, qd0 = jnp.array([0.4, -0.8, 1.2]), jnp.array([0.5, 0.0, -1.0])
    traj = jaxlag.simulate(sys, sys.defaults, q0, qd0, ts, solver=jaxlag.RK4(substeps=4))
    assert traj.message == "successful"
    E = jax.vmap(lambda q, qd: sys.energy(q, qd, sys.defaults))(traj.q, traj.qd)
    swing = float(jnp.max(jnp.abs(traj.q - q0[None, :])))
    assert swing > 0.5  # it moves
    assert float(jnp.max(jnp.abs(E - E[0]))) <= 1e-8 * float(jnp.abs(E[0]) + 1.0)
