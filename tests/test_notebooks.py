"""The notebooks are built from their scripts, run top to bottom, fresh, and show pictures.

Every percent-format script ``notebooks/NN_*.py`` is built by ``notebooks/build.py`` (jupytext + nbclient, a
fresh ``python3`` kernel in ``notebooks/``, 300 s for the whole notebook) into a temporary directory; any cell
error fails the test and the built notebook must contain at least one image. Cheap checks make sure each
stored ``.ipynb`` has the cells of its script (so a script edited without rebuilding fails) and is stored with
its outputs. Rebuild with ``python notebooks/build.py [name ...]``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("jupytext")

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
EXPECTED = (
    "01_cart_pendulum_lagrange",
    "02_identifying_m1_m2_k_b",
    "03_batch_identification_and_speed",
    "04_real_rigs",
)
TIMEOUT_S = 300  # per notebook
LINE_LENGTH = 120


def images(nb) -> int:
    return sum(
        1
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if any(mime.startswith("image/") for mime in out.get("data", {}))
    )


def cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source) for c in nb.cells]


@functools.cache
def _build_module():
    spec = importlib.util.spec_from_file_location("notebooks_build", NB_DIR / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def build():
    """notebooks/build.py, loaded once per process (a function-scoped fixture, so that the notebook builds
    are independent work units that the xdist workers share out; see tests/conftest.py)."""
    return _build_module()


def test_every_notebook_has_its_script(build):
    assert build.NAMES == EXPECTED
    assert tuple(p.stem for p in sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))) == EXPECTED


@pytest.mark.parametrize("name", EXPECTED)
def test_stored_notebook_matches_its_script_and_has_outputs(build, name):
    stored = nbformat.read(NB_DIR / f"{name}.ipynb", as_version=4)
    assert cells(stored) == cells(build.notebook(name)), (
        f"{name}.ipynb differs from {name}.py; run `python notebooks/build.py {name[:2]}`"
    )
    assert images(stored) >= 1, f"{name}.ipynb is stored without its plots; run `python notebooks/build.py {name[:2]}`"


@pytest.mark.parametrize("name", EXPECTED)
def test_code_cells_fit_the_line_length(build, name):
    # ruff checks the scripts, but 04 is exempt from E501 for its markdown table rows: hold its code to the limit
    long = [
        line
        for kind, src in cells(build.notebook(name))
        if kind == "code"
        for line in src.splitlines()
        if len(line) > LINE_LENGTH
    ]
    assert not long, f"{name}.py has code lines over {LINE_LENGTH} characters: {long}"


def test_build_rejects_an_ambiguous_or_unknown_name(build):
    with pytest.raises(SystemExit, match="matches"):
        build.select(["0"])
    with pytest.raises(SystemExit, match="no notebook"):
        build.select(["99"])
    assert build.select(["02"]) == ["02_identifying_m1_m2_k_b"]


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_builds_from_its_script_and_executes(build, name, tmp_path, monkeypatch, xla_cache_env):
    stored = NB_DIR / f"{name}.ipynb"
    digest = hashlib.sha256(stored.read_bytes()).hexdigest()
    for k, v in xla_cache_env.items():  # the kernel loads what this session has compiled (tests/conftest.py)
        monkeypatch.setenv(k, v)
    # raises on a failing cell; TIMEOUT_S is a budget against a hung kernel, not a speed test
    out = build.build(name, out=tmp_path / f"{name}.ipynb", timeout_s=TIMEOUT_S)
    nb = nbformat.read(out, as_version=4)
    assert cells(nb) == cells(build.notebook(name))
    assert all(c.execution_count is not None for c in nb.cells if c.cell_type == "code"), "a code cell did not run"
    assert images(nb) >= 1, f"{name} produced no image output"
    assert hashlib.sha256(stored.read_bytes()).hexdigest() == digest, "the test build overwrote the stored notebook"
