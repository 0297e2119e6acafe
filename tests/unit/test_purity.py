"""common/ is pure numerics (STYLE P1, P12): no middleware, web or inference imports, no print."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

COMMON = Path(__file__).resolve().parents[2] / "common"
FORBIDDEN = {"zenoh", "fastapi", "uvicorn", "onnxruntime", "starlette"}
#: Module (path relative to common/) -> the forbidden packages it may import anyway.
ALLOWED = {"transport.py": {"zenoh"}}
MODULES = sorted(COMMON.rglob("*.py"))


def imported_packages(tree: ast.AST) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def print_calls(tree: ast.AST) -> list[int]:
    return [node.lineno for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print"]


def test_common_has_modules_to_check() -> None:
    names = {p.relative_to(COMMON).as_posix() for p in MODULES}
    assert {"geometry.py", "transport.py", "kernels/features.py"} <= names


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.relative_to(COMMON).as_posix())
def test_common_imports_no_middleware_web_or_inference_packages(path: Path) -> None:
    allowed = ALLOWED.get(path.relative_to(COMMON).as_posix(), set())
    bad = (imported_packages(ast.parse(path.read_text(), str(path))) & FORBIDDEN) - allowed
    assert not bad, f"{path} imports {sorted(bad)}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.relative_to(COMMON).as_posix())
def test_common_never_prints(path: Path) -> None:
    lines = print_calls(ast.parse(path.read_text(), str(path)))
    assert not lines, f"{path} calls print on lines {lines}"


def test_the_checks_catch_what_they_look_for() -> None:
    tree = ast.parse("import zenoh.ext\nfrom fastapi import FastAPI\nprint('x')\n")
    assert imported_packages(tree) == {"zenoh", "fastapi"}
    assert print_calls(tree) == [3]
