"""Build the notebooks: each percent-format script ``NN_name.py`` here becomes ``NN_name.ipynb``, with outputs.

    python notebooks/build.py [name ...]      # names or unique prefixes (default: all); --no-execute, --timeout

The scripts are the sources (edit them, never the ``.ipynb``). jupytext reads a script into notebook cells;
nbclient executes them in a fresh ``python3`` kernel whose working directory is ``notebooks/``, within one
time budget for the whole notebook; the result is written atomically, so a failed build leaves the stored
notebook untouched. ``tests/test_notebooks.py`` builds every script the same way into a temporary directory.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent
NAMES = tuple(p.stem for p in sorted(HERE.glob("[0-9][0-9]_*.py")))
KERNEL = {"name": "python3", "display_name": "Python 3", "language": "python"}
TIMEOUT_S = 600  # per notebook (each is meant to run in well under 2 minutes)


def notebook(name: str) -> nbformat.NotebookNode:
    """The cells of ``notebooks/<name>.py`` as a notebook without outputs (stable cell ids, no jupytext metadata)."""
    nb = jupytext.read(HERE / f"{name}.py", fmt="py:percent")
    nb.metadata = nbformat.from_dict({"kernelspec": KERNEL, "language_info": {"name": "python"}})
    for i, cell in enumerate(nb.cells):  # stable ids, so rebuilding does not churn the files
        cell.id, cell.metadata = f"{name[:2]}-{i:02d}", nbformat.from_dict({})
    return nb


class DeadlineClient(NotebookClient):
    """nbclient's per-cell ``timeout`` turned into one budget for the whole notebook."""

    def __init__(self, nb, budget_s: float, **kw):
        super().__init__(nb, timeout=int(budget_s), **kw)
        self._deadline = time.monotonic() + budget_s

    async def async_execute_cell(self, cell, cell_index, execution_count=None, store_history=True):
        self.timeout = max(1, int(self._deadline - time.monotonic()))
        return await super().async_execute_cell(cell, cell_index, execution_count, store_history)


def build(name: str, out: Path | None = None, execute: bool = True, timeout_s: float = TIMEOUT_S) -> Path:
    """Read ``<name>.py``, execute it unless told not to (a cell error raises ``CellExecutionError``), write ``out``.

    ``out`` defaults to the stored ``notebooks/<name>.ipynb``; the kernel's working directory is ``notebooks/``.
    """
    nb, out = notebook(name), Path(out or HERE / f"{name}.ipynb")
    # the kernel runs this checkout's code and data, also after a non-editable install (as in CI)
    root = str(HERE.parent)
    os.environ.setdefault("JAXLAG_DATA", str(HERE.parent / "data"))
    if root not in os.environ.get("PYTHONPATH", "").split(os.pathsep):
        os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    if execute:
        DeadlineClient(
            nb, timeout_s, kernel_name=KERNEL["name"], record_timing=False, resources={"metadata": {"path": str(HERE)}}
        ).execute()
    nbformat.validate(nb)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".ipynb.tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            nbformat.write(nb, fh)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def select(names: list[str]) -> list[str]:
    """Full notebook names for names or unique prefixes (all of them for none)."""
    chosen = []
    for n in names or NAMES:
        hits = [k for k in NAMES if k == Path(n).stem] or [k for k in NAMES if k.startswith(Path(n).stem)]
        if len(hits) != 1:
            raise SystemExit(f"build.py: {n!r} matches {hits or 'no notebook'}; choose from {list(NAMES)}")
        chosen.append(hits[0])
    return chosen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Build notebooks/NN_*.py into executed .ipynb files with outputs.")
    ap.add_argument("names", nargs="*", help="notebook names or unique prefixes (default: all)")
    ap.add_argument("--no-execute", action="store_true", help="write the cells only, without outputs")
    ap.add_argument("--timeout", type=float, default=TIMEOUT_S, help=f"seconds per notebook (default {TIMEOUT_S})")
    args = ap.parse_args(argv)
    for name in select(args.names):
        t0 = time.perf_counter()
        print(f"building {name} ...", flush=True)
        path = build(name, execute=not args.no_execute, timeout_s=args.timeout)
        print(f"  wrote {path} in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
