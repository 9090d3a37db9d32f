"""ruff (lint + format), configured in pyproject.toml, runs with the tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUFF = shutil.which("ruff") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "ruff")


@pytest.mark.skipif(
    not Path(RUFF).exists(), reason="ruff is not installed (pip install -e '.[dev]')"
)
@pytest.mark.parametrize("args", [["check", "."], ["format", "--check", "."]])
def test_ruff(args):
    r = subprocess.run([RUFF, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_reports_no_error():
    """mypy (configured in pyproject.toml) on the package's folders (assets/ holds the object
    library's build tool)."""
    pytest.importorskip("mypy", reason="mypy is not installed (pip install -e '.[dev]')")
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "ambigrasp", "envs", "perception", "policies", "assets"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-5000:] + r.stderr[-2000:]
