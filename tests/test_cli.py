"""The `jaxlag` command line: real subprocesses, exit codes, one-line errors, files written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import pytest

TRUTH = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3}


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
def test_bad_input_one_line(args, needles, csv_path):
    args = [str(csv_path) if a == "DATA" else a for a in args]
    code, _, err = run(*args, cwd=csv_path.parent)
    assert_one_line_error(code, err, *needles)


def test_bad_csv_rows(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,theta,F1,F2\n0,0,0,0,0\n0.1,0,0,0,0\n0.1,0,0,0,0\n0.3,0,0,0,0\n")
    code, _, err = run("fit", str(bad), "--model", "cart_pendulum", cwd=tmp_path)
    assert_one_line_error(code, err, "strictly increasing", "row 2")
    nan = tmp_path / "nan.csv"
    nan.write_text("t,x,theta,F1,F2\n0,0,0,0,0\n0.1,nan,0,0,0\n0.2,0,0,0,0\n0.3,0,0,0,0\n")
    code, _, err = run("fit", str(nan), "--model", "cart_pendulum", cwd=tmp_path)
    assert_one_line_error(code, err, "'x'", "row 1")
    col = tmp_path / "col.csv"
    col.write_text("t,y,F1\n0,0,0\n0.1,0,0\n0.2,0,0\n")
    code, _, err = run("fit", str(col), "--model", "cart_pendulum", cwd=tmp_path)
    assert_one_line_error(code, err, "'y'")


def test_demo_writes_result_and_plot(tmp_path):
    code, out, err = run("demo", "--out", str(tmp_path / "demo"), cwd=tmp_path)
    assert code == 0, err
    res = json.loads((tmp_path / "demo" / "demo_result.json").read_text())
    assert res["converged"] and res["identifiable"]
    for k, v in TRUTH.items():
        lo, hi = res["ci95"][k]
        assert lo < res["params"][k] < hi
        assert abs(res["params"][k] - v) < 5 * res["stderr"][k]
    png = (tmp_path / "demo" / "demo_fit.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "compile" in out and "fit" in out and "m1" in out
