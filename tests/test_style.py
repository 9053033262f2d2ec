"""The repository's Python files are as `ruff format` (configured in pyproject.toml) writes them, within 120 columns."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(shutil.which("ruff") is None, reason='ruff is in the dev extra: pip install -e ".[dev]"')
def test_python_files_are_formatted():
    proc = subprocess.run(["ruff", "format", "--check", "."], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"run `ruff format .` to format these:\n{proc.stdout[-3000:]}{proc.stderr[-1000:]}"


@pytest.mark.skipif(shutil.which("ruff") is None, reason='ruff is in the dev extra: pip install -e ".[dev]"')
def test_python_lines_fit_the_line_length():
    """Docstrings, comments and long strings too (``ruff format`` leaves those as written): the 120 columns of
    pyproject.toml, which the diffs and the side-by-side reviews are read at."""
    proc = subprocess.run(
        ["ruff", "check", "--select", "E501", "--output-format", "concise", "."],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, f"wrap these lines at 120 columns:\n{proc.stdout[-3000:]}{proc.stderr[-1000:]}"
