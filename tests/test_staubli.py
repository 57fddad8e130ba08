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

import jax.numpy as jnp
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


# ---------------------------------------------------------------------------------------------- identification
# An independent regressor: Newton-Euler in NumPy on the URDF's joint origins (every TX40 axis is z), in the
# standard parameters per link (m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz about the link frame's origin),
# plus FIGAROH's drive columns (Ia, fv, fs, off per joint; Iam6, fvm6, fsm6). The jaxlag model is compared
# with it through its energies (cheap to evaluate; its equations of motion come from them by autodiff).
_SYM = [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)]  # Ixx, Ixy, Iyy, Ixz, Iyz, Izz
_Z = np.array([0.0, 0.0, 1.0])


def _chain():
    joints, _ = _urdf_chain(staubli.DATA_DIR / "tx40_mdh_modified.urdf")
    return [(xyz, _rpy(*rpy)) for xyz, rpy, axis, _ in joints]


def _kinematics(q, qd, qdd, chain, g=9.81):
    """Per link (body frame): R (to parent), p, ω, ω̇, a (origin acceleration incl. gravity), v (origin velocity)."""
    N = q.shape[0]
    w, wd = np.zeros((N, 3)), np.zeros((N, 3))
    a, v = np.tile([0.0, 0.0, g], (N, 1)), np.zeros((N, 3))
    out = []
    for i, (p, R0) in enumerate(chain):
        c, s = np.cos(q[:, i]), np.sin(q[:, i])
        Rz = np.zeros((N, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
        R = np.einsum("ab,nbc->nac", R0, Rz)  # link i -> parent
        a_par = a + np.cross(wd, p) + np.cross(w, np.cross(w, p))
        v_par = v + np.cross(w, np.broadcast_to(p, w.shape))
        wi = np.einsum("nba,nb->na", R, w)
        w_new = wi + qd[:, i : i + 1] * _Z
        wd = np.einsum("nba,nb->na", R, wd) + qdd[:, i : i + 1] * _Z + np.cross(wi, qd[:, i : i + 1] * _Z)
        a = np.einsum("nba,nb->na", R, a_par)
        v = np.einsum("nba,nb->na", R, v_par)
        w = w_new
        out.append((R, np.asarray(p), w, wd, a, v))
    return out


def _regressor(q, qd, qdd, eps=staubli.COULOMB_EPS, sign=False):
    """(N, 6, 87) in staubli.figaroh_order()'s columns (tool0 is massless and left out)."""
    N = q.shape[0]
    kin = _kinematics(q, qd, qdd, _chain())
    Y = np.zeros((N, 6, 87))
    for k in range(6):  # link k's ten columns: its wrench about its origin, carried down the chain
        R, p, w, wd, a, v = kin[k]
        F, M = np.zeros((10, N, 3)), np.zeros((10, N, 3))
        F[0] = a  # m
        for j in range(3):  # h = m c
            e = np.zeros(3)
            e[j] = 1.0
            F[1 + j] = np.cross(wd, e) + np.cross(w, np.cross(w, np.broadcast_to(e, w.shape)))
            M[1 + j] = np.cross(np.broadcast_to(e, a.shape), a)
        for j, (r, c) in enumerate(_SYM):
            B = np.zeros((3, 3))
            B[r, c] = B[c, r] = 1.0
            M[4 + j] = wd @ B.T + np.cross(w, w @ B.T)
        for i in range(k, -1, -1):
            # FIGAROH's per-joint order Ixx Ixy Ixz Iyy Iyz Izz mx my mz m (Ia fv fs off)
            cols = [14 * k + c for c in (9, 6, 7, 8, 0, 1, 3, 2, 4, 5)]
            Y[:, i, cols] = np.einsum("fna,a->nf", M, _Z)
            if i == 0:
                break
            Ri, pi = kin[i][0], kin[i][1]  # frame i -> frame i-1
            F = np.einsum("nab,fnb->fna", Ri, F)
            M = np.einsum("nab,fnb->fna", Ri, M) + np.cross(pi, F)
    s = np.sign if sign else (lambda x: np.tanh(x / eps))
    for j in range(6):
        Y[:, j, 14 * j + 10] = qdd[:, j]
        Y[:, j, 14 * j + 11] = qd[:, j]
        Y[:, j, 14 * j + 12] = s(qd[:, j])
        Y[:, j, 14 * j + 13] = 1.0
    Y[:, 4, 84], Y[:, 5, 84] = qdd[:, 5], qdd[:, 4]
    Y[:, 4, 85], Y[:, 5, 85] = qd[:, 5], qd[:, 4]
    Y[:, 4, 86] = Y[:, 5, 86] = s(qd[:, 4] + qd[:, 5])
    return Y


def _energy(q, qd, pi):
    """T and V of the numpy model at standard parameters pi (figaroh_order)."""
    kin = _kinematics(q, qd, np.zeros_like(q), _chain(), g=0.0)
    T = np.zeros(q.shape[0])
    for k, (_, _, w, _, _, v) in enumerate(kin):
        b = pi[14 * k : 14 * k + 10]  # Ixx Ixy Ixz Iyy Iyz Izz mx my mz m
        I = np.array([[b[0], b[1], b[2]], [b[1], b[3], b[4]], [b[2], b[4], b[5]]])
        h = b[6:9]
        T += 0.5 * b[9] * np.sum(v * v, 1) + np.sum(v * np.cross(w, h), 1) + 0.5 * np.einsum("na,ab,nb->n", w, I, w)
        T += 0.5 * pi[14 * k + 10] * qd[:, k] ** 2
    return T + pi[84] * qd[:, 4] * qd[:, 5]


@pytest.fixture(scope="module")
def protocol(record):
    d = staubli.preprocess(*record)
    return d


def _base_matrix(extra_ia6=True):
    """FIGAROH's base parameters as rows over staubli.figaroh_order() (plus joint 6's rotor inertia)."""
    names = staubli.figaroh_order()
    rows = staubli.read_figaroh_parameters()
    E = np.zeros((len(rows) + extra_ia6, len(names)))
    for r, row in enumerate(rows):
        for k, c in row["terms"].items():
            E[r, names.index(staubli.figaroh_name(k))] = c
    if extra_ia6:
        E[-1, names.index("joint_6.rotor_inertia")] = 1.0
    return E, rows


def test_figaroh_base_parameters_are_the_structural_ones():
    """On random states the regressor is Y = Y_B E with E FIGAROH's 60 combinations plus joint 6's rotor inertia
    (which FIGAROH's set lacks): 61 base parameters, the number identification.base_parameters finds."""
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-3, 3, (120, 6)), rng.uniform(-3, 3, (120, 6)), rng.uniform(-10, 10, (120, 6))
    Y = _regressor(q, qd, qdd).reshape(-1, 87)
    E, _ = _base_matrix()
    YB = Y @ np.linalg.pinv(E)
    assert np.linalg.norm(Y - YB @ E) <= 1e-9 * np.linalg.norm(Y)
    norms = np.linalg.norm(Y, axis=0)
    acting = norms > 1e-12 * norms.max()  # link 1's Ixx.. and m, mx.. act only through rounding
    s = np.linalg.svd(Y[:, acting] / norms[acting], compute_uv=False)
    assert int(np.sum(s > 1e-8 * s[0])) == 61
    E60, _ = _base_matrix(extra_ia6=False)
    assert np.linalg.norm(Y - Y @ np.linalg.pinv(E60) @ E60) > 1e-3 * np.linalg.norm(Y)  # Ia6 is not regrouped


def test_jaxlag_model_energies_equal_the_newton_euler_model():
    system = staubli.staubli_tx40()
    names = staubli.figaroh_order()
    p = system.defaults
    pi = np.array([p[n] for n in names])
    rng = np.random.default_rng(2)
    for _ in range(3):
        q, qd = rng.uniform(-3, 3, 6), rng.uniform(-3, 3, 6)
        T = float(system.kinetic(jnp.asarray(q), jnp.asarray(qd), p))
        np.testing.assert_allclose(T, _energy(q[None], qd[None], pi)[0], rtol=1e-12)
    # potential differences against the hand forward kinematics of the URDF
    joints, links = _urdf_chain(staubli.DATA_DIR / "tx40_mdh_modified.urdf")
    qa, qb = rng.uniform(-3, 3, 6), rng.uniform(-3, 3, 6)
    dV = float(system.potential(jnp.asarray(qa), p) - system.potential(jnp.asarray(qb), p))
    np.testing.assert_allclose(dV, _potential(qa, joints, links) - _potential(qb, joints, links), rtol=1e-11)


def _fit_r2(d, tau=None, frac=0.8):
    """OLS of the 61 base parameters on the first 80 % of the protocol's samples; (β, Σ, R² on the last 20 %)."""
    tau = d["tau"] if tau is None else tau
    Y = _regressor(d["q"], d["qd"], d["qdd"])
    E, _ = _base_matrix()
    YB = np.einsum("njp,bp->njb", Y, np.linalg.pinv(E).T)
    k = int(round(frac * len(d["t"])))
    A, b = YB[:k].reshape(-1, YB.shape[2]), tau[:k].ravel()
    beta = np.linalg.lstsq(A, b, rcond=None)[0]
    r = b - A @ beta
    cov = (r @ r) / (len(b) - len(beta)) * np.linalg.inv(A.T @ A)
    pred = YB[k:] @ beta
    meas = tau[k:]
    r2 = 1 - np.sum((meas - pred) ** 2, 0) / np.sum((meas - meas.mean(0)) ** 2, 0)
    return beta, cov, r2


def test_base_parameter_fit_on_the_record_predicts_the_held_out_torques(record, protocol):
    beta, cov, r2 = _fit_r2(protocol)
    assert np.all(r2 > [0.99, 0.99, 0.98, 0.97, 0.75, 0.93]), r2
    # FIGAROH's OLS values (fitted by them on the whole window) agree within three combined standard deviations
    _, rows = _base_matrix()
    std = np.sqrt(np.diag(cov))
    z = [(beta[i] - r["ols"]) / np.hypot(std[i], abs(r["ols"]) * r["ols_rsd"] / 100) for i, r in enumerate(rows)]
    assert np.max(np.abs(z)) < 3.5, np.round(z, 1)
    # wrong conventions fail: the wrist coupling with the wrong sign (motor 6 turning with q6 - q5), or the
    # angles without the q2/q3 calibration (gravity in the wrong place). (Without any coupling the fit is as
    # good as with FIGAROH's: this record does not decide that, see the module docstring.)
    t = record[0]
    r = staubli.read_record()
    qm, tm = r["q_motor"], r["tau_motor"]
    Nw = staubli.reduction_matrix()
    Nw[5, 4] = -Nw[5, 4]
    q_w = np.linalg.solve(Nw, qm.T).T + np.asarray(staubli.CALIBRATION)
    r2_w = _fit_r2(staubli.preprocess(t, q_w, tm @ Nw))[2]
    assert r2_w[5] < r2[5] - 0.1, r2_w
    q_raw, tau = staubli.motor_to_joint(qm, tm, calibration=(0.0,) * 6)
    r2_raw = _fit_r2(staubli.preprocess(t, q_raw, tau))[2]
    # (free first moments absorb much of a constant angle shift; the unexplained variance still grows 1.5x)
    assert np.all(1 - r2_raw[1:3] > 1.5 * (1 - r2[1:3])), (r2_raw, r2)
