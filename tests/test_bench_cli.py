"""The benchmark entry points' option handling and where they write, without running a benchmark.

``python -m benchmarks`` and ``jaxlag bench`` write JSON under ``benchmarks/results/`` (a quick run under
``quick/``) and touch the READMEs only with ``--update-docs``, which a quick run may not use.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import docs, suite
from benchmarks.common import finish, results_dir
from identification import cli

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- results:start -->", "<!-- results:end -->"


def one_line(err: str, prefix: str, *needles: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith(prefix), lines[0]
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def record(quick: bool = False) -> dict:
    """A small suite record shaped like all.json, with figures chosen here."""
    part = lambda name, wall: {"wall_s": wall, "tables": {}, "notes": [f"{name} note"]}  # noqa: E731
    sim, fit, grad = part("simulate", 12.4), part("fit", 30.0), part("grad", 7.6)
    sim["tables"]["throughput"] = "SIM-THROUGHPUT-TABLE"
    fit["tables"]["single"] = "FIT-SINGLE-TABLE"
    grad["tables"]["grad_times"] = "GRAD-TIMES-TABLE"
    return {
        "name": "all",
        "quick": quick,
        "started": "2031-02-03T04:05:06+00:00",
        "wall_s": 50.2,
        "waited_for_load_s": 0.0,
        "load_average_start": [1.0, 1.1, 1.2],
        "load_average_end": [2.0, 2.1, 2.2],
        "machine": {"cpu": "Test CPU", "cores": 2, "cores_usable": 2, "memory_gib": 8.0, "platform": "TestOS"},
        "versions": {k: f"{k}-v" for k in ("python", "jax", "jaxlib", "numpy", "scipy", "numba", "diffrax", "casadi")},
        "jax_flags": {"backend": "cpu", "jax_enable_x64": True, "XLA_FLAGS": ""},
        "targets": [
            {
                "name": "one LM fit",
                "goal": "faster than scipy",
                "measured": "6.6 ms",
                "ratio": 0.5,
                "passed": True,
                "note": "vs scipy",
                "status": "PASS",
            }
        ],
        "simulate": sim,
        "fit": fit,
        "grad": grad,
    }


@pytest.fixture
def checkout(tmp_path, monkeypatch):
    """A scratch 'repository root' (current directory) holding the two READMEs with stale figures."""
    (tmp_path / "benchmarks").mkdir()
    top = tmp_path / "README.md"
    bench = tmp_path / "benchmarks" / "README.md"
    top.write_text(f"# top\n\nprose before\n\n{START}\nold top figures\n{END}\n\nprose after\n")
    bench.write_text(f"# Benchmarks\n\nhow to run\n\n## Results\n\n{START}\nold bench figures\n{END}\n")
    monkeypatch.chdir(tmp_path)
    for name, quick in (("all.json", False), ("quick.json", True)):
        (tmp_path / name).write_text(json.dumps(record(quick)))
    return tmp_path, top, bench


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--update-docs", "--quick"], ["--update-docs", "--quick"]),
        (["--quick", "--update-docs", "--from", "all.json"], ["--quick"]),
        (["--update-docs", "--no-write"], ["--no-write"]),
        (["--from", "all.json"], ["--from", "--update-docs"]),
        (["--update-docs", "--from", "all.json", "--out", "d"], ["--out"]),
    ],
)
def test_refused_options_one_line_exit_2(argv, needles, capsys):
    assert suite.main(argv) == 2
    one_line(capsys.readouterr().err, "python -m benchmarks: error:", *needles)
    assert cli.main(["bench", *argv]) == 2
    one_line(capsys.readouterr().err, "jaxlag: error:", *needles)


def test_entry_points_refuse_quick_update_docs_in_a_new_process(tmp_path):
    before = {p: p.read_bytes() for p in (ROOT / "README.md", ROOT / "benchmarks" / "README.md")}
    for cmd, prefix in (
        ([sys.executable, "-m", "benchmarks"], "python -m benchmarks: error:"),
        ([sys.executable, "-m", "identification.cli", "bench"], "jaxlag: error:"),
    ):
        p = subprocess.run([*cmd, "--quick", "--update-docs"], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        one_line(p.stderr, prefix, "--quick")
        assert p.stdout == ""
    assert {p: p.read_bytes() for p in before} == before


def test_bench_help_lists_the_suite_options(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["bench", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--quick", "--out", "--update-docs", "--from", "--no-write", "--max-load"):
        assert flag in out


def test_docs_change_only_when_asked(checkout, capsys):
    root, top, bench = checkout
    stale = {top: top.read_text(), bench: bench.read_text()}

    # not asked (--from alone), a quick record, and a refused combination: neither file changes
    assert suite.main(["--from", "all.json"]) == 2
    one_line(capsys.readouterr().err, "python -m benchmarks: error:", "--from")
    assert suite.main(["--update-docs", "--from", "quick.json"]) == 2
    one_line(capsys.readouterr().err, "python -m benchmarks: error:", "quick run")
    assert cli.main(["bench", "--update-docs", "--from", "quick.json"]) == 2
    one_line(capsys.readouterr().err, "jaxlag: error:", "quick run")
    assert {p: p.read_text() for p in stale} == stale

    # asked: both sections rewritten from the stored record, the prose around them kept
    assert suite.main(["--update-docs", "--from", "all.json"]) == 0
    t, b = top.read_text(), bench.read_text()
    assert t.startswith(f"# top\n\nprose before\n\n{START}\nRun `python -m benchmarks` on 2031-02-03 (full run, 50 s")
    assert t.endswith(f"Full tables: `benchmarks/README.md`.\n{END}\n\nprose after\n")
    assert b.startswith(f"# Benchmarks\n\nhow to run\n\n## Results\n\n{START}\nRun `python -m benchmarks` on 2031")
    assert b.endswith(f"* grad note\n{END}\n")
    row = "| one LM fit | faster than scipy | 6.6 ms | 0.5 | PASS | vs scipy |"
    for text in (t, b):
        assert "old" not in text and row in text
        assert "Test CPU, 2 cores (2 usable), 8.0 GiB; TestOS" in text
        assert "at the start [1.0, 1.1, 1.2], at the end [2.0, 2.1, 2.2]" in text
    assert "SIM-THROUGHPUT-TABLE" not in t
    order = [
        b.index(s)
        for s in (
            "### Targets",
            "### Simulate",
            "SIM-THROUGHPUT-TABLE",
            "simulate note",
            "### Fit",
            "FIT-SINGLE-TABLE",
            "### Gradient cost",
            "GRAD-TIMES-TABLE",
            "grad note",
        )
    ]
    assert order == sorted(order)

    # the same record again: byte-identical files (the rewrite is a pure function of the record)
    assert suite.main(["--update-docs", "--from", "all.json"]) == 0
    assert (top.read_text(), bench.read_text()) == (t, b)


def test_update_docs_writes_both_or_neither(checkout):
    root, top, bench = checkout
    top.write_text("# top without markers\n")
    old_bench = bench.read_text()
    with pytest.raises(docs.DocsError, match="README.md must hold"):
        docs.update_docs(record())
    assert bench.read_text() == old_bench
    with pytest.raises(docs.DocsError, match="quick run"):
        docs.update_docs(record(quick=True), readme=str(bench), top_readme=str(bench))
    assert bench.read_text() == old_bench


def test_results_go_under_the_current_directory_and_quick_apart(checkout):
    root, _, _ = checkout
    assert results_dir() == str(root / "benchmarks" / "results")
    assert results_dir(quick=True) == str(root / "benchmarks" / "results" / "quick")
    assert results_dir(quick=True, out="elsewhere") == str(root / "elsewhere" / "quick")
    package = Path(suite.__file__).resolve().parent
    assert not Path(results_dir()).is_relative_to(package)

    full = finish({"quick": False, "figure": 1.0}, "fit", 0.0)
    quick = finish({"quick": True, "figure": 2.0}, "fit", 0.0)
    assert full["path"] == str(root / "benchmarks" / "results" / "fit.json")
    assert quick["path"] == str(root / "benchmarks" / "results" / "quick" / "fit.json")
    assert json.loads(Path(full["path"]).read_text())["figure"] == 1.0  # the quick run did not overwrite it
    assert json.loads(Path(quick["path"]).read_text())["figure"] == 2.0
    assert not finish({"quick": True}, "grad", 0.0, write=False).get("path")
    assert sorted(os.listdir(root / "benchmarks" / "results")) == ["fit.json", "quick"]


# ----------------------------------------------------------------------------- the C limit (benchmarks/c_limit.c)
def _numpy_rk4(P, Y0, F, h):
    """Positions (N+1, 2, B) by a plain NumPy RK4 of the closed form (benchmarks.closed_form.accel)."""
    from benchmarks.closed_form import accel

    y = [np.array(v, dtype=float) for v in Y0]
    out = [np.stack(y[:2])]
    for i in range(len(h)):
        u0, um, u1, hh = F[i], 0.5 * (F[i] + F[i + 1]), F[i + 1], h[i]

        def f(s, u):
            a, b = accel(s[0], s[1], s[2], s[3], u, *P, sin=np.sin, cos=np.cos)
            return [s[2], s[3], a, b]

        k1 = f(y, u0)
        k2 = f([a + 0.5 * hh * b for a, b in zip(y, k1, strict=True)], um)
        k3 = f([a + 0.5 * hh * b for a, b in zip(y, k2, strict=True)], um)
        k4 = f([a + hh * b for a, b in zip(y, k3, strict=True)], u1)
        y = [a + hh / 6.0 * (p + 2.0 * (q + r) + s) for a, p, q, r, s in zip(y, k1, k2, k3, k4, strict=True)]
        out.append(np.stack(y[:2]))
    return np.stack(out)


@pytest.fixture(scope="module")
def c_kernels():
    from benchmarks import c_limit

    if c_limit.compiler() is None:
        pytest.skip("no C compiler on this machine: the benchmarks report the C limit as not built")
    ks = {fl: c_limit.build(fl) for fl in c_limit.FLAVOURS}
    assert all(ks.values()), c_limit.UNAVAILABLE
    return ks


def test_c_limit_against_numpy_and_finite_differences(c_kernels):
    import platform

    rng = np.random.default_rng(3)
    B, N = 5, 200
    h = np.full(N, 0.01)
    F = 2.0 * np.sin(np.arange(N + 1) * 0.05)
    base = np.array([1.0, 0.3, 25.0, 0.2, 0.8, 9.81])
    P = base[:, None] * np.vstack([1.0 + 0.2 * rng.uniform(-1, 1, (4, B)), np.ones((2, B))])
    Y0 = np.vstack([rng.uniform(-0.1, 0.1, B), rng.uniform(-0.5, 0.5, B), np.zeros(B), rng.uniform(-1, 1, B)])
    ref = _numpy_rk4(P, Y0, F, h)
    scale = np.max(np.abs(ref))
    for fl, tol in (("ieee", 1e-12), ("fast", 1e-10)):
        for threads in (1, 2):
            out = c_kernels[fl].simulator(P, Y0, F, h, threads)()
            assert np.max(np.abs(out - ref)) <= tol * scale, (fl, threads)
    # the residual of one trajectory, and J^T r, J^T J against central differences of the NumPy residual
    k = c_kernels["ieee"]
    y = ref[:, :, 0] + 1e-3 * rng.standard_normal((N + 1, 2))
    z = np.concatenate([np.log(P[:4, 0]), Y0[:, 0]])

    def r_np(z):
        Pz = np.concatenate([np.exp(z[:4]), base[4:]])[:, None]
        return (y - _numpy_rk4(Pz, z[4:, None], F, h)[:, :, 0]).ravel()

    assert np.max(np.abs(k.residual(F, h, y, 0.8, 9.81)(z) - r_np(z))) <= 1e-12 * scale
    J = np.stack([(r_np(z + e) - r_np(z - e)) / 2e-6 for e in 1e-6 * np.eye(8)], axis=1)
    cost, g, H = k.normal(F, h, y[:, :, None], 0.8, 9.81)(z[:, None])
    r = r_np(z)
    assert cost[0] == pytest.approx(0.5 * r @ r, rel=1e-12)
    assert np.max(np.abs(g[0] - J.T @ r)) <= 1e-6 * np.max(np.abs(J.T @ r))
    assert np.max(np.abs(H[0] - J.T @ J)) <= 1e-6 * np.max(np.abs(J.T @ J))
    # LM from 20 % off recovers the parameters of noise-free data (two elements, masked lock-step)
    Yd = np.ascontiguousarray(ref[:, :, :2])
    Z0 = np.vstack([np.log(P[:4, :2]) + np.log(1.2), Y0[:, :2] + 0.01])
    fit = c_kernels["fast"].lm(F, h, Yd, 0.8, 9.81, nthreads=2)(Z0)
    assert np.all(fit["status"] > 0), fit["status"]
    np.testing.assert_allclose(np.exp(fit["z"][:4]), P[:4, :2], rtol=1e-7)
    # the fast-math build calls libmvec's vector sin/cos and leaves the process's subnormals alone
    if platform.machine() == "x86_64" and platform.libc_ver()[0] == "glibc":
        assert c_kernels["fast"].vector_math_symbols, c_kernels["fast"].info()
        assert c_kernels["fast"].vectorized_loops
    assert np.array([5e-324]) * 1.0 != 0.0  # no flush-to-zero: crtfastmath.o is not linked in
