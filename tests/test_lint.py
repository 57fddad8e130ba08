"""The code is clean under the project's ruff configuration (pyproject.toml)."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    exe = shutil.which("ruff")
    cmd = [exe] if exe else [sys.executable, "-m", "ruff"]
    names = ("jaxlag", "identification", "tests", "benchmarks", "notebooks", "examples")
    dirs = [d for d in names if (ROOT / d).is_dir()]
    p = subprocess.run([*cmd, "check", "--force-exclude", *dirs], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
