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
