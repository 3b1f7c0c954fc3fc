"""The package type-checks: ``python -m mypy src/multihop`` reports no error.

The configuration (``[tool.mypy]`` in pyproject.toml) lists the untyped
third-party packages and, for now, the modules whose errors are being fixed
in other branches.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_mypy_reports_no_errors():
    proc = subprocess.run([sys.executable, "-m", "mypy", "src/multihop"], cwd=ROOT,
                          capture_output=True, text=True, timeout=900, check=False)
    report = proc.stdout + proc.stderr
    assert proc.returncode == 0, report
    assert "Success: no issues found" in proc.stdout, report
