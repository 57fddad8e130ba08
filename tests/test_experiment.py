"""identification.Experiment: validation messages, CSV / NPZ round trips, atomic writes."""

import itertools
import os
import re

import jax
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification import experiment as experiment_module

jax.config.update("jax_enable_x64", True)

N = 21


@pytest.fixture(scope="module")
def columns():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 2.0, N))  # non-uniform sampling is allowed
    t[0] = 0.0
    return {
        "t": t,
        "x": rng.standard_normal(N) * 0.1,
        "theta": rng.standard_normal(N) * np.pi,  # values needing all 17 digits
        "x_dot": rng.standard_normal(N) / 3.0,
        "F1": rng.standard_normal(N) * 1e-7,
        "F2": rng.standard_normal(N) * 1e5,
    }


@pytest.fixture(scope="module")
def exp(columns):
    c = columns
    return idf.Experiment(
        t=c["t"],
        observations={"x": c["x"], "theta": c["theta"], "x_dot": c["x_dot"]},
        inputs={"F1": c["F1"], "F2": c["F2"]},
    )


def _assert_same(a: idf.Experiment, b: idf.Experiment):
    np.testing.assert_allclose(a.t, b.t, rtol=1e-15, atol=0)
    assert list(a.observations) == list(b.observations)
    assert sorted(a.inputs) == sorted(b.inputs)
    for k in a.observations:
        np.testing.assert_allclose(a.observations[k], b.observations[k], rtol=1e-15, atol=0)
    for k in a.inputs:
        np.testing.assert_allclose(a.inputs[k], b.inputs[k], rtol=1e-15, atol=0)
    assert a.input_kind == b.input_kind
    assert a.noise == b.noise
    for nm in ("q0", "qd0"):
        va, vb = getattr(a, nm), getattr(b, nm)
        assert (va is None) == (vb is None)
        if va is not None:
            np.testing.assert_array_equal(va, vb)


# ---------------------------------------------------------------------- validation
def test_valid_experiment_views(exp, columns):
    assert exp.n_samples == N
    assert exp.observed == ("x", "theta", "x_dot")
    assert not exp.initial_state_known


def test_non_increasing_t_names_the_row(columns):
    t = columns["t"].copy()
    t[7] = t[6]  # duplicate time stamp at row 7
    with pytest.raises(ValueError, match=r"strictly increasing.*row 7"):
        idf.Experiment(t=t, observations={"x": columns["x"]})
    t = columns["t"].copy()
    t[12] = t[11] - 0.01  # decreasing at row 12
    with pytest.raises(ValueError, match=r"row 12"):
        idf.Experiment(t=t, observations={"x": columns["x"]})


def test_nan_in_observation_names_column_and_row(columns):
    th = columns["theta"].copy()
    th[9] = np.nan
    th[15] = np.inf
    with pytest.raises(ValueError) as err:
        idf.Experiment(t=columns["t"], observations={"x": columns["x"], "theta": th})
    msg = str(err.value)
    assert "'theta'" in msg and "row 9" in msg and "2 bad rows" in msg


def test_nan_in_input_or_t(columns):
    F = columns["F1"].copy()
    F[4] = np.nan
    with pytest.raises(ValueError, match=r"'F1'.*row 4"):
        idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, inputs={"F1": F})
    t = columns["t"].copy()
    t[3] = np.nan
    with pytest.raises(ValueError, match=r"'t'.*row 3"):
        idf.Experiment(t=t, observations={"x": columns["x"]})


def test_length_mismatch(columns):
    with pytest.raises(ValueError, match=rf"'theta' has {N - 1} samples but t has {N}"):
        idf.Experiment(t=columns["t"], observations={"x": columns["x"], "theta": columns["theta"][:-1]})
    with pytest.raises(ValueError, match=rf"'F1' has {N + 1} samples"):
        idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, inputs={"F1": np.zeros(N + 1)})


def test_other_construction_errors(columns):
    t, x = columns["t"], columns["x"]
    with pytest.raises(ValueError, match="observations is empty"):
        idf.Experiment(t=t, observations={})
    with pytest.raises(ValueError, match="at least 3 samples"):
        idf.Experiment(t=t[:2], observations={"x": x[:2]})
    with pytest.raises(ValueError, match="'x'.*1-D"):
        idf.Experiment(t=t, observations={"x": np.stack([x, x], axis=1)})
    with pytest.raises(ValueError, match="noise given for 'theta', which is not observed"):
        idf.Experiment(t=t, observations={"x": x}, noise={"theta": 0.1})
    with pytest.raises(ValueError, match="noise level for 'x' must be positive"):
        idf.Experiment(t=t, observations={"x": x}, noise={"x": 0.0})
    with pytest.raises(ValueError, match="input_kind"):
        idf.Experiment(t=t, observations={"x": x}, input_kind="cubic")
    with pytest.raises(ValueError, match="q0 contains NaN"):
        idf.Experiment(t=t, observations={"x": x}, q0=[0.0, np.nan], qd0=[0.0, 0.0])


def test_unknown_observed_name_against_system(cart, columns):
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"], "phi": columns["theta"]})
    with pytest.raises(ValueError) as err:
        e.check_against(cart)
    msg = str(err.value)
    assert "'phi'" in msg
    for valid in ("x", "theta", "x_dot", "theta_dot"):
        assert f"'{valid}'" in msg
    # fit reports the same problem before compiling anything
    with pytest.raises(ValueError, match=r"'phi'.*valid names.*theta_dot"):
        idf.fit(cart, e, guess={"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3}, fixed={"l": 0.8, "g": 9.81})


def test_unknown_input_and_bad_initial_state_shape(cart, columns):
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, inputs={"F3": columns["F1"]})
    with pytest.raises(ValueError, match=r"'F3'.*valid inputs.*'F1', 'F2'"):
        e.check_against(cart)
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, q0=[0.0, 0.1, 0.2], qd0=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"q0 must have shape \(2,\)"):
        e.check_against(cart)


def test_arrays_layout(cart, exp, columns):
    a = exp.arrays(cart)
    assert list(a["obs_index"]) == [0, 1, 2]  # x, theta, x_dot in the (q, qd) state
    np.testing.assert_array_equal(a["y"][:, 1], columns["theta"])
    np.testing.assert_array_equal(a["u"], np.stack([columns["F1"], columns["F2"]], axis=1))
    np.testing.assert_array_equal(a["w"], np.ones(3))
    only_x = idf.Experiment(
        t=columns["t"],
        observations={"theta_dot": columns["x"]},
        inputs={"F2": columns["F2"]},
        noise={"theta_dot": 0.25},
        zero_inputs=("F1",),
    )
    a = only_x.arrays(cart)
    assert list(a["obs_index"]) == [3]
    np.testing.assert_array_equal(a["u"][:, 0], np.zeros(N))  # an input declared zero
    np.testing.assert_array_equal(a["u"][:, 1], columns["F2"])
    np.testing.assert_array_equal(a["w"], [4.0])  # weight 1/σ


# ---------------------------------------------------------------------- missing inputs
def test_missing_input_is_an_error_naming_it_and_the_fix(cart, columns):
    """Issue 16: data without an input of the system were fitted with that input silently zero."""
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, inputs={"F1": columns["F1"]})
    assert e.missing_inputs(cart) == ("F2",)
    for call in (e.check_against, e.arrays):
        with pytest.raises(ValueError) as err:
            call(cart)
        msg = str(err.value)
        assert "['F2']" in msg and "zero_inputs=('F2',)" in msg and "F1" in msg, msg
    no_inputs = idf.Experiment(t=columns["t"], observations={"x": columns["x"]})
    assert no_inputs.missing_inputs(cart) == ("F1", "F2")
    with pytest.raises(ValueError, match=r"\['F1', 'F2'\].*zero_inputs=\('F1', 'F2'\)"):
        no_inputs.arrays(cart)
    # fit and stack report it before compiling anything
    with pytest.raises(ValueError, match=r"no data for input\(s\) \['F2'\]"):
        idf.fit(cart, e, guess={"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3}, fixed={"l": 0.8, "g": 9.81})
    with pytest.raises(ValueError, match=r"no data for input\(s\) \['F1', 'F2'\]"):
        idf.stack([no_inputs, no_inputs], cart)


@pytest.mark.parametrize("zero", [True, "all", ("F1", "F2"), ["F2", "F1"]])
def test_zero_inputs_declared_for_every_missing_input(cart, columns, zero):
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, zero_inputs=zero)
    assert e.missing_inputs(cart) == ()
    e.check_against(cart)
    np.testing.assert_array_equal(e.arrays(cart)["u"], np.zeros((N, 2)))
    assert e.zero_inputs in (True, ("F1", "F2"), ("F2", "F1"))


def test_zero_inputs_one_name_and_normalisation(cart, columns):
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, inputs={"F1": columns["F1"]}, zero_inputs="F2")
    assert e.zero_inputs == ("F2",)
    u = e.arrays(cart)["u"]
    np.testing.assert_array_equal(u[:, 0], columns["F1"])
    np.testing.assert_array_equal(u[:, 1], np.zeros(N))
    for off in (False, None, (), np.bool_(False)):
        assert idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, zero_inputs=off).zero_inputs is False
    assert idf.Experiment(t=columns["t"], observations={"x": columns["x"]}, zero_inputs=np.bool_(True)).zero_inputs


def test_zero_inputs_errors(cart, columns):
    t, x = columns["t"], columns["x"]
    with pytest.raises(ValueError, match=r"\['F1'\] are both given in inputs= and declared zero"):
        idf.Experiment(t=t, observations={"x": x}, inputs={"F1": columns["F1"]}, zero_inputs=("F1", "F2"))
    with pytest.raises(TypeError, match="zero_inputs must be False, True, 'all' or a sequence"):
        idf.Experiment(t=t, observations={"x": x}, zero_inputs=3)
    with pytest.raises(TypeError, match="by strings"):
        idf.Experiment(t=t, observations={"x": x}, zero_inputs=("F1", 2))
    e = idf.Experiment(t=t, observations={"x": x}, inputs={"F1": columns["F1"]}, zero_inputs=("F3",))
    with pytest.raises(ValueError, match=r"zero_inputs names 'F3'.*valid inputs: \['F1', 'F2'\]"):
        e.check_against(cart)


def test_system_without_inputs_needs_no_declaration(columns):
    free = jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        coordinates=("x",),
        parameters={"m": 1.0, "k": 4.0},
        name="free_oscillator",
    )
    e = idf.Experiment(t=columns["t"], observations={"x": columns["x"]})
    assert e.missing_inputs(free) == ()
    assert e.arrays(free)["u"].shape == (N, 0)


def test_synthetic_experiments_give_every_input(cart, pend):
    """synthetic_experiment satisfies the rule: every input of the system is a column, also in a free
    response (zeros, given explicitly)."""
    for system in (cart, pend):
        for kw in ({}, {"free_response": True}):
            e = idf.synthetic_experiment(system, duration=0.5, rate=20.0, **kw)
            assert set(e.inputs) == set(system.inputs) and e.zero_inputs is False
            e.check_against(system)
    e = idf.synthetic_experiment(cart, duration=0.5, rate=20.0, free_response=True)
    np.testing.assert_array_equal(e.arrays(cart)["u"], np.zeros((11, 2)))


def test_csv_missing_input_column_names_file_and_fix(cart, columns, tmp_path):
    p = _write(tmp_path / "no_f2.csv", "t,x,F1\n0,0.1,1\n0.1,0.2,1\n0.2,0.3,1\n")
    with pytest.raises(ValueError) as err:
        idf.Experiment.from_csv(p, system=cart)
    msg = str(err.value)
    assert msg.startswith(f"{p}: ") and "['F2']" in msg and "zero_inputs=('F2',)" in msg and "--zero-inputs" in msg
    e = idf.Experiment.from_csv(p, system=cart, zero_inputs=("F2",))
    np.testing.assert_array_equal(e.arrays(cart)["u"], [[1.0, 0.0]] * 3)
    e = idf.Experiment.from_csv(p, system=cart, zero_inputs=True)
    np.testing.assert_array_equal(e.arrays(cart)["u"], [[1.0, 0.0]] * 3)
    with pytest.raises(ValueError, match=rf"{re.escape(str(p))}: input\(s\) \['F1'\] are both given"):
        idf.Experiment.from_csv(p, system=cart, zero_inputs=("F1", "F2"))
    # without a system the reader cannot know the inputs; the declaration is kept for the fit
    e = idf.Experiment.from_csv(_write(tmp_path / "x.csv", "t,x\n0,0.1\n0.1,0.2\n0.2,0.3\n"), zero_inputs=True)
    assert e.missing_inputs(cart) == ()


def test_zero_inputs_round_trips(cart, columns, tmp_path):
    t, x = columns["t"], columns["x"]
    for zero in (True, ("F2",)):
        e = idf.Experiment(t=t, observations={"x": x}, inputs={"F1": columns["F1"]}, zero_inputs=zero)
        e.to_npz(tmp_path / "z.npz")
        back = idf.Experiment.from_npz(tmp_path / "z.npz")
        assert back.zero_inputs == zero
        np.testing.assert_array_equal(back.arrays(cart)["u"], e.arrays(cart)["u"])
    # to_csv writes the inputs declared zero as columns of zeros: the file stands on its own
    e = idf.Experiment(t=t, observations={"x": x}, inputs={"F1": columns["F1"]}, zero_inputs=("F2",))
    e.to_csv(tmp_path / "z.csv")
    back = idf.Experiment.from_csv(tmp_path / "z.csv", system=cart)
    assert back.zero_inputs is False and list(back.inputs) == ["F1", "F2"]
    np.testing.assert_array_equal(back.arrays(cart)["u"], e.arrays(cart)["u"])


# ---------------------------------------------------------------------- CSV
def test_csv_round_trip(cart, exp, tmp_path):
    path = tmp_path / "run.csv"
    exp.to_csv(path)
    back = idf.Experiment.from_csv(path, system=cart)
    _assert_same(exp, back)
    assert set(back.inputs) == {"F1", "F2"} and set(back.observations) == {"x", "theta", "x_dot"}
    assert sorted(os.listdir(tmp_path)) == ["run.csv"]  # no temporary files left behind


def test_csv_round_trip_without_system_keeps_all_columns(exp, tmp_path):
    path = tmp_path / "run.csv"
    exp.to_csv(path)
    back = idf.Experiment.from_csv(path)
    assert set(back.observations) == {"x", "theta", "x_dot", "F1", "F2"}
    np.testing.assert_array_equal(back.observations["F2"], exp.inputs["F2"])


def _write(path, text):
    path.write_text(text)
    return path


def test_csv_missing_t_column(cart, tmp_path):
    p = _write(tmp_path / "a.csv", "time,x\n0,1\n1,2\n2,3\n")
    with pytest.raises(ValueError, match=r"no 't' column"):
        idf.Experiment.from_csv(p, system=cart)


def test_csv_bad_number_names_the_line(cart, tmp_path):
    p = _write(tmp_path / "b.csv", "t,x,F1\n0,0.1,0\n0.1,0.2,0\n0.2,abc,0\n0.3,0.4,0\n")
    with pytest.raises(ValueError, match=r"line 4 .*not a number"):
        idf.Experiment.from_csv(p, system=cart)


def test_csv_wrong_field_count_names_the_line(tmp_path):
    p = _write(tmp_path / "c.csv", "t,x\n0,0.1\n0.1,0.2,7\n0.2,0.3\n")
    with pytest.raises(ValueError, match=r"line 3 has 3 fields but the header has 2"):
        idf.Experiment.from_csv(p)


def test_csv_unknown_column(cart, tmp_path):
    p = _write(tmp_path / "d.csv", "t,x,velocity\n0,0.1,1\n0.1,0.2,1\n0.2,0.3,1\n")
    with pytest.raises(ValueError) as err:
        idf.Experiment.from_csv(p, system=cart)
    msg = str(err.value)
    assert "velocity" in msg and "theta_dot" in msg and "F1" in msg


def test_csv_empty_and_header_only(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        idf.Experiment.from_csv(_write(tmp_path / "e.csv", ""))
    with pytest.raises(ValueError, match="no data rows"):
        idf.Experiment.from_csv(_write(tmp_path / "f.csv", "t,x\n"))


def test_csv_nan_reports_the_file_line(tmp_path):
    """Issue 16: CSV messages gave 0-based data rows for some problems and file lines for others; they
    are file lines throughout (the header is line 1; blank lines count)."""
    p = _write(tmp_path / "g.csv", "t,x\n0,0.1\n0.1,nan\n0.2,0.3\n")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: column 'x' contains NaN or inf at line 3 "):
        idf.Experiment.from_csv(p, system=jaxlag.models.cart_pendulum(), zero_inputs=True)
    p = _write(tmp_path / "h.csv", "t,x\n0,0.1\n\n0.1,0.2\n0.2,inf\n0.3,inf\n")
    with pytest.raises(ValueError, match=r"'x' contains NaN or inf at line 5 \(2 bad rows\)"):
        idf.Experiment.from_csv(p)


def test_csv_time_order_reports_file_lines(tmp_path):
    p = _write(tmp_path / "i.csv", "t,x\n0,0.1\n0.1,0.2\n0.1,0.3\n0.3,0.4\n")
    with pytest.raises(ValueError) as err:
        idf.Experiment.from_csv(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: t must be strictly increasing: line 4 has t=0.1 <= t=0.1 at line 3"), msg
    assert not re.search(r"row \d", msg), msg
    p = _write(tmp_path / "j.csv", "t,x\n\n0,0.1\n0.2,0.2\n\n0.1,0.3\n")
    with pytest.raises(ValueError, match=r"line 6 has t=0.1 <= t=0.2 at line 4"):
        idf.Experiment.from_csv(p)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: .*line 6"):
        idf.Experiment.from_csv(p, system=jaxlag.models.cart_pendulum(), zero_inputs=True)


def test_csv_other_errors_name_the_file(tmp_path):
    p = _write(tmp_path / "k.csv", "t,x\n0,0.1\n0.1,0.2\n")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: an experiment needs at least 3 samples"):
        idf.Experiment.from_csv(p)
    p = _write(tmp_path / "l.csv", "t,x\n0,0.1\n0.1,0.2\n0.2,0.3\n")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: noise given for 'theta'"):
        idf.Experiment.from_csv(p, noise={"theta": 0.1})


# ---------------------------------------------------------------------- NPZ
def test_npz_round_trip_full_content(columns, tmp_path):
    c = columns
    e = idf.Experiment(
        t=c["t"],
        observations={"x": c["x"], "theta_dot": c["theta"]},
        inputs={"F1": c["F1"]},
        noise={"x": 1e-3, "theta_dot": 0.02},
        q0=[0.05, -0.3],
        qd0=[0.1, 2.0],
        input_kind="zoh",
    )
    path = tmp_path / "run.npz"
    e.to_npz(path)
    back = idf.Experiment.from_npz(path)
    _assert_same(e, back)
    assert back.initial_state_known and back.input_kind == "zoh"
    assert sorted(os.listdir(tmp_path)) == ["run.npz"]


def test_npz_round_trip_minimal(exp, tmp_path):
    path = tmp_path / "m.npz"
    exp.to_npz(path)
    _assert_same(exp, idf.Experiment.from_npz(path))


def test_npz_missing_t(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, **{"obs:x": np.zeros(4)})
    with pytest.raises(ValueError, match=r"no 't' array"):
        idf.Experiment.from_npz(path)


# ---------------------------------------------------------------------- atomic writes
class _Boom(RuntimeError):
    pass


def _raise(*args, **kwargs):
    raise _Boom("disk full")


def test_failed_npz_write_leaves_no_file(exp, tmp_path, monkeypatch):
    monkeypatch.setattr(np, "savez", _raise)
    target = tmp_path / "out.npz"
    with pytest.raises(_Boom):
        exp.to_npz(target)
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_failed_csv_write_leaves_no_file(exp, tmp_path, monkeypatch):
    monkeypatch.setattr(np, "savetxt", _raise)
    target = tmp_path / "out.csv"
    with pytest.raises(_Boom):
        exp.to_csv(target)
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_failed_overwrite_keeps_the_old_file(exp, tmp_path, monkeypatch):
    target = tmp_path / "keep.npz"
    exp.to_npz(target)
    before = target.read_bytes()
    monkeypatch.setattr(np, "savez", _raise)
    with pytest.raises(_Boom):
        exp.to_npz(target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.npz"]


def test_atomic_write_partial_content_never_visible(tmp_path):
    target = tmp_path / "partial.txt"

    def write(fh):
        fh.write("half")
        assert not target.exists()  # nothing at the target while writing
        raise _Boom("interrupted")

    with pytest.raises(_Boom):
        experiment_module.atomic_write(target, write, text=True)
    assert not target.exists()
    assert not any(re.match(r"\.tmp-", f) for f in os.listdir(tmp_path))


def test_npz_loaded_experiment_stacks_with_original(cart, exp, tmp_path):
    """Column order is part of an experiment's structure (it fixes obs_index): a reloaded copy must stack
    with the original for fit_batch."""
    path = tmp_path / "s.npz"
    exp.to_npz(path)
    back = idf.Experiment.from_npz(path)
    assert back.observed == exp.observed
    batch = idf.stack([exp, back], cart)
    np.testing.assert_array_equal(batch["y"][0], batch["y"][1])


def test_npz_preserves_column_order_for_every_order(columns, tmp_path):
    """Deterministic version of the check above: whatever order the columns are given in, from_npz must
    return that order (a loader that iterates a set of names returns one fixed order for all of them)."""
    names = ("x", "theta", "x_dot", "theta_dot")
    lost = []
    for perm in itertools.permutations(names):
        e = idf.Experiment(t=columns["t"], observations={k: columns["theta"] * (i + 1) for i, k in enumerate(perm)})
        path = tmp_path / "p.npz"
        e.to_npz(path)
        if idf.Experiment.from_npz(path).observed != perm:
            lost.append(perm)
    assert not lost, f"from_npz reordered the columns for {len(lost)} of 24 orders, e.g. {lost[0]}"


def test_monte_carlo_batch_is_one_record_with_independent_noise(cart):
    """synthetic_experiments: experiment i is synthetic_experiment(seed=seeds[i]) (same clean record, same
    draw), and the noise around the noise-free record is N(0, σ²), independent between experiments."""
    kw = {"duration": 2.0, "rate": 50.0, "give_initial_state": True, "noise_known": True}
    sigma, seeds = 1e-2, list(range(40, 72))
    batch = idf.synthetic_experiments(cart, cart.defaults, seeds=seeds, noise=sigma, **kw)
    assert len(batch) == len(seeds)
    for i in (0, 7, len(seeds) - 1):
        _assert_same(batch[i], idf.synthetic_experiment(cart, cart.defaults, seed=seeds[i], noise=sigma, **kw))
    clean = idf.synthetic_experiment(cart, cart.defaults, noise=0.0, **{**kw, "noise_known": False})
    E = np.stack(
        [np.concatenate([e.observations[k] - clean.observations[k] for k in clean.observations]) for e in batch]
    )
    assert E.shape == (len(seeds), 2 * 101)
    # the sample standard deviation of 6464 N(0, σ²) draws is within 5 % of σ with overwhelming probability
    assert abs(E.std() / sigma - 1) < 0.05
    # pairwise correlations of independent 202-vectors: |r| < 0.35 (about 5 standard errors of 1/sqrt(202))
    C = np.corrcoef(E)
    assert np.max(np.abs(C[~np.eye(len(seeds), dtype=bool)])) < 0.35
    assert all(e.noise == {"x": sigma, "theta": sigma} for e in batch)
    np.testing.assert_array_equal(batch[3].q0, clean.q0)


@pytest.mark.parametrize("seeds", [[], [1.5, 2], [True], "ab"])
def test_monte_carlo_batch_rejects_bad_seeds(cart, seeds):
    with pytest.raises(ValueError, match="seeds must be a non-empty sequence of ints"):
        idf.synthetic_experiments(cart, seeds=seeds, duration=0.5, rate=20.0)


def test_synthetic_unknown_channel_names_the_choices(cart):
    with pytest.raises(ValueError, match=r"unknown channels \['y'\] in observe=; choose from"):
        idf.synthetic_experiment(cart, duration=0.5, rate=20.0, observe=("x", "y"))
