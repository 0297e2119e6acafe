"""Static checks as tests: ruff on the tree (no print, no bare except, bugbear) and mypy --strict on
common/, services/, tools/ and tta/ (the packages pyproject.toml names)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO


def tool(name: str) -> str:
    path = shutil.which(name) or str(Path(sys.executable).parent / name)
    if not Path(path).exists():
        if os.environ.get("CI"):
            pytest.fail(f"{name} is missing in CI: the test extra must install it")
        pytest.skip(f"{name} is not installed (it comes with the test extra)")
    return path


def test_ruff_finds_nothing() -> None:
    out = subprocess.run([tool("ruff"), "check", "--output-format", "concise", "."], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_packages_are_strictly_typed() -> None:
    out = subprocess.run([tool("mypy"), "--cache-dir", str(REPO / ".mypy_cache")], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
