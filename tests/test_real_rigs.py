"""Real rigs: the models, the Savitzky–Golay derivatives, equation error, and the figures on shipped data.

Everything here runs from the repository's ``data/`` folder (no network, no /work/shared), on short
windows so the module stays well under a minute and a half. The thresholds are the issue's targets
(R² ≥ 0.85 on driven DFKI joints, Silverbox free run ≤ 1.5 mV) or, for the MultiArm rig, a margin
above what the shipped protocol measures (see ``examples/multiarm.py`` for the full figures).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification.derivatives import resample_uniform, savgol, savgol_coefficients
from identification.equation_error import (
    EquationErrorData,
    equation_error_data,
    equation_residuals,
    fit_equation_error,
    predict_inputs,
    r2_score,
    required_forces,
)
from jaxlag.models.rigs import dfki
from jaxlag.models.rigs import multiarm as ma
from jaxlag.models.rigs import silverbox as sb

# ----------------------------------------------------------------------------------------- derivatives


def test_savgol_uniform_weights_match_scipy():
    signal = pytest.importorskip("scipy.signal")
    for window, order, deriv in [(7, 2, 0), (11, 3, 1), (21, 4, 2), (41, 4, 2)]:
        ours = savgol_coefficients(window, order, deriv, delta=0.002)
        ref = signal.savgol_coeffs(window, order, deriv=deriv, delta=0.002, use="dot")
        assert np.max(np.abs(ours - ref)) <= 1e-9 * np.max(np.abs(ref))


@pytest.mark.parametrize("jitter", [0.0, 0.45])
def test_savgol_derivatives_of_a_sine(jitter):
    """Value, first and second derivative of sin(ωt) on uniform and on jittered (non-uniform) times."""
    rng = np.random.default_rng(1)
    dt = 0.002
    t = np.cumsum(dt * (1.0 + jitter * rng.uniform(-1.0, 1.0, 3000)))
    w = 2 * np.pi * 1.5
    y, yd, ydd = savgol(t, np.sin(w * t), window=41, order=4)
    inner = slice(20, -20)
    assert np.max(np.abs(y - np.sin(w * t))[inner]) < 1e-5
    assert np.max(np.abs(yd - w * np.cos(w * t))[inner]) < 2e-4 * w
    assert np.max(np.abs(ydd + w**2 * np.sin(w * t))[inner]) < 2e-3 * w**2
    # at the edges the off-centre fit is still a degree-4 fit: looser, but accurate
    assert np.max(np.abs(ydd + w**2 * np.sin(w * t))) < 2e-2 * w**2
    # polynomials up to the degree are differentiated exactly, whatever the spacing
    p = 1.0 + 2.0 * t - 3.0 * t**2 + 0.5 * t**4
    _, pd, pdd = savgol(t, p, window=21, order=4)
    assert np.allclose(pd, 2.0 - 6.0 * t + 2.0 * t**3, rtol=0, atol=1e-7)
    assert np.allclose(pdd, -6.0 + 6.0 * t**2, rtol=0, atol=1e-5)


def test_savgol_columns_validation_and_resample():
    t = np.linspace(0.0, 1.0, 101)
    Y = np.stack([np.sin(t), np.cos(t)], axis=1)
    (yd,) = savgol(t, Y, window=11, order=3, derivs=(1,))
    assert yd.shape == (101, 2)
    assert np.allclose(yd[:, 1], -np.sin(t), atol=1e-4)
    with pytest.raises(ValueError, match="odd"):
        savgol(t, Y, window=10, order=3)
    with pytest.raises(ValueError, match="strictly increasing"):
        savgol(t[::-1], Y, window=11, order=3)
    with pytest.raises(ValueError, match="order"):
        savgol(t, Y, window=11, order=11)
    tu, yu = resample_uniform(np.array([0.0, 0.1, 0.25, 0.3]), np.array([0.0, 1.0, 2.5, 3.0]), dt=0.05)
    assert np.allclose(np.diff(tu), 0.05) and np.allclose(yu, 10 * tu)


# ----------------------------------------------------------------------------------------- models


def test_dfki_mass_matrix_gravity_friction_are_the_rigs():
    """Autodiff of the Lagrangian (with rotor kinetic energies) reproduces the rig's M, C, G and F."""
    s = dfki.dfki_double_pendulum()
    p = dfki.PUBLISHED["model_1.0"]
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-3, 3, 2)
        qd = rng.uniform(-5, 5, 2)
        M, f = s.mass_matrix_and_forcing(0.0, jnp.asarray(q), jnp.asarray(qd), p, jnp.zeros(2))
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        gr, Ir, m2, l1, r2 = p["gr"], p["Ir"], p["m2"], p["l1"], p["r2"]
        M11 = p["I1"] + p["I2"] + m2 * l1**2 + 2 * m2 * l1 * r2 * c2 + gr**2 * Ir + Ir
        M12 = p["I2"] + m2 * l1 * r2 * c2 - gr * Ir
        M22 = p["I2"] + gr**2 * Ir
        np.testing.assert_allclose(np.asarray(M), [[M11, M12], [M12, M22]], rtol=1e-13, atol=1e-15)
        # the rig's C(q, q̇) q̇, G(q) and F(q̇): f = −C q̇ + G − F (inputs zero)
        h = m2 * l1 * r2 * s2
        Cqd = np.array([-2 * h * qd[0] * qd[1] - h * qd[1] ** 2, h * qd[0] ** 2])
        g = p["g"]
        G = np.array(
            [
                -(p["m1"] * p["r1"] + m2 * l1) * g * math.sin(q[0]) - m2 * g * r2 * math.sin(q[0] + q[1]),
                -m2 * g * r2 * math.sin(q[0] + q[1]),
            ]
        )
        F = np.array(
            [p["b1"] * qd[0] + p["cf1"] * math.atan(100 * qd[0]), p["b2"] * qd[1] + p["cf2"] * math.atan(100 * qd[1])]
        )
        np.testing.assert_allclose(np.asarray(f), -Cqd + G - F, rtol=1e-12, atol=1e-12)


def test_multiarm_conventions_and_mass_matrix():
    s1, s2 = ma.multiarm(1), ma.multiarm(2)
    p1, p2 = ma.PUBLISHED[1], ma.PUBLISHED[2]
    # θ = π hangs (stable), θ = 0 is upright (unstable): the acceleration pushes away from 0, towards π
    a_up = float(s1.accelerations(0.0, jnp.array([0.1]), jnp.zeros(1), p1)[0])
    a_down = float(s1.accelerations(0.0, jnp.array([math.pi + 0.1]), jnp.zeros(1), p1)[0])
    assert a_up > 0 and a_down < 0
    J = p1["I1"] + p1["m1"] * p1["a1"] ** 2
    assert a_up == pytest.approx(p1["m1"] * p1["g"] * p1["a1"] * math.sin(0.1) / J, rel=1e-12)
    q = jnp.array([2.5, 3.7])
    M = np.asarray(s2.mass_matrix(q, jnp.zeros(2), p2))
    c = p2["m2"] * p2["L1"] * p2["a2"] * math.cos(2.5 - 3.7)
    np.testing.assert_allclose(
        M,
        [[p2["I1"] + p2["m1"] * p2["a1"] ** 2 + p2["m2"] * p2["L1"] ** 2, c], [c, p2["I2"] + p2["m2"] * p2["a2"] ** 2]],
        rtol=1e-13,
    )
    # D = ½k1 θ̇1² + ½k2 (θ̇2 − θ̇1)²
    qd = jnp.array([0.3, -0.7])
    Q = np.asarray(s2.generalized_forces_at(0.0, q, qd, p2))
    np.testing.assert_allclose(Q, [-p2["k1"] * 0.3 + p2["k2"] * (-1.0), -p2["k2"] * (-1.0)], rtol=1e-12)


def test_silverbox_equation_and_split():
    s = sb.silverbox()
    p = {"a": 40.0, "b": 1.8e5, "c": 7e5, "gain": 1.9e5, "offset": -900.0}
    y, yd, u = 0.03, -2.0, 0.01
    acc = float(s.accelerations(0.0, jnp.array([y]), jnp.array([yd]), p, jnp.array([u]))[0])
    assert acc == pytest.approx(-40.0 * yd - 1.8e5 * y - 7e5 * y**3 + 1.9e5 * u - 900.0, rel=1e-13)
    assert sb.SPLIT == {"train": (40650, 105712), "test": (105712, 127400), "arrow": (100, 40575)}


def test_shipped_data_are_there_and_shaped():
    t, u, y = sb.load()
    assert t.shape == u.shape == y.shape == (131072,)
    assert 1e3 * np.sqrt(np.mean(y**2)) == pytest.approx(53.4, abs=0.1)
    d = dfki.load_run("143601")
    assert set(d) == set(dfki.COLUMNS) and d["time"].shape == (5000,)
    assert 0.0019 < np.median(np.diff(d["time"])) < 0.0021
    assert np.max(np.diff(dfki.load_run("143339")["time"])) > 0.0034  # a few late samples: non-uniform
    segs = ma.load_segments(2)
    assert len(segs) == 16 and segs[0][1].shape == (2667, 4)
    # consecutive segments: the next one starts one sample after this one ends
    assert segs[1][0][0] - segs[0][0][-1] == pytest.approx(0.001, abs=1e-9)


# the 15 columns of the rig's original design_C.1 sys_id trajectory.csv files, in their order
DFKI_CSV_COLUMNS = (
    "time",
    "pos_meas1",
    "pos_meas2",
    "vel_meas1",
    "vel_meas2",
    "pos_filt1",
    "pos_filt2",
    "vel_filt1",
    "vel_filt2",
    "tau_con1",
    "tau_con2",
    "tau_fric1",
    "tau_fric2",
    "tau_meas1",
    "tau_meas2",
)


def _write_dfki_csv(path, d, rows, header_prefix="", sep=","):
    """A DFKI trajectory.csv in the rig's original format (as its numpy.savetxt writes it: one header
    line, '%.18e' numbers), from the shipped arrays; filtered = measured and friction = 0, as in the
    originals of these runs (see data/README.md)."""
    src = {
        **d,
        **{f"pos_filt{i}": d[f"pos_meas{i}"] for i in (1, 2)},
        **{f"vel_filt{i}": d[f"vel_meas{i}"] for i in (1, 2)},
        **{f"tau_fric{i}": np.zeros_like(d["time"]) for i in (1, 2)},
    }
    table = np.stack([src[k][:rows] for k in DFKI_CSV_COLUMNS], axis=1)
    np.savetxt(path, table, delimiter=",", fmt="%.18e", header=sep.join(DFKI_CSV_COLUMNS), comments=header_prefix)


def test_dfki_loader_reads_any_trajectory_csv(tmp_path):
    """load_run takes the path of any DFKI record (original trajectory.csv or .npz), or a run key with the
    folder of the original files; the values are the shipped ones exactly."""
    ref = dfki.load_run("154220")
    path = tmp_path / "trajectory.csv"
    _write_dfki_csv(path, ref, 300)
    with open(path) as f:
        assert f.readline().startswith("time,pos_meas1,pos_meas2,vel_meas1,")  # no '#': the rig's header
    got = dfki.load_run(path)
    assert set(got) == set(DFKI_CSV_COLUMNS)
    for k in dfki.COLUMNS:
        np.testing.assert_array_equal(got[k], ref[k][:300])
    assert dfki.load_run(str(path))["tau_meas2"].shape == (300,)
    # a header written with numpy's default '# ' prefix and spaces after the commas reads the same
    _write_dfki_csv(tmp_path / "hash.csv", ref, 10, header_prefix="# ", sep=", ")
    np.testing.assert_array_equal(dfki.read_trajectory(tmp_path / "hash.csv")["pos_meas2"], ref["pos_meas2"][:10])
    # the original file names in a folder, by run key (what examples/ --source does)
    _write_dfki_csv(tmp_path / "design_C.1__sys_id__20230629__20230629-154220__trajectory.csv", ref, 40)
    np.testing.assert_array_equal(dfki.load_run("154220", tmp_path)["vel_meas1"], ref["vel_meas1"][:40])
    # the shipped .npz by path, and the public alias
    np.testing.assert_array_equal(dfki.load_run(dfki.DATA_DIR / "20230629-154220.npz")["time"], ref["time"])
    assert jaxlag.models.load_dfki_run is dfki.load_run
    # not a DFKI record: the missing columns are named
    bad = tmp_path / "bad.csv"
    bad.write_text("time,pos1,pos2\n0.0,0.1,0.2\n")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['pos_meas1'.*found \['time', 'pos1', 'pos2'\]"):
        dfki.load_run(bad)
    with pytest.raises(KeyError, match="unknown run"):
        dfki.load_run("999999")
    with pytest.raises(FileNotFoundError):
        dfki.load_run(tmp_path / "absent.csv")


def test_dfki_model_parameters_yml_is_parsed_from_the_real_files(tmp_path):
    """The shipped model_parameters.yml are the authors' files, unchanged: the parser gives every entry,
    load_parameters the model's parameters, equal to the published values to the last bit."""
    for name in ("model_1.0", "model_2.0"):
        entries = dfki.read_model_parameters(dfki.DATA_DIR / dfki.PARAMETER_FILES[name])
        assert entries == {**dfki.PUBLISHED[name], "l2": 0.3, "tl1": 10.0, "tl2": 10.0}
        assert dfki.load_parameters(name) == dfki.PUBLISHED[name]
        assert set(dfki.load_parameters(name)) == set(dfki.dfki_double_pendulum().parameter_names)
    assert jaxlag.models.load_dfki_parameters() == dfki.PUBLISHED["model_2.0"]
    # another file in the same format (comments, quotes, a document marker), by path
    other = {**dfki.PUBLISHED["model_1.0"], "m2": 0.7}
    text = "---\n# another design\n" + "".join(
        f"{k}: '{v!r}'  # quoted\n" if k == "m2" else f"{k}: {v!r}\n"
        for k, v in {**other, "l2": 0.3, "tl1": 6.0, "tl2": 6.0}.items()
    )
    (tmp_path / "model_parameters.yml").write_text(text)
    assert dfki.load_parameters(tmp_path / "model_parameters.yml") == other
    assert dfki.read_model_parameters(tmp_path / "model_parameters.yml")["tl1"] == 6.0
    # anything but a flat map of numbers is an error naming the line
    for body, match in [
        ("m1: 0.5\nlinks:\n  - 0.2\n", "line 2"),
        ("m1: 0.5\n  r1: 0.2\n", "line 2"),
        ("m1: heavy\n", "line 1"),
        ("m1: 0.5\nm1: 0.6\n", "given twice"),
    ]:
        (tmp_path / "bad.yml").write_text(body)
        with pytest.raises(ValueError, match=match):
            dfki.read_model_parameters(tmp_path / "bad.yml")
    # a file that lacks a parameter, or holds one the model does not know, is named as such
    (tmp_path / "short.yml").write_text("".join(f"{k}: {v!r}\n" for k, v in other.items() if k != "Ir"))
    with pytest.raises(ValueError, match=r"lacks the parameter\(s\) \['Ir'\]"):
        dfki.load_parameters(tmp_path / "short.yml")
    (tmp_path / "extra.yml").write_text(text + "k3: 1.0\n")
    with pytest.raises(ValueError, match=r"entries \['k3'\]"):
        dfki.load_parameters(tmp_path / "extra.yml")


def test_silverbox_loader_reads_the_original_csv_and_any_npz(tmp_path):
    t, u, y = sb.load()
    # the shipped .npz by path: bit for bit the default (float32 read back as the decimal it stands for)
    t2, u2, y2 = sb.load(sb.DATA_DIR / "SNLS80mV.npz")
    assert u2.tobytes() == u.tobytes() and y2.tobytes() == y.tobytes() and t2.tobytes() == t.tobytes()
    assert (u[0], y[0], u[1], y[1]) == (0.0057756, 0.0093978, 0.0066102, 0.012971)  # the CSV's first rows
    # the original CSV format: quoted header, a trailing comma (empty third column), 5 significant digits
    n = 500
    rows = "".join(f"{a!r},{b!r},\n" for a, b in zip(u[:n].tolist(), y[:n].tolist(), strict=True))
    (tmp_path / "SNLS80mV.csv").write_text('"V1","V2",\n' + rows)
    for source in (tmp_path / "SNLS80mV.csv", str(tmp_path / "SNLS80mV.csv"), tmp_path):  # file, str, folder
        tc, uc, yc = sb.load(source)
        np.testing.assert_array_equal(uc, u[:n])
        np.testing.assert_array_equal(yc, y[:n])
        np.testing.assert_array_equal(tc, t[:n])
    # an overload flag on the first data row (the source note's description) is not read as data
    (tmp_path / "flags.csv").write_text('"V1","V2",\n' + rows.replace(",\n", ",1\n", 1))
    np.testing.assert_array_equal(sb.load(tmp_path / "flags.csv")[2], y[:n])
    # a float64 record, another sampling rate
    np.savez(tmp_path / "rec.npz", V1=u[:n], V2=y[:n])
    t3, u3, _ = sb.load(tmp_path / "rec.npz", fs=1000.0)
    np.testing.assert_array_equal(u3, u[:n])
    assert t3[1] == 1e-3
    assert jaxlag.models.load_silverbox is sb.load
    (tmp_path / "other.csv").write_text('"u","y"\n0.1,0.2\n')
    with pytest.raises(ValueError, match=r"lacks \['V1', 'V2'\]"):
        sb.load(tmp_path / "other.csv")
    np.savez(tmp_path / "other.npz", u=u[:n])
    with pytest.raises(ValueError, match=r"no array\(s\) \['V1', 'V2'\]"):
        sb.load(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError):
        sb.load(tmp_path / "absent.csv")


def test_multiarm_loader_reads_any_record_file(tmp_path):
    segs = ma.load_segments(2)
    np.savez(
        tmp_path / "double_pendulum_test.npz",
        dt=0.001,
        **{f"segment_{i:02d}_{c}": segs[i][j] for i in (3, 4) for j, c in enumerate("ty")},
    )
    got = ma.load_segments(2, tmp_path / "double_pendulum_test.npz")
    assert len(got) == 2
    np.testing.assert_array_equal(got[1][1], segs[4][1])
    assert jaxlag.models.load_multiarm_segments is ma.load_segments
    with pytest.raises(ValueError, match=r"needs y of shape \(len\(t\), 2\)"):
        ma.load_segments(1, tmp_path / "double_pendulum_test.npz")
    np.savez(tmp_path / "empty.npz", dt=0.001)
    with pytest.raises(ValueError, match="no segment"):
        ma.load_segments(2, tmp_path / "empty.npz")


def test_nonuniform_sample_times_are_integrated_exactly():
    """RK4 integrates each (non-uniform) sample interval on its own: the DFKI time stamps (the first
    samples of a run come 2.4–3.6 ms apart, then 2 ms) with the measured torques give the same
    trajectory as a tight scipy solution of the same equations."""
    from scipy.integrate import solve_ivp

    s = dfki.dfki_double_pendulum(coulomb_slope=5.0)  # a soft Coulomb term keeps the reference cheap
    p = dfki.PUBLISHED["model_2.0"]
    d = dfki.load_run("154220")
    sl = slice(0, 250)
    ts, u = d["time"][sl], np.stack([d["tau_meas1"][sl], d["tau_meas2"][sl]], axis=1)
    assert np.ptp(np.diff(ts)) > 1e-3  # really non-uniform
    q0, qd0 = np.array([d["pos_meas1"][sl][0], d["pos_meas2"][sl][0]]), np.zeros(2)
    tr = jaxlag.simulate(system=s, params=p, q0=q0, qd0=qd0, ts=ts, inputs=u, substeps=4)
    rhs = jax.jit(lambda t_, y_, u_: s.rhs(t_, y_, p, u_))
    ys = [np.concatenate([q0, qd0])]
    for i in range(len(ts) - 1):  # the same piecewise-linear input, interval by interval

        def f(t_, y_, i=i):
            w = (t_ - ts[i]) / (ts[i + 1] - ts[i])
            return np.asarray(rhs(t_, jnp.asarray(y_), jnp.asarray(u[i] + w * (u[i + 1] - u[i]))))

        ys.append(solve_ivp(f, (ts[i], ts[i + 1]), ys[-1], rtol=1e-10, atol=1e-12).y[:, -1])
    ref = np.array(ys)
    assert np.max(np.abs(np.asarray(tr.q) - ref[:, :2])) < 1e-7


# ----------------------------------------------------------------------------------------- equation error


def test_required_forces_invert_the_dynamics_exactly():
    """On exact (q, q̇, q̈) from the model itself, τ_req equals the applied torque, the residual is zero,
    and the linear fit returns the true parameters."""
    s = dfki.dfki_double_pendulum()
    p = dfki.PUBLISHED["model_1.0"]
    rng = np.random.default_rng(3)
    N = 400
    q = rng.uniform(-2, 2, (N, 2))
    qd = rng.uniform(-4, 4, (N, 2))
    tau = rng.normal(0, 0.5, (N, 2))
    qdd = np.asarray(jax.vmap(lambda a, b, c: s.accelerations(0.0, a, b, p, c))(q, qd, tau))
    data = EquationErrorData(np.arange(N) * 0.01, q, qd, qdd, tau)
    np.testing.assert_allclose(required_forces(s, p, data), tau, atol=1e-12)
    np.testing.assert_allclose(predict_inputs(s, p, data), tau, atol=1e-12)
    assert np.max(np.abs(equation_residuals(s, p, data))) < 1e-12
    free = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")
    res = fit_equation_error(
        s, data, guess={k: 0.5 * p[k] for k in free}, fixed={k: v for k, v in p.items() if k not in free}, positive=()
    )
    assert res.method == "linear" and res.affine
    for k in free:
        assert res.params[k] == pytest.approx(p[k], rel=1e-8)


def test_equation_error_lm_path_and_positivity():
    """A residual that is not affine in the parameters (L1, a1 of the double arm) goes to LM."""
    s = ma.multiarm(2)
    p = ma.PUBLISHED[2]
    rng = np.random.default_rng(4)
    N = 150
    q = rng.uniform(0, 2 * np.pi, (N, 2))
    qd = rng.uniform(-6, 6, (N, 2))
    qdd = np.asarray(jax.vmap(lambda a, b: s.accelerations(0.0, a, b, p))(q, qd))
    data = EquationErrorData(np.arange(N) * 0.01, q, qd, qdd, np.zeros((N, 0)))
    free = ("a1", "I1", "k1", "L1", "I2", "k2")
    res = fit_equation_error(
        s, data, guess={k: 1.3 * p[k] for k in free}, fixed={k: p[k] for k in ("m1", "m2", "a2", "g")}
    )
    assert res.method == "lm" and not res.affine and res.converged
    for k in free:
        assert res.params[k] == pytest.approx(p[k], rel=1e-6)


# ----------------------------------------------------------------------------------------- real-rig figures

DFKI_FREE = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")


def _dfki_data(s, run):
    d = dfki.load_run(run)
    return equation_error_data(
        s,
        t=d["time"],
        q=np.stack([d["pos_meas1"], d["pos_meas2"]], axis=1),
        u=np.stack([d["tau_meas1"], d["tau_meas2"]], axis=1),
        window=121,
        order=4,
    )


def test_dfki_torque_prediction_on_runs_not_used():
    """Fit on one 10 s excitation run; predict the measured torque of the elbow-passive run (shoulder
    driven) and of a swing-up to upright: R² ≥ 0.85 on every driven joint."""
    s = dfki.dfki_double_pendulum()
    ref = dfki.PUBLISHED["model_2.0"]
    fit_run = _dfki_data(s, "143601")
    res = fit_equation_error(
        s,
        fit_run,
        guess={k: ref[k] for k in DFKI_FREE},
        fixed={k: v for k, v in ref.items() if k not in DFKI_FREE},
        positive=(),
    )
    assert res.method == "linear"
    r2 = {}
    for run in ("144115", "154548"):
        e = _dfki_data(s, run)
        r2[run] = r2_score(e.info["u_raw"], predict_inputs(s, res.params, e))
    assert r2["144115"][0] >= 0.85  # elbow passive: the shoulder is driven
    assert np.all(r2["154548"] >= 0.85)  # swing-up: both joints driven
    # the identifiable combinations agree with the rig authors' to within ~25 % (friction excluded)
    b, bref = dfki.base_parameters(res.params), dfki.base_parameters(ref)
    for k in ("I1+m2*l1^2", "I2", "m2*r2", "m1*r1+m2*l1"):
        assert b[k] == pytest.approx(bref[k], rel=0.25)


def test_silverbox_free_run_error_on_test_and_arrow():
    """Equation error → output error (2000 training samples, warm start) → free run ≤ 1.5 mV RMS on the
    whole official test part and the whole arrow test."""
    s = sb.silverbox()
    t, u, y = sb.load()
    a = sb.SPLIT["train"][0]
    tr = slice(a, a + 2000)
    e = equation_error_data(s, t=t[tr], q=y[tr, None], u=u[tr, None], window=11, order=6)
    ee = fit_equation_error(s, e, guess={"a": 40.0, "b": 1.8e5, "c": 5e5, "gain": 1.5e5, "offset": 1.0}, positive=())
    assert ee.method == "linear"
    exp = idf.Experiment(t=t[tr], observations={"y": y[tr]}, inputs={"u": u[tr]})
    oe = idf.fit(s, exp, guess=ee.guess(), positive=("a", "b", "c", "gain"), substeps=2)
    assert oe.converged
    for name in ("test", "arrow"):
        lo, hi = sb.SPLIT[name]
        yd0 = (y[lo + 2] - y[lo]) * sb.FS / 2
        sim = jaxlag.simulate(
            system=s,
            params=oe.params,
            q0=[y[lo + 1]],
            qd0=[yd0],
            ts=t[lo + 1 : hi],
            inputs=u[lo + 1 : hi, None],
            substeps=2,
        )
        rms_mv = 1e3 * np.sqrt(np.mean((np.asarray(sim.q[:, 0]) - y[lo + 1 : hi]) ** 2))
        assert rms_mv <= 1.5, (name, rms_mv)


def _segment_rms(s, params, segs):
    out = []
    for t, Y in segs:
        n = s.n
        tr = jaxlag.simulate(system=s, params=params, q0=Y[0, :n], qd0=Y[0, n:], ts=t[::2], substeps=2)
        out.append(np.sqrt(np.mean((np.asarray(tr.q) - Y[::2, :n]) ** 2, axis=0)))
    return np.array(out)


def test_multiarm_single_pendulum_equation_error_beats_published_on_held_out_segments():
    s = ma.multiarm(1)
    pub = ma.PUBLISHED[1]
    segs = ma.load_segments(1)
    data = [equation_error_data(s, t=t, q=Y[:, :1], window=41, order=4) for t, Y in segs[:2]]
    res = fit_equation_error(
        s, data, guess={"I1": 1e-4, "k1": 1e-4}, fixed={"m1": pub["m1"], "a1": pub["a1"], "g": 9.81}
    )
    assert res.method == "linear"
    ours = _segment_rms(s, res.params, segs[2:])
    theirs = _segment_rms(s, pub, segs[2:])
    assert np.all(ours < 0.05)  # < 50 mrad over 9.2 s from the first sample
    assert np.mean(ours) < np.mean(theirs)


def test_multiarm_double_pendulum_equation_error_on_held_out_segments():
    s = ma.multiarm(2)
    pub = ma.PUBLISHED[2]
    segs = ma.load_segments(2)
    data = [equation_error_data(s, t=t, q=Y[:, :2], window=41, order=4) for t, Y in segs[:2]]
    free = ("a1", "I1", "k1", "L1", "I2", "k2")
    res = fit_equation_error(
        s,
        data,
        guess={k: pub[k] for k in free},
        fixed={k: pub[k] for k in ("m1", "m2", "a2")} | {"g": 9.81},
        max_iter=60,
    )
    ours = _segment_rms(s, res.params, segs[4:])
    theirs = _segment_rms(s, pub, segs[4:])
    assert np.mean(ours) < 0.02  # published: ≈ 10 mrad on these segments
    assert np.mean(ours) < 2.0 * np.mean(theirs)
    combo, combo_pub = ma.identifiable(res.params, 2), ma.identifiable(pub, 2)
    for k in list(combo)[:4]:  # the inertia and gravity ratios
        assert combo[k] == pytest.approx(combo_pub[k], rel=0.03)


def test_multiarm_single_pendulum_multiple_shooting_warm_started():
    """Equation error → output error with multiple shooting on two joined segments (200 Hz, 8 windows):
    the held-out segments, simulated from their first sample, stay within 15 mrad RMS."""
    s = ma.multiarm(1)
    pub = ma.PUBLISHED[1]
    segs = ma.load_segments(1)
    fixed = {"m1": pub["m1"], "a1": pub["a1"], "g": 9.81}
    ee = fit_equation_error(
        s,
        [equation_error_data(s, t=t, q=Y[:, :1], window=41, order=4) for t, Y in segs[:2]],
        guess={"I1": 1e-4, "k1": 1e-4},
        fixed=fixed,
    )
    T = np.concatenate([t for t, _ in segs[:2]])[::5]
    Y = np.concatenate([Y for _, Y in segs[:2]])[::5]
    exp = idf.Experiment(
        t=T, observations={"theta1": Y[:, 0], "theta1_dot": Y[:, 1]}, noise={"theta1": 1e-3, "theta1_dot": 5e-2}
    )
    oe = idf.fit(s, exp, guess=ee.guess(), fixed=fixed, shooting="multiple", segments=8, polish=False)
    assert oe.converged
    rms = _segment_rms(s, {**fixed, **oe.params}, segs[2:])
    assert np.all(rms < 0.015)
    omega2 = ma.identifiable({**fixed, **oe.params}, 1)["omega0^2 = m1 g a1/(I1+m1 a1^2) [1/s^2]"]
    assert omega2 == pytest.approx(64.05, abs=0.05)


def test_equation_error_standard_errors_and_node_guesses_use_real_solves(monkeypatch):
    """The equation-error standard errors come from the SVD of J (no pseudo-inverse): equal to
    σ²(JᵀJ)⁻¹ by numpy.linalg.inv on a well-posed J, infinite for parameters in a column dependence.
    The initial-state guesses (batched QR least squares, also IPOPT's node guesses) equal numpy.polyfit
    at every node."""
    from identification.equation_error import _standard_errors
    from identification.problem import initial_state_guess, initial_state_guesses

    rng = np.random.default_rng(7)
    J = rng.normal(size=(200, 3)) * np.array([1.0, 10.0, 0.1])
    np.testing.assert_allclose(_standard_errors(J, 0.3), np.sqrt(np.diag(0.3 * np.linalg.inv(J.T @ J))), rtol=1e-10)
    Jd = np.column_stack([J, J[:, 0] - 2.0 * J[:, 1]])
    se = _standard_errors(Jd, 0.3)
    assert np.all(np.isinf(se[[0, 1, 3]])) and np.isfinite(se[2])
    assert np.all(np.isnan(_standard_errors(np.where(np.eye(200, 3) > 0, np.nan, J), 0.3)))

    t = np.cumsum(rng.uniform(0.008, 0.012, 60))
    y = np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1) + 1e-3 * rng.normal(size=(60, 2))
    # zero-width intervals: the window stays at its first 7 samples (its growth: tests/test_honest.py)
    import identification.problem

    monkeypatch.setattr(identification.problem, "ICI_GAMMA", 0.0)
    a = {"t": t, "y": y, "obs_index": np.array([0, 1])}
    nodes = np.array([0, 1, 17, 58, 59])
    got = initial_state_guesses(a, 2, nodes)
    for i, at in enumerate(nodes):
        lo = max(0, min(at - 3, 60 - 7))  # the 7-sample window, shifted in at the ends
        tt = t[lo : lo + 7] - t[at]
        ref = [np.polyval(np.polyfit(tt, y[lo : lo + 7, j], 2), 0.0) for j in (0, 1)]
        ref += [np.polyval(np.polyder(np.polyfit(tt, y[lo : lo + 7, j], 2)), 0.0) for j in (0, 1)]
        np.testing.assert_allclose(got[i], ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(initial_state_guess(a, 2, int(at)), got[i])
