"""The tree stays clean under ruff (config in pyproject.toml; also a pre-commit hook)."""
import subprocess
import sys
from pathlib import Path

import pytest


def test_ruff_clean():
    pytest.importorskip("ruff")
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-m", "ruff", "check", str(root), "--output-format", "concise"],
                         capture_output=True, text=True, cwd=root)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-1000:]
