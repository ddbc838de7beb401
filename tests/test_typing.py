"""The packages type-check under the project's mypy configuration ([tool.mypy] in pyproject.toml)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed (pip install -e '.[test]')")
@pytest.mark.timeout(300)
def test_mypy_passes() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "swarm", "agent", "world", "target"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
        # Lowest CPU priority: on two cores a full-speed mypy next to an emulated run
        # (tests/test_emulator_e2e.py) delays its agents enough to change the outcome.
        preexec_fn=(lambda: os.nice(19)) if hasattr(os, "nice") else None,
    )
    assert proc.returncode == 0, f"mypy failed (exit {proc.returncode}):\n{proc.stdout}{proc.stderr}"
