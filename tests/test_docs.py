"""The reference site and the docstrings behind it.

* The site builds with warnings as errors, by the documented command (``docs/conf.py``), into a
  temporary directory; the API pages, the getting-started page and the rendered notebooks (with their
  stored figures) are there.
* The docstring examples of every public module run as doctests.
* Every public name of ``jaxlag`` and ``identification`` has a full docstring: more than one line, every
  argument named, and an example; functions also say what they return and raise. The only exceptions are
  plain constants and modules (``UNDOCUMENTED_CONSTANTS``), whose ``__doc__`` is their type's.
* The code blocks of the getting-started page run as written.
"""

from __future__ import annotations

import dataclasses
import doctest
import enum
import importlib
import inspect
import pkgutil
import re
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

import identification
import jaxlag

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: The one documented build command (docs/index.md, docs/conf.py), with the output directory last.
BUILD = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html", str(DOCS)]

#: Public names that are plain values or modules: their ``__doc__`` is their type's. Modules are still
#: required to have a docstring of their own.
UNDOCUMENTED_CONSTANTS = {
    "jaxlag": {"SOLVERS", "XLA_CPU_BACKEND_OPTIONS", "XLA_CPU_OPTIONS_ACTIVE", "__version__", "models"},
    "identification": {"METHODS", "optimizers"},
}


# ---------------------------------------------------------------------- the site
@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("docs")
    t0 = time.perf_counter()
    proc = subprocess.run(
        [*BUILD, str(out / "html"), "-d", str(out / "doctrees")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 0, f"sphinx -W failed ({elapsed:.0f} s):\n{proc.stderr[-6000:]}"
    return out / "html"


def test_site_builds_with_warnings_as_errors(site):
    for page in ("index", "getting_started", "notebooks", "api/jaxlag", "api/identification", "api/models"):
        assert (site / f"{page}.html").is_file(), page


def test_api_pages_hold_the_public_names(site):
    jl = (site / "api" / "jaxlag.html").read_text()
    idf = (site / "api" / "identification.html").read_text()
    for name in jaxlag.__all__:
        if name not in UNDOCUMENTED_CONSTANTS["jaxlag"] - {"SOLVERS", "XLA_CPU_BACKEND_OPTIONS"}:
            assert f'id="jaxlag.{name}"' in jl, name
    for name in identification.__all__:
        if name != "optimizers":
            assert f'id="identification.{name}"' in idf, name
    # the FitResult page explains its fields, from the docstring
    for field in ("singular_values", "sigma2", "history", "RESULTS"):
        assert field in idf, field
    assert 'id="identification.ipopt.fit_ipopt"' in (site / "api" / "ipopt.html").read_text()
    assert 'id="identification.optimizers.levenberg_marquardt"' in (site / "api" / "optimizers.html").read_text()


def test_notebooks_are_rendered_with_their_stored_figures(site):
    stored = sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert len(stored) >= 4
    for name in stored:
        page = site / "notebooks" / f"{name}.html"
        assert page.is_file(), f"notebook {name} is not on the site"
        html = page.read_text()
        assert "<img" in html, f"notebook {name} is rendered without its figures"


# ---------------------------------------------------------------------- doctests
def _public_modules():
    names = []
    for pkg in (jaxlag, identification):
        names.append(pkg.__name__)
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if any(part.startswith("_") for part in info.name.split(".")):
                continue
            names.append(info.name)
    return names


PUBLIC_MODULES = _public_modules()


def test_public_modules_are_found():
    for name in ("jaxlag.simulate", "jaxlag.casadi", "jaxlag.models", "identification.fit", "identification.ipopt"):
        assert name in PUBLIC_MODULES


@pytest.mark.parametrize("modname", PUBLIC_MODULES)
def test_doctests(modname, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an example that writes a file writes it here
    mod = importlib.import_module(modname)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    report, failed = [], []
    for test in finder.find(mod, modname):
        if test.examples and runner.run(test, out=report.append).failed:
            failed.append(test.name)
    assert not failed, f"doctest failures in {failed}:\n" + "".join(report)[-6000:]


# ---------------------------------------------------------------------- docstrings
def _public(pkg):
    skip = UNDOCUMENTED_CONSTANTS[pkg.__name__]
    return [(f"{pkg.__name__}.{n}", getattr(pkg, n)) for n in pkg.__all__ if n not in skip]


PUBLIC_NAMES = _public(jaxlag) + _public(identification)


def _documented_parameters(obj) -> list[str]:
    """The names a docstring must explain: the call signature's (for a dataclass, its fields)."""
    if inspect.isclass(obj) and issubclass(obj, BaseException | enum.Enum):
        return []  # an exception's or an enum's call signature is not its interface
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return []
    return [
        p.name
        for p in sig.parameters.values()
        if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


@pytest.mark.parametrize(("name", "obj"), PUBLIC_NAMES, ids=[n for n, _ in PUBLIC_NAMES])
def test_public_name_has_a_full_docstring(name, obj):
    doc = inspect.getdoc(obj) or ""
    if isinstance(obj, types.ModuleType):
        assert len(doc.splitlines()) > 1, f"{name}: the module has no docstring of its own"
        return
    assert doc and doc != inspect.getdoc(type(obj)), f"{name} has no docstring of its own"
    assert len(doc.splitlines()) > 1, f"{name}: a one-line docstring"
    assert ">>>" in doc, f"{name}: the docstring has no example (>>>)"
    missing = [p for p in _documented_parameters(obj) if not re.search(rf"``{p}``|\b{p}\b", doc)]
    assert not missing, f"{name}: the docstring does not explain {missing}"
    if inspect.isfunction(obj):
        assert re.search(r"^(Returns|Yields):?$", doc, re.M) or "\nReturns\n---" in doc, f"{name}: no Returns section"
        assert re.search(r"^Raises:?$", doc, re.M) or "\nRaises\n---" in doc, f"{name}: no Raises section"


def test_fit_result_help_explains_every_field():
    doc = inspect.getdoc(identification.FitResult)
    for f in dataclasses.fields(identification.FitResult):
        assert re.search(rf"\b{f.name}\b", doc), f"FitResult's docstring does not explain {f.name!r}"
    for word in ("identification.RESULTS", "history", "covariance", "sigma2", "predicted", "singular_values"):
        assert word in doc, word


@pytest.mark.parametrize("enum", [identification.RESULTS, jaxlag.RESULTS], ids=["identification", "jaxlag"])
def test_status_enum_docstring_lists_every_code(enum):
    doc = inspect.getdoc(enum)
    for member in enum:
        assert re.search(rf"\b{member.name}\b", doc), f"{enum.__module__}.RESULTS does not explain {member.name}"


def test_experiment_help_explains_every_argument_and_the_csv_format():
    doc = inspect.getdoc(identification.Experiment)
    for p in inspect.signature(identification.Experiment).parameters:
        assert re.search(rf"\b{p}\b", doc), f"Experiment's docstring does not explain {p!r}"
    assert "CSV" in doc and "_dot" in doc and "header" in doc


# ---------------------------------------------------------------------- the getting-started page
def test_getting_started_code_runs():
    text = (DOCS / "getting_started.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 3
    ns: dict = {"__name__": "getting_started"}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"getting_started.md block {i}", "exec"), ns)
        except Exception as e:  # noqa: BLE001  (name the block that failed)
            raise AssertionError(f"getting_started.md code block {i} fails: {type(e).__name__}: {e}") from e
    assert ns["res"].converged and ns["fit"].converged
    # the user's system fitted to its own defaults: estimates near the truth (independent: the simulation's
    # parameters), within a few standard errors
    for k in ("m1", "m2", "k", "b"):
        assert abs(ns["fit"].params[k] - ns["params"][k]) < 5 * ns["fit"].stderr[k] + 1e-9, k
