"""The conventions, enforced: ruff-clean and mypy-clean (both come with the test extra)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("tool", [["ruff", "check", "."], ["ruff", "format", "--check", "."], ["mypy"]])
def test_tool_is_clean(tool: list[str]) -> None:
    if shutil.which(tool[0]) is None and tool[0] != "mypy":
        pytest.skip(f"{tool[0]} is not installed (pip install -e '.[test]')")
    cmd = [sys.executable, "-m", *tool] if tool[0] == "mypy" else tool
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
