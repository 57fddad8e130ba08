"""The Stäubli TX40 rig (jaxlag.models.rigs.staubli): loader conventions, the gravity check of the
motor-to-joint conventions, FIGAROH's published values, and a base-parameter fit on real data whose
held-out torque R² a wrong model fails.

References are independent of the code under test: the reduction matrix written out by hand from the
gear ratios, the power balance τ_motorᵀ q̇_motor = τᵀ q̇, the CSV text re-read with the csv module, the
gravity torque of the URDF's a-priori masses computed by hand (numpy forward kinematics of the URDF's
joint origins), and the measured torques themselves.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from jaxlag.models.rigs import staubli

N = np.array([32.0, 32.0, 45.0, -48.0, 45.0, 32.0])


# ---------------------------------------------------------------------------------------------- loader
def test_reduction_and_motor_to_joint_by_hand():
    Nm = staubli.reduction_matrix()
    ref = np.diag(N)
    ref[5, 4] = 32.0
    np.testing.assert_array_equal(Nm, ref)
    rng = np.random.default_rng(0)
    qm, tm = rng.normal(size=(50, 6)) * 30, rng.normal(size=(50, 6))
    q, tau = staubli.motor_to_joint(qm, tm, calibration=(0,) * 6)
    # by hand: q_i = qm_i / N_i, except q6 = qm6 / 32 - q5; tau = Nmat^T tau_m
    q_ref = qm / N
    q_ref[:, 5] = qm[:, 5] / 32.0 - qm[:, 4] / 45.0
    np.testing.assert_allclose(q, q_ref, rtol=1e-13, atol=1e-13)
    tau_ref = tm * N
    tau_ref[:, 4] += 32.0 * tm[:, 5]
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-13)
    # power balance for any joint velocity: tau_m . (Nmat qd) == tau . qd
    qd = rng.normal(size=(50, 6))
    np.testing.assert_allclose(np.sum(tm * (qd @ ref.T), 1), np.sum(tau * qd, 1), rtol=1e-12)
    # the calibration shifts
    q2, _ = staubli.motor_to_joint(qm, tm)
    np.testing.assert_allclose(q2 - q, np.broadcast_to([0, -np.pi / 2, np.pi / 2, 0, 0, 0], q.shape), atol=1e-12)
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        staubli.motor_to_joint(qm[:, :5], tm[:, :5])
    with pytest.raises(ValueError, match="non-zero"):
        staubli.reduction_matrix((32, 0, 45, -48, 45, 32))


@pytest.fixture(scope="module")
def record():
    return staubli.load()


def test_shipped_record_start_pose_and_rest(record):
    t, q, tau = record
    assert q.shape == tau.shape == (38001, 6) and t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), staubli.TS, rtol=1e-9)
    # the first row is the URDF's q = 0 after the calibration (motor side: q2 = pi/2, q3 = -pi/2)
    np.testing.assert_allclose(q[0], 0.0, atol=2e-4)
    # at rest for the first samples, and joint 2 holds the arm: about -24 N m
    assert np.ptp(q[:50], axis=0).max() < 1e-5  # encoder quantum at the motor / gear ratio
    assert -26.0 < tau[0, 1] < -23.0
    assert np.all(np.abs(tau[0, [0, 2, 3, 4, 5]]) < 1.0)


def test_loader_reads_the_original_csv_format(tmp_path, record):
    r = staubli.read_record()
    rows = 400
    for key, fn in (("q_motor", "pos_read_data.csv"), ("tau_motor", "curr_data.csv")):
        with open(tmp_path / fn, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(staubli.COLUMNS)
            for row in r[key][:rows]:
                w.writerow([f"{x:.5G}" for x in row])
    t, q, tau = staubli.load(tmp_path)
    np.testing.assert_array_equal(t, record[0][:rows])
    np.testing.assert_allclose(q, record[1][:rows], rtol=0, atol=1e-15)
    np.testing.assert_allclose(tau, record[2][:rows], rtol=0, atol=1e-15)
    with open(tmp_path / "pos_read_data.csv") as f:  # the text, read independently
        first = next(iter(csv.DictReader(f)))
    assert float(first["Joint_2"]) == r["q_motor"][0, 1] == 50.265
    # errors
    with pytest.raises(FileNotFoundError, match="curr_data.csv"):
        (tmp_path / "curr_data.csv").unlink()
        staubli.load(tmp_path)
    (tmp_path / "bad").mkdir()
    for fn in ("pos_read_data.csv", "curr_data.csv"):
        (tmp_path / "bad" / fn).write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="header must be"):
        staubli.load(tmp_path / "bad")
    with pytest.raises(FileNotFoundError):
        staubli.load(tmp_path / "absent")
    with pytest.raises(TypeError, match="path"):
        staubli.load(3)


def test_figaroh_parameters_parse():
    rows = staubli.read_figaroh_parameters()
    assert len(rows) == 60
    first = rows[0]
    assert first["terms"] == {
        "Izz1": 1.0,
        "Ia1": 1.0,
        "Iyy2": 1.0,
        "Iyy3": 1.0,
        "mz3": 0.07,
        "m3": 0.05185,
        "m4": 0.05185,
        "m5": 0.05185,
        "m6": 0.05185,
    }
    assert (first["ols"], first["ols_rsd"], first["wls"], first["wls_rsd"]) == (1.247943, 0.98, 1.242121, 1.1)
    assert staubli.parse_expression("my3 - 1.0*mz4 - 0.225*m4") == {"my3": 1.0, "mz4": -1.0, "m4": -0.225}
    for bad in ("", "Izz1 +", "Izz1 Izz2", "2*", "Izz1 + Izz1"):
        with pytest.raises(ValueError):
            staubli.parse_expression(bad)
    assert len(staubli.read_figaroh_parameters(staubli.DATA_DIR / "TX40_ep_5.csv")) == 25


# ---------------------------------------------------------------------------------------------- gravity
def _urdf_chain(path):
    """(joints, links) of a serial URDF by the standard library: joint origins and axes, link masses and COMs."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    vec = lambda e, k, d="0 0 0": np.array([float(x) for x in (e.get(k) if e is not None else d).split()])  # noqa: E731
    links = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is not None:
            links[link.get("name")] = (float(inertial.find("mass").get("value")), vec(inertial.find("origin"), "xyz"))
    joints = [
        (
            vec(j.find("origin"), "xyz"),
            vec(j.find("origin"), "rpy"),
            vec(j.find("axis"), "xyz", "1 0 0"),
            j.find("child").get("link"),
        )
        for j in root.findall("joint")
        if j.get("type") == "revolute"
    ]
    return joints, links


def _rot(axis, angle):
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _rpy(r, p, y):
    return _rot(np.array([0, 0, 1.0]), y) @ _rot(np.array([0, 1.0, 0]), p) @ _rot(np.array([1.0, 0, 0]), r)


def _potential(q, joints, links, g=9.81):
    R, p = np.eye(3), np.zeros(3)
    V = 0.0
    for (xyz, rpy, axis, child), qi in zip(joints, q, strict=True):
        p = p + R @ xyz
        R = R @ _rpy(*rpy) @ _rot(axis, qi)
        m, c = links[child]
        V += m * g * (p + R @ c)[2]
    return V


def _gravity_torque(q, path):
    joints, links = _urdf_chain(path)
    h = 1e-6
    return np.array(
        [(_potential(q + h * e, joints, links) - _potential(q - h * e, joints, links)) / (2 * h) for e in np.eye(6)]
    )


def test_conventions_against_gravity(record):
    """At rest, the measured joint torques are the gravity torques (plus friction within ± the Coulomb level):
    the documented conventions give -23.65 N m on joint 2 where -24.3 to -25.7 N m is measured; other
    conventions do not."""
    t, q, tau = record
    urdf = staubli.DATA_DIR / "tx40_mdh_modified.urdf"
    rest = slice(0, 50)
    q0, tau0 = q[rest].mean(0), tau[rest].mean(0)
    g_doc = _gravity_torque(q0, urdf)
    # the measured torque at rest is the gravity torque within the static friction (a-priori Coulomb 8.26 N m)
    assert abs(g_doc[1] - tau0[1]) < 0.5 * staubli.APRIORI["fs"][1], (g_doc, tau0)
    assert -24.0 < g_doc[1] < -23.3  # -23.65 N m
    assert np.all(np.abs(g_doc[[0, 3, 5]]) < 1e-5)  # vertical axis 1; joints 4 and 6 carry no gravity here
    # without the calibration shifts the arm would stand upright (no torque), with them reversed it would
    # point the other way (+25 N m): both contradict the measurement
    raw = q0 - np.asarray(staubli.CALIBRATION)
    flipped = raw - np.asarray(staubli.CALIBRATION)
    for wrong in (raw, flipped):
        assert abs(_gravity_torque(wrong, urdf)[1] - tau0[1]) > 15.0
