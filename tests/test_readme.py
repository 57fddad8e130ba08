"""README.md is pasted as a newcomer would paste it, and its facts are the code's facts.

* Every ```python block runs as pasted, in order, in one namespace (a reader pastes them into one
  session), in a new interpreter whose working directory is an empty temporary folder. Afterwards the
  user-defined system of the README is checked against the library's cart-pendulum by simulating both.
* The README starts with exactly the two commands of the project (install + demo, install + tests).
* The model table between ``<!-- models:start -->`` and ``<!-- models:end -->`` is the one that
  :func:`model_table` renders from ``jaxlag.models.REGISTRY`` (coordinates, inputs, parameters with
  defaults and units). ``python tests/test_readme.py`` prints it, ``--write`` puts it into README.md.
* The CSV example of the README reads with ``Experiment.from_csv`` for the model it names.
* Every ``jaxlag <command>`` named in the README exists (``jaxlag <command> --help`` exits 0), every
  ``--flag`` on such a command line is an option of that command, and every other ``--flag`` named in
  the README is an option of some jaxlag command.
* The extras table names every optional-dependency group of ``pyproject.toml`` and its packages.
* The benchmark summary between the results markers is what ``benchmarks/docs.py`` renders from the
  stored full run (``benchmarks/results/all.json``): generated, never edited by hand.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MODELS_START, MODELS_END = "<!-- models:start -->", "<!-- models:end -->"
FIRST_LINES = (
    "# jaxlag\n\n```bash\npython -m pip install . && jaxlag demo\n"
    'python -m pip install ".[test]" && python -m pytest -q\n```\n'
)

_FENCE = re.compile(r"^(?P<indent>[ ]*)```(?P<lang>[\w-]*)[ ]*\n(?P<body>.*?)^(?P=indent)```[ ]*$", re.M | re.S)


def code_blocks(text: str, lang: str | None = None) -> list[tuple[int, str, str]]:
    """The fenced code blocks of a markdown text, in order.

    Args:
        text: the markdown.
        lang: keep only blocks of this info string (e.g. ``"python"``); ``None`` keeps every block.

    Returns:
        ``(first line number of the body (1-based), language, dedented body)`` per block.
    """
    out = []
    for m in _FENCE.finditer(text):
        if lang is None or m["lang"] == lang:
            line = text.count("\n", 0, m.start("body")) + 1
            out.append((line, m["lang"], textwrap.dedent(m["body"])))
    return out


def _section(text: str, start: str, end: str) -> str:
    assert text.count(start) == 1 and text.count(end) == 1, f"README.md must hold {start} and {end} once each"
    i, j = text.index(start) + len(start), text.index(end)
    assert i <= j, f"{start} must come before {end}"
    return text[i:j]


# ---------------------------------------------------------------------------------------------- the model table
def _fmt(v: float) -> str:
    return f"{float(v):g}"


def _unit(unit: str | None) -> str:
    if not unit:
        return ""
    return " (dimensionless)" if unit == "1" else f" {unit}"


def _names_with_units(names, units) -> str:
    if not names:
        return "none"
    return ", ".join(f"`{n}` [{units[n]}]" if units.get(n) else f"`{n}`" for n in names)


def model_table() -> str:
    """The README's model table, rendered from ``jaxlag.models.REGISTRY`` (each factory called with defaults).

    Returns:
        Markdown: one row per model with its coordinates and inputs (with units) and every parameter
        as ``name = default unit`` (defaults to 6 significant digits), ending in a newline.
    """
    import jaxlag

    rows = [
        "| model | coordinates | inputs | parameters (default and unit) |",
        "| :--- | :--- | :--- | :--- |",
    ]
    for name, factory in jaxlag.models.REGISTRY.items():
        s = factory()
        params = ", ".join(f"`{k}` = {_fmt(v)}{_unit(s.units.get(k))}" for k, v in s.defaults.items())
        rows.append(
            f"| `{name}()` | {_names_with_units(s.coordinates, s.units)} | "
            f"{_names_with_units(s.inputs, s.units)} | {params} |"
        )
    return "\n".join(rows) + "\n"


def test_model_table_matches_the_registry():
    import jaxlag

    table = _section(README.read_text(), MODELS_START, MODELS_END).strip("\n") + "\n"
    expected = model_table()
    assert table == expected, "the model table is stale: run `python tests/test_readme.py --write`"
    # independent of the renderer: every model, coordinate, input and parameter of the library is named
    for name, factory in jaxlag.models.REGISTRY.items():
        s = factory()
        row = next(r for r in table.splitlines() if r.startswith(f"| `{name}()` |"))
        for n in (*s.coordinates, *s.inputs, *s.defaults):
            assert f"`{n}`" in row, (name, n)
        assert s.defaults, f"{name} declares no parameter defaults"


# ---------------------------------------------------------------------------------------------- the code blocks
_DRIVER = r"""
import json, sys, traceback
readme, blocks, post = sys.argv[1], json.load(open(sys.argv[2])), open(sys.argv[3]).read()
ns = {"__name__": "__main__"}
for i, (line, src) in enumerate(blocks, start=1):
    try:
        exec(compile("\n" * (line - 1) + src, readme, "exec"), ns)  # tracebacks give README line numbers
    except BaseException:
        traceback.print_exc()
        print(f"README block {i} (line {line}) failed", file=sys.stderr)
        sys.exit(1)
exec(compile(post, "post-check", "exec"), ns)
print("README-CHECKS " + json.dumps(ns["_checks"]))
"""

# Run after the README's blocks, in their namespace: the README's own system of the user-defined
# snippet (``my_cart``) is the library's cart-pendulum, so both simulate the same trajectory.
_POST = r"""
import numpy as _np
_lib = jaxlag.models.cart_pendulum()
_ref = jaxlag.simulate(system=_lib, params=_lib.defaults, q0=q0, qd0=qd0, ts=ts,
                       inputs=jaxlag.Signal(ts, u_samples), solver=jaxlag.RK4(substeps=1))
_checks = {
    "traj_message": traj.message,
    "traj_shape": list(traj.q.shape),
    "max_dq_vs_library": float(_np.max(_np.abs(_np.asarray(traj.q) - _np.asarray(_ref.q)))),
    "traj_moves": float(_np.ptp(_np.asarray(traj.q)[:, 0])),
    "my_cart_defaults": my_cart.defaults,
    "library_defaults": _lib.defaults,
    "files": sorted(__import__("os").listdir(".")),
}
"""


def test_python_blocks_run_as_pasted(tmp_path, xla_cache_env):
    blocks = code_blocks(README.read_text(), "python")
    assert len(blocks) >= 3, "the README should show a first fit, a user-defined system and the option objects"
    (tmp_path / "blocks.json").write_text(json.dumps([(line, src) for line, _, src in blocks]))
    (tmp_path / "post.py").write_text(_POST)
    work = tmp_path / "session"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    env.update(xla_cache_env)  # the session's persistent compilation cache (tests/conftest.py)
    p = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-c", _DRIVER, str(README)]
        + [str(tmp_path / "blocks.json"), str(tmp_path / "post.py")],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert p.returncode == 0, f"a README block failed:\n{p.stderr[-4000:]}"
    checks = json.loads(p.stdout.split("README-CHECKS ", 1)[1])
    assert checks["traj_message"] == "successful"
    assert checks["traj_shape"] == [1001, 2]
    assert checks["traj_moves"] > 1e-3  # the input drives the cart: not a trajectory at rest
    assert checks["max_dq_vs_library"] < 1e-12
    assert checks["my_cart_defaults"] == checks["library_defaults"]
    assert "cart.csv" in checks["files"]  # the CSV round trip wrote into the working directory, not the repo


def test_readme_starts_with_the_two_commands():
    assert README.read_text().startswith(FIRST_LINES)


def test_csv_example_reads_for_its_model(tmp_path):
    import identification as idf
    import jaxlag

    csvs = code_blocks(README.read_text(), "csv")
    assert len(csvs) == 1, "the README specifies the CSV format with one example"
    path = tmp_path / "example.csv"
    path.write_text(csvs[0][2])
    system = jaxlag.models.cart_pendulum()
    e = idf.Experiment.from_csv(path, system=system)
    header = csvs[0][2].splitlines()[0].split(",")
    assert header[0] == "t"
    assert set(e.observed) | set(e.inputs) == set(header[1:])
    assert set(e.inputs) == set(system.inputs)  # the example carries every input of its model
    assert any(k.endswith("_dot") for k in e.observed)  # and shows a velocity column


# ---------------------------------------------------------------------------------------------- the command line
def _code_texts(text: str) -> list[str]:
    """The README's shell and plain code lines (a line indented under a command continues it) and inline code."""
    start, end = "<!-- results:start -->", "<!-- results:end -->"
    text = text[: text.index(start)] + text[text.index(end) :]  # the generated benchmark summary is not prose
    out = []
    for _, lang, body in code_blocks(text):
        if lang == "python":
            continue
        for ln in body.splitlines():
            if ln[:1].isspace() and out and ln.strip():
                out[-1] += " " + ln.strip()
            elif ln.strip():
                out.append(ln.strip())
    return out + re.findall(r"`([^`\n]+)`", _FENCE.sub("", text))


_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
_JAXLAG = re.compile(r"(?:^|[\s&;(])jaxlag ([a-z][\w-]*)")


def _help(capsys, *argv) -> str:
    from identification import cli

    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    assert e.value.code == 0, f"`jaxlag {' '.join(argv)} --help` exited {e.value.code}"
    return capsys.readouterr().out


def _has(flag: str, help_text: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", help_text) is not None


def test_every_command_and_flag_named_exists(capsys):
    every = _subcommands()
    helps = {sub: _help(capsys, sub) for sub in sorted(every)}
    top = _help(capsys)
    checked = {"jaxlag": 0, "benchmarks": 0, "prose": 0}
    for code in _code_texts(README.read_text()):
        m = _JAXLAG.search(code)
        if m:  # a jaxlag command line: the command exists and has every option on the line
            sub = m[1]
            assert sub in every, f"{code!r}: jaxlag has no command {sub!r} (it has {sorted(every)})"
            for flag in _FLAG.findall(code[m.end() :]):
                assert _has(flag, helps[sub]), f"{code!r}: {flag} is not an option of `jaxlag {sub}`"
            checked["jaxlag"] += 1
        elif code.startswith("python -m benchmarks"):  # the same suite as `jaxlag bench`, the same options
            for flag in _FLAG.findall(code):
                assert _has(flag, helps["bench"]), f"{code!r}: {flag} is not an option of the benchmark suite"
            checked["benchmarks"] += 1
        elif code.startswith(("python", "pip", "sphinx")):  # another program's command line
            continue
        else:  # an option named alone, e.g. `--no-cache`: some jaxlag command has it
            for flag in _FLAG.findall(code):
                assert any(_has(flag, h) for h in (top, *helps.values())), f"no jaxlag command has {flag}"
                checked["prose"] += 1
    assert checked["jaxlag"] >= 5 and all(checked.values()), checked


def _subcommands() -> set[str]:
    import argparse

    from identification import cli

    (sub,) = (a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


# ---------------------------------------------------------------------------------------------- extras, results
def test_extras_table_lists_every_extra():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    text = README.read_text()
    rows = {m[1]: m[0] for m in re.finditer(r"^\| `([\w-]+)` \|.*$", text, re.M) if m[1] in extras}
    assert set(extras) <= set(rows), f"extras missing from the README: {sorted(set(extras) - set(rows))}"
    assert 'pip install ".[NAME]"' in text  # how to install one
    for name, reqs in extras.items():
        for req in reqs:
            pkg = re.match(r"[A-Za-z0-9_.-]+", req)[0]
            assert pkg in rows[name], f"extra {name!r}: {pkg} is not named in its README row"


def test_benchmark_summary_is_generated():
    from benchmarks import docs

    stored = docs.load_results(str(ROOT / "benchmarks" / "results" / "all.json"))
    section = _section(README.read_text(), docs.START, docs.END)
    assert section == "\n" + docs.summary_markdown(stored)


if __name__ == "__main__":
    table = model_table()
    if sys.argv[1:] == ["--write"]:
        text = README.read_text()
        i, j = text.index(MODELS_START) + len(MODELS_START), text.index(MODELS_END)
        README.write_text(text[:i] + "\n" + table + text[j:])
    else:
        print(table, end="")
