"""The notebooks run top to bottom, fresh, and show pictures.

Each stored notebook in ``notebooks/`` is copied (outputs cleared) to a temporary file and executed with
nbclient in a fresh ``python3`` kernel whose working directory is ``notebooks/``, within 300 s for the
whole notebook; any cell error fails the test, and the executed notebook must contain at least one image.
Cheap checks make sure the stored notebooks are the ones ``notebooks/build.py`` generates and that they
are stored with their outputs (plots visible when browsing). Regenerate with ``python notebooks/build.py``.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))
EXPECTED = ("01_cart_pendulum_lagrange", "02_identifying_m1_m2_k_b", "03_batch_identification_and_speed",
            "04_real_rigs")
TIMEOUT_S = 300          # per notebook


class DeadlineClient(nbclient.NotebookClient):
    """Per-cell ``timeout`` set to what is left of one budget for the whole notebook."""

    def __init__(self, nb, budget_s: float, **kw):
        super().__init__(nb, timeout=int(budget_s), **kw)
        self._deadline = time.monotonic() + budget_s

    async def async_execute_cell(self, cell, cell_index, execution_count=None, store_history=True):
        self.timeout = max(1, int(self._deadline - time.monotonic()))
        return await super().async_execute_cell(cell, cell_index, execution_count, store_history)


def images(nb) -> int:
    return sum(1 for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
               if any(mime.startswith("image/") for mime in out.get("data", {})))


def load_build():
    spec = importlib.util.spec_from_file_location("notebooks_build", NB_DIR / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_notebook_is_present():
    assert tuple(p.stem for p in NOTEBOOKS) == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_notebook_matches_build_sources_and_has_outputs(path):
    stored = nbformat.read(path, as_version=4)
    built = load_build().make(path.stem)
    assert [(c.cell_type, c.source) for c in stored.cells] == [(c.cell_type, c.source) for c in built.cells], (
        f"{path.name} differs from notebooks/build.py; run `python notebooks/build.py {path.stem[:2]}`")
    assert images(stored) >= 1, f"{path.name} is stored without its plots; run `python notebooks/build.py`"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    copy = tmp_path / path.name
    nbformat.write(nb, copy)
    nb = nbformat.read(copy, as_version=4)
    client = DeadlineClient(nb, budget_s=TIMEOUT_S, kernel_name="python3", record_timing=False,
                            resources={"metadata": {"path": str(NB_DIR)}})
    t0 = time.monotonic()
    client.execute()          # raises CellExecutionError on the first failing cell (or on the time limit)
    elapsed = time.monotonic() - t0
    assert elapsed <= TIMEOUT_S, f"{path.name} took {elapsed:.0f} s (limit {TIMEOUT_S} s)"
    assert images(nb) >= 1, f"{path.name} produced no image output"
