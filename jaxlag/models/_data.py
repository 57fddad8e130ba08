"""Where the real-rig models find the measured data shipped with the project."""

from __future__ import annotations

import os
from pathlib import Path


def data_dir(name: str) -> Path:
    """The shipped data folder: ``$JAXLAG_DATA/<name>``, else ``<repository>/data/<name>`` (this file's
    checkout), else ``./data/<name>`` (a non-editable install run from the repository root)."""
    candidates = []
    if os.environ.get("JAXLAG_DATA"):
        candidates.append(Path(os.environ["JAXLAG_DATA"]) / name)
    candidates += [Path(__file__).resolve().parents[2] / "data" / name, Path.cwd() / "data" / name]
    for c in candidates:
        if c.is_dir():
            return c
    return candidates[0]
