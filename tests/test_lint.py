"""The code is clean under the project's ruff configuration (pyproject.toml): lint and format, the same
checks as the pre-commit hooks (.pre-commit-config.yaml)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("jaxlag", "identification", "tests", "benchmarks", "notebooks", "examples")


@pytest.mark.parametrize("check", [["check"], ["format", "--check"]], ids=["lint", "format"])
def test_ruff_clean(check):
    exe = shutil.which("ruff")
    cmd = [exe] if exe else [sys.executable, "-m", "ruff"]
    dirs = [d for d in NAMES if (ROOT / d).is_dir()]
    p = subprocess.run([*cmd, *check, "--force-exclude", *dirs], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
