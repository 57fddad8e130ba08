"""The `jaxlag` command line: real subprocesses, exit codes, one-line errors, files written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import jaxlag
from identification import cli
from identification._program import compile_count

TRUTH = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3}
TESTS = Path(__file__).resolve().parent
USER_FILE = TESTS / "user_models" / "my_model.py"
USER_SPEC = f"{USER_FILE}:mass_spring_damper"
USER_TRUTH = {"m": 2.0, "c": 0.8, "k": 50.0}  # tests/user_models/my_model.py's defaults, written out


CACHE = tempfile.mkdtemp(prefix="jaxlag-cli-cache-")


def run(*args, cwd=None, timeout=240):
    env = dict(os.environ)
    env["JAXLAG_CACHE_DIR"] = CACHE  # never inside the repository
    p = subprocess.run(
        [sys.executable, "-m", "identification.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env=env,
    )
    return p.returncode, p.stdout, p.stderr


def assert_one_line_error(code, err, *needles):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("jaxlag: error:")
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture(scope="module")
def csv_path(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    path = d / "data.csv"
    code, out, err = run(
        "simulate",
        "--model",
        "cart_pendulum",
        "--out",
        str(path),
        "--noise",
        "1e-3",
        "--duration",
        "5",
        "--rate",
        "50",
        cwd=d,
    )
    assert code == 0, err
    assert path.exists()
    return path


def test_help_and_no_command():
    code, out, _ = run("--help")
    assert code == 0 and "demo" in out and "fit" in out and "simulate" in out
    code, out, _ = run()
    assert code == 2


def test_simulate_writes_header_and_rows(csv_path):
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "t,x,theta,F1,F2"
    data = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert data.shape == (251, 5)
    assert np.all(np.diff(data[:, 0]) > 0)
    assert np.std(data[:, 3]) > 0.1  # the default multisine excitation is there


def test_fit_json_recovers_truth(csv_path, tmp_path):
    out = tmp_path / "res.json"
    code, stdout, err = run(
        "fit",
        str(csv_path),
        "--model",
        "cart_pendulum",
        "--free",
        "m1,m2,k,b",
        "--fixed",
        "l=0.8,g=9.81",
        "--guess",
        "m1=1.4,m2=0.35,k=28,b=0.21",
        "--json",
        "--out",
        str(out),
    )
    assert code == 0, err
    res = json.loads(stdout)
    assert res["converged"] and res["identifiable"]
    for k, v in TRUTH.items():
        assert abs(res["params"][k] - v) < 5 * res["stderr"][k] + 1e-12, (k, res["params"][k], res["stderr"][k])
    assert json.loads(out.read_text())["params"] == res["params"]
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]


@pytest.mark.parametrize(
    "args,needles",
    [
        (["fit", "DATA", "--model", "nope"], ["unknown model", "cart_pendulum"]),
        (["fit", "DATA", "--model", "cart_pendulum", "--guess", "m3=1"], ["m3", "m1", "k"]),
        (["fit", "DATA", "--model", "cart_pendulum", "--fixed", "l=abc"], ["not a number"]),
        (["fit", "missing.csv", "--model", "cart_pendulum"], ["not found"]),
        (["fit", "DATA", "--model", "cart_pendulum", "--free", "m1", "--guess", "m1=-1"], ["positive"]),
        (["simulate", "--model", "cart_pendulum", "--out", "x.csv", "--params", "m9=1"], ["m9"]),
    ],
)
def test_bad_input_one_line(args, needles, csv_path, capsys):
    args = [str(csv_path) if a == "DATA" else a for a in args]
    code, _, err, compiled = main_run(capsys, *args)
    assert_one_line_error(code, err, *needles)
    assert compiled == 0


def test_user_error_in_a_real_process(tmp_path):
    missing = tmp_path / "missing.csv"
    code, out, err = run("fit", str(missing), "--model", "cart_pendulum", "--out", str(tmp_path / "r.json"))
    assert_one_line_error(code, err, str(missing), "not found")
    assert out == "" and not (tmp_path / "r.json").exists()


def test_bad_csv_rows_name_the_file_and_its_lines(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,theta,F1,F2\n0,0,0,0,0\n0.1,0,0,0,0\n0.1,0,0,0,0\n0.3,0,0,0,0\n")
    code, _, err, _ = main_run(capsys, "fit", bad, "--model", "cart_pendulum")
    assert_one_line_error(code, err, str(bad), "strictly increasing", "line 4", "line 3")
    nan = tmp_path / "nan.csv"
    nan.write_text("t,x,theta,F1,F2\n0,0,0,0,0\n0.1,nan,0,0,0\n0.2,0,0,0,0\n0.3,0,0,0,0\n")
    code, _, err, _ = main_run(capsys, "fit", nan, "--model", "cart_pendulum")
    assert_one_line_error(code, err, str(nan), "'x'", "line 3")
    col = tmp_path / "col.csv"
    col.write_text("t,y,F1\n0,0,0\n0.1,0,0\n0.2,0,0\n")
    code, _, err, _ = main_run(capsys, "fit", col, "--model", "cart_pendulum")
    assert_one_line_error(code, err, str(col), "'y'")
    assert "y' is not" not in err


# ---------------------------------------------------------------------- in-process helpers
@pytest.fixture
def no_work(monkeypatch):
    """Make any fit or simulation fail the test: user errors must be found before either starts."""
    import identification
    import identification.synthetic

    def boom(*a, **k):
        raise AssertionError("the command started a fit or simulation before reporting the user error")

    monkeypatch.setattr(identification, "fit", boom)
    monkeypatch.setattr(identification, "synthetic_experiment", boom)
    monkeypatch.setattr(identification.synthetic, "synthetic_experiment", boom)


def main_run(capsys, *args):
    """``cli.main`` in this process (no persistent cache): exit code, stdout, stderr, fit compilations."""
    args = [str(a) for a in args]
    if args and args[0] in ("fit", "simulate", "demo"):
        args.append("--no-cache")
    before = compile_count()
    code = cli.main(args)
    out, err = capsys.readouterr()
    return code, out, err, compile_count() - before


def _unwritable_folder(tmp_path) -> Path:
    """A folder in which no file can be created (chmod 555; as root, whom chmod does not stop: /sys)."""
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o555)
    for cand in (ro, Path("/sys")):
        try:
            fd, p = tempfile.mkstemp(dir=cand)
        except OSError:
            return cand
        os.close(fd)
        os.unlink(p)
    pytest.skip("no unwritable folder on this machine (root without /sys)")


@pytest.fixture(scope="module")
def user_csv(tmp_path_factory):
    """`jaxlag simulate` of the user model of tests/user_models, given as path/to/file.py:factory."""
    d = tmp_path_factory.mktemp("user")
    path = d / "msd.csv"
    code, out, err = run(
        "simulate",
        "--model",
        USER_SPEC,
        "--out",
        str(path),
        "--noise",
        "1e-4",
        "--duration",
        "6",
        "--rate",
        "50",
        cwd=d,
    )
    assert code == 0, err
    assert "wrote" in out and str(path) in out
    return path


# ---------------------------------------------------------------------- messages
def test_one_line_messages_keep_their_quotes():
    assert cli._one_line(KeyError("F3")) == "no entry 'F3'"
    assert cli._one_line(ValueError("'y' is not in list")) == "'y' is not in list"
    assert cli._one_line(ValueError("first\n  second")) == "first second"
    assert cli._one_line(jaxlag.ParameterError("m: params lack ['k']")) == "m: params lack ['k']"


# ---------------------------------------------------------------------- models
CART_TABLE = {  # jaxlag/models/cart_pendulum.py's documented defaults and units, written out
    "m1": (1.0, "kg"),
    "m2": (0.5, "kg"),
    "k": (20.0, "N/m"),
    "b": (0.3, "N s/m"),
    "l": (0.8, "m"),
    "g": (9.81, "m/s^2"),
}


def test_models_json_lists_the_registry(capsys):
    from jaxlag.models import REGISTRY

    code, out, err, _ = main_run(capsys, "models", "--json")
    assert code == 0, err
    listed = json.loads(out)
    assert [d["name"] for d in listed] == list(REGISTRY)
    cart = next(d for d in listed if d["name"] == "cart_pendulum")
    assert {p["name"]: (p["default"], p["unit"]) for p in cart["parameters"]} == CART_TABLE
    assert cart["coordinates"] == [{"name": "x", "unit": "m"}, {"name": "theta", "unit": "rad"}]
    assert cart["inputs"] == [{"name": "F1", "unit": "N"}, {"name": "F2", "unit": "N"}]
    assert cart["excitation"] is True and cart["description"]
    for d in listed:
        system = REGISTRY[d["name"]]()
        assert [p["name"] for p in d["parameters"]] == list(system.parameter_names)
        assert [c["name"] for c in d["coordinates"]] == list(system.coordinates)
        assert all(p["unit"] for p in d["parameters"]), d["name"]  # the library documents every unit


def test_models_text_and_user_model(capsys):
    from jaxlag.models import REGISTRY

    code, out, err, _ = main_run(capsys, "models")
    assert code == 0, err
    for name in REGISTRY:
        assert f"\n{name}" in "\n" + out
    assert "x [m], theta [rad]" in out and "9.81" in out and "m/s^2" in out
    code, out, err, _ = main_run(capsys, "models", USER_SPEC, "--json")
    assert code == 0, err
    (d,) = json.loads(out)
    assert d["name"] == USER_SPEC and d["system"] == "mass_spring_damper"
    assert {p["name"]: (p["default"], p["unit"]) for p in d["parameters"]} == {
        "m": (2.0, "kg"),
        "c": (0.8, "N s/m"),
        "k": (50.0, "N/m"),
    }
    code, out, err, _ = main_run(capsys, "models", f"{USER_FILE}:without_defaults")
    assert code == 0 and "no default" in out
    code, _, err, _ = main_run(capsys, "models", "nope")
    assert_one_line_error(code, err, "unknown model 'nope'", "cart_pendulum", "pkg.module:factory")


# ---------------------------------------------------------------------- user errors, before any work
def _bad_files(tmp: Path) -> dict[str, Path]:
    files = {}
    files["binary"] = tmp / "data.npz"
    files["binary"].write_bytes(b"PK\x03\x04\x00\x00\x00binary\x00\x01\x02")
    files["latin1"] = tmp / "latin1.csv"
    files["latin1"].write_bytes("t,x,theta,F1,F2\n0,0,0,0,0\n0.1,0,0,0,0 # café\n".encode("latin-1"))
    files["json"] = tmp / "result.json"
    files["json"].write_text('{\n  "params": {"m1": 1.0}\n}\n')
    files["empty"] = tmp / "empty.csv"
    files["empty"].write_text("\n\n")
    files["noF2"] = tmp / "noF2.csv"
    files["noF2"].write_text("t,x,theta,F1\n0,0,0,0\n0.1,0,0,0\n0.2,0,0,0\n0.3,0,0,0\n")
    return files


USER_ERROR_CASES = [
    # --model: user factories that cannot be used
    (["fit", "DATA", "--model", "no_such_mod:f"], ["no_such_mod:f", "no module named 'no_such_mod'"]),
    (["fit", "DATA", "--model", "USERFILE:nope"], ["my_model.py:nope", "no attribute 'nope'", "mass_spring_damper"]),
    (["fit", "DATA", "--model", "USERFILE:NOT_CALLABLE"], ["NOT_CALLABLE", "not callable (type int)"]),
    (["fit", "DATA", "--model", "USERFILE:returns_a_dict"], ["returns_a_dict", "returned a dict"]),
    (["fit", "DATA", "--model", "USERFILE:needs_an_argument"], ["needs_an_argument()", "TypeError", "without"]),
    (["fit", "DATA", "--model", "USERFILE:raises"], ["raises()", "RuntimeError", "this factory is broken"]),
    (["fit", "DATA", "--model", "no/such/file.py:f"], ["no/such/file.py", "not found"]),
    (["fit", "DATA", "--model", "TMP:f"], ["is not a file"]),
    (["fit", "DATA", "--model", "USERFILE:without_defaults"], ["without_defaults", "no default", "--guess"]),
    (["simulate", "--model", "USERFILE:without_defaults", "--out", "TMP/x.csv"], ["no default", "--params"]),
    # outputs
    (["fit", "DATA", "--model", "cart_pendulum", "--out", "TMP/missing/res.json"], ["TMP/missing", "does not exist"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--out", "TMP"], ["--out", "TMP", "is a directory"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--out", "RO/res.json"], ["RO/res.json", "cannot write"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--plot", "TMP/missing/fit.png"], ["--plot", "TMP/missing"]),
    (["simulate", "--model", "cart_pendulum", "--out", "TMP/missing/x.csv"], ["TMP/missing/x.csv", "does not exist"]),
    (["simulate", "--model", "cart_pendulum", "--out", "RO/x.csv"], ["RO/x.csv", "cannot write"]),
    (["demo", "--out", "DATA"], ["DATA", "is a file, not a folder"]),
    (["demo", "--out", "RO/demo"], ["RO/demo", "cannot"]),
    # data files
    (["fit", "TMP", "--model", "cart_pendulum"], ["data file 'TMP'", "is a directory"]),
    (["fit", "F:binary", "--model", "cart_pendulum"], ["F:binary", "binary"]),
    (["fit", "F:latin1", "--model", "cart_pendulum"], ["F:latin1", "not UTF-8", "line 3", "0xe9"]),
    (["fit", "F:json", "--model", "cart_pendulum"], ["F:json", "not a CSV file"]),
    (["fit", "F:empty", "--model", "cart_pendulum"], ["F:empty", "empty"]),
    (["fit", "F:noF2", "--model", "cart_pendulum"], ["F:noF2", "'F2'", "--zero-inputs F2"]),
    (["fit", "F:noF2", "--model", "cart_pendulum", "--zero-inputs", "F1,F2"], ["F:noF2", "['F1']", "has a column"]),
    (["fit", "F:noF2", "--model", "cart_pendulum", "--zero-inputs", "F9"], ["--zero-inputs", "'F9'", "F1"]),
    # fit options
    (["fit", "DATA", "--model", "cart_pendulum", "--positive", "m9"], ["--positive", "'m9'"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--free", "m1,k", "--positive", "l"], ["--positive", "not free"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--max-iter", "0"], ["--max-iter", "0"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--q0", "0.1"], ["--q0", "2 values", "theta"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--q0", "0.1,0"], ["--q0", "--qd0"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--segments", "4"], ["--segments", "--shooting multiple"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--shooting", "multiple", "--segments", "0"], ["--segments", "0"]),
    (["fit", "DATA", "--model", "cart_pendulum", "--free", "m1", "--fixed", "m1=1"], ["m1", "--free", "--fixed"]),
    # simulate options (the --observe message was garbled to "y' is not in list")
    (["simulate", "--model", "cart_pendulum", "--out", "TMP/x.csv", "--observe", "y"], ["--observe", "'y'", "x_dot"]),
    (["simulate", "--model", "cart_pendulum", "--out", "TMP/x.csv", "--duration", "-1"], ["--duration", "-1"]),
]


@pytest.mark.parametrize("args,needles", USER_ERROR_CASES)
def test_user_error_one_line_before_any_work(args, needles, csv_path, tmp_path, capsys, no_work):
    ro = _unwritable_folder(tmp_path)
    files = _bad_files(tmp_path)

    def fill(a: str) -> str:
        a = a.replace("USERFILE", str(USER_FILE)).replace("DATA", str(csv_path))
        a = a.replace("RO", str(ro)).replace("TMP", str(tmp_path))
        return str(files[a[2:]]) if a.startswith("F:") else a

    args, needles = [fill(a) for a in args], [fill(n) for n in needles]
    code, out, err, compiled = main_run(capsys, *args)
    assert_one_line_error(code, err, *needles)
    assert compiled == 0
    assert "codec" not in err and "is not in list" not in err
    assert not [f for f in os.listdir(tmp_path) if f.startswith((".tmp-", ".jaxlag-probe-"))]


def test_module_form_user_model_from_the_current_directory(monkeypatch, capsys):
    monkeypatch.chdir(TESTS)
    system = cli.load_model("user_models.my_model:mass_spring_damper")
    assert system.name == "mass_spring_damper" and system.inputs == ("F",)
    code, _, err, _ = main_run(capsys, "models", "user_models.my_model:absent")
    assert_one_line_error(code, err, "user_models.my_model:absent", "module 'user_models.my_model'", "absent")


# ---------------------------------------------------------------------- user model, end to end
def test_simulate_user_model_writes_its_columns(user_csv):
    lines = user_csv.read_text().splitlines()
    assert lines[0] == "t,x,F"
    data = np.loadtxt(user_csv, delimiter=",", skiprows=1)
    assert data.shape == (301, 3)
    t = data[:, 0]
    force = 3.0 * np.sin(2 * np.pi * 0.7 * t) + 2.0 * np.sin(2 * np.pi * 1.9 * t + 0.4)  # the module's excitation
    np.testing.assert_allclose(data[:, 2], force, rtol=0, atol=1e-12)
    assert abs(data[0, 1] - 0.02) < 1e-3  # the model's q0, plus noise 1e-4


def _close_to_truth(res, truth):
    for k, v in truth.items():
        assert abs(res["params"][k] - v) < 5 * res["stderr"][k] + 1e-12, (k, res["params"][k], res["stderr"][k])
        assert abs(res["params"][k] / v - 1) < 1e-2, (k, res["params"][k])


def test_fit_user_model_module_form(user_csv, tmp_path):
    out, png = tmp_path / "res.json", tmp_path / "fit.png"
    code, stdout, err = run(
        "fit",
        str(user_csv),
        "--model",
        "user_models.my_model:mass_spring_damper",
        "--guess",
        "m=2.6,c=0.55,k=35",
        "--positive",
        "m,c,k",
        "--max-iter",
        "200",
        "--json",
        "--out",
        str(out),
        "--plot",
        str(png),
        cwd=TESTS,
    )
    assert code == 0, err
    res = json.loads(stdout)
    assert res["converged"] and res["identifiable"]
    _close_to_truth(res, USER_TRUTH)
    assert res["settings"]["max_iter"] == 200 and res["settings"]["method"] == "lm"
    assert res["settings"]["transforms"] == {"m": "log", "c": "log", "k": "log"}
    assert res["units"] == {"m": "kg", "c": "N s/m", "k": "N/m", "x": "m", "F": "N"}
    assert json.loads(out.read_text())["params"] == res["params"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fit_user_model_known_initial_state_multiple_shooting(user_csv):
    code, stdout, err = run(
        "fit",
        str(user_csv),
        "--model",
        USER_SPEC,
        "--guess",
        "m=2.6,c=0.55,k=35",
        "--q0",
        "0.02",
        "--qd0",
        "0",
        "--shooting",
        "multiple",
        "--segments",
        "3",
        "--positive",
        "none",
        "--json",
        cwd=user_csv.parent,
    )
    assert code == 0, err
    res = json.loads(stdout)
    assert res["converged"]
    _close_to_truth(res, USER_TRUTH)
    s = res["settings"]
    assert s["shooting"] == "multiple" and s["segments"] == [3]
    assert s["estimate_initial_state"] == [False] and s["transforms"] == {"m": "none", "c": "none", "k": "none"}
    assert res["initial_states"][0]["q0"] == [0.02] and res["initial_states"][0]["qd0"] == [0.0]


def test_fit_flags_reach_the_fit(csv_path, monkeypatch, capsys):
    import identification
    from identification.methods import GradientDescent, MultipleShooting

    seen = {}

    def spy(system, data, **kw):
        seen.update(kw, system=system, data=data)
        raise RuntimeError("spy: stop here")

    monkeypatch.setattr(identification, "fit", spy)
    args = ["fit", csv_path, "--model", "cart_pendulum", "--free", "m1,k", "--method", "gd", "--max-iter", "3"]
    args += ["--positive", "k", "--shooting", "multiple", "--segments", "5", "--no-polish"]
    args += ["--continuity-weight", "3", "--q0", "0.05,0.2", "--qd0", "0,-0.5", "--substeps", "2"]
    code, _, err, _ = main_run(capsys, *args)
    assert code == 1 and "spy: stop here" in err  # an unexpected failure: exit 1, one line
    assert seen["method"] == GradientDescent(max_iter=3)
    assert seen["shooting"] == MultipleShooting(segments=5, continuity_weight=3.0, polish=False)
    assert seen["positive"] == ("k",) and seen["substeps"] == 2
    assert seen["guess"] == {"m1": 1.0, "k": 20.0}  # the model's defaults
    assert seen["fixed"] == {"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81}
    np.testing.assert_array_equal(seen["data"].q0, [0.05, 0.2])
    np.testing.assert_array_equal(seen["data"].qd0, [0.0, -0.5])
    code, _, err, _ = main_run(capsys, "fit", csv_path, "--model", "cart_pendulum", "--positive", "none")
    assert seen["positive"] == () and seen["data"].q0 is None and seen["method"].name == "lm"
    code, _, err, _ = main_run(capsys, "fit", csv_path, "--model", "cart_pendulum", "--method", "ipopt")
    assert seen["method"].name == "ipopt" and isinstance(seen["shooting"], MultipleShooting)
    assert seen["positive"] == "auto"


def test_fit_with_zero_inputs(csv_path, tmp_path):
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "t,x,theta,F1,F2"
    f2 = np.array([float(ln.split(",")[4]) for ln in lines[1:]])
    assert np.all(f2 == 0.0)  # the default excitation has F2 = 0: dropping the column loses nothing
    no_f2 = tmp_path / "noF2.csv"
    no_f2.write_text("\n".join(",".join(ln.split(",")[:4]) for ln in lines) + "\n")
    code, stdout, err = run(
        "fit",
        str(no_f2),
        "--model",
        "cart_pendulum",
        "--fixed",
        "l=0.8,g=9.81",
        "--guess",
        "m1=1.4,m2=0.35,k=28,b=0.21",
        "--zero-inputs",
        "F2",
        "--json",
        cwd=tmp_path,
    )
    assert code == 0, err
    res = json.loads(stdout)
    assert res["converged"]
    for k, v in TRUTH.items():
        assert abs(res["params"][k] - v) < 5 * res["stderr"][k], (k, res["params"][k])


# ---------------------------------------------------------------------- demo and its figure
def test_fit_figure_one_residual_panel_per_channel_in_its_unit():
    t = np.linspace(0.0, 10.0, 1001)
    rng = np.random.default_rng(1)
    pred = {"x": 0.1 * np.sin(t), "theta": 0.3 * np.cos(2 * t)}
    meas = {k: v + 1e-3 * rng.standard_normal(t.size) for k, v in pred.items()}
    fig = cli.fit_figure(t, meas, pred, units={"x": "m", "theta": "rad"}, sigma={"x": 1e-3, "theta": 1e-3})
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["x [m]", "theta [rad]", "residual [mm]", "residual [mrad]"]
    for j, k in enumerate(("x", "theta")):
        top, bot = fig.axes[j], fig.axes[2 + j]
        fitted, measured = top.get_lines()
        np.testing.assert_array_equal(measured.get_ydata(), meas[k])
        np.testing.assert_array_equal(fitted.get_ydata(), pred[k])
        assert measured.get_marker() == "." and measured.get_zorder() > fitted.get_zorder()  # dots in front
        assert fitted.get_linewidth() < 1.5
        (res_line,) = [ln for ln in bot.get_lines() if ln.get_marker() == "."]
        np.testing.assert_allclose(res_line.get_ydata(), 1e3 * (meas[k] - pred[k]), rtol=1e-12)
        (band,) = bot.patches  # the ±σ band, in the panel's unit (mm, mrad)
        np.testing.assert_allclose([band.get_y(), band.get_y() + band.get_height()], [-1.0, 1.0], rtol=1e-12)
    with pytest.raises(ValueError, match="'theta'"):
        cli.fit_figure(t, meas, {"x": pred["x"]})


def test_demo_writes_result_units_and_plot(tmp_path):
    code, out, err = run("demo", "--out", str(tmp_path / "demo"), cwd=tmp_path)
    assert code == 0, err
    res = json.loads((tmp_path / "demo" / "demo_result.json").read_text())
    assert res["converged"] and res["identifiable"]
    for k, v in TRUTH.items():
        lo, hi = res["ci95"][k]
        assert lo < res["params"][k] < hi
        assert abs(res["params"][k] - v) < 5 * res["stderr"][k]
    assert {k: res["units"][k] for k in CART_TABLE} == {k: u for k, (_, u) in CART_TABLE.items()}
    assert res["units"]["x"] == "m" and res["units"]["theta"] == "rad"
    png = (tmp_path / "demo" / "demo_fit.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert width > height > 300  # two channel columns side by side, measured over residual
    assert "compile" in out and "fit" in out and "m1" in out
    assert not [f for f in os.listdir(tmp_path / "demo") if f.startswith((".tmp-", ".jaxlag-probe-"))]
