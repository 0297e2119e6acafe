"""The dependency rule of docs/architecture.md, checked on the imports of every module of the tree.

- ``common`` imports nothing of ours but ``common``;
- the service kit (the modules directly in ``services/``) imports ``common`` and the kit;
- a service (``services/<name>/``) imports ``common``, the kit and its own folder only;
- ``tools`` import ``common``, ``services`` and ``tools``; nothing imports a tool except ``tta``
  (and the tools themselves, ``scripts/`` and the tests);
- nothing of ours imports ``tta`` but ``tta``;
- no import cycle between modules.

Every import counts, also those inside functions (a lazy import is still a dependency).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ROOTS = ("common", "services", "tools", "tta", "scripts")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def read_tree(root: Path) -> dict[str, str]:
    """Module name -> source, for every .py file under the project's roots."""
    out: dict[str, str] = {}
    for r in ROOTS:
        for p in sorted((root / r).rglob("*.py")):
            out[module_name(p, root)] = p.read_text()
    return out


def imports(name: str, source: str, modules: Mapping[str, str]) -> Iterator[str]:
    """The project modules that module ``name`` imports (``from pkg import sub`` resolves to ``pkg.sub``)."""
    is_pkg = any(m.startswith(name + ".") for m in modules)
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # `import a.b.c` of a package: the deepest module of ours
                t = t.rpartition(".")[0]
            if t and t.split(".")[0] in ROOTS:
                yield t


def service_packages(modules: Mapping[str, str]) -> set[str]:
    """Names of the service folders: ``services.<name>`` with modules of its own."""
    return {m.split(".")[1] for m in modules if m.startswith("services.") and m.count(".") >= 2}


def layer(module: str, services: set[str]) -> str:
    """``common``, ``kit``, ``service:<name>``, ``tools``, ``tta`` or ``scripts``."""
    parts = module.split(".")
    if parts[0] == "services":
        return f"service:{parts[1]}" if len(parts) > 1 and parts[1] in services else "kit"
    return parts[0]


def allowed(a: str, b: str) -> bool:
    """May a module of layer ``a`` import one of layer ``b``?"""
    if a == "common":
        return b == "common"
    if a == "kit":
        return b in ("common", "kit")
    if a.startswith("service:"):
        return b in ("common", "kit", a)
    if a in ("tools", "scripts"):
        return b in ("common", "kit", "tools") or b.startswith("service:")
    return a == "tta"


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def violations(modules: Mapping[str, str]) -> list[str]:
    """Every import that breaks the rule, and every import cycle, as readable lines."""
    svc = service_packages(modules)
    graph = {m: set(imports(m, s, modules)) - {m} for m, s in modules.items()}
    bad = [f"{m} ({layer(m, svc)}) imports {d} ({layer(d, svc)})" for m, deps in sorted(graph.items())
           for d in sorted(deps) if not allowed(layer(m, svc), layer(d, svc))]
    bad += ["import cycle: " + " <-> ".join(c) for c in cycles(graph)]
    return bad


def test_the_tree_keeps_the_dependency_rule() -> None:
    modules = read_tree(REPO)
    assert {"common.keys", "services.runtime", "services.mapper.core", "tools.bench", "tta.cli"} <= set(modules)
    assert violations(modules) == []


#: What the tree held before the tools layer existed (module -> source), each a breach the rule must report.
YESTERDAY = {
    "evaluation harness in services imports another service": {
        "services.evaluation.harness": "from services.fuser.service import Evidence", "services.fuser.service": ""},
    "tta and the evaluation import each other": {
        "tta.cli": "from services.evaluation import report", "services.evaluation.report": "",
        "services.evaluation.live": "from tta.launch import start_system", "tta.launch": ""},
    "a service benchmark imports the simulator": {
        "services.segmenter.bench": "from services.sim.rig import Rig", "services.sim.rig": ""},
    "readers and formats import each other": {
        "services.mapper.readers": "def f():\n    from services.mapper.formats import las\n",
        "services.mapper.formats": "", "services.mapper.formats.las": "from services.mapper.readers import Scan"},
    "common imports a service": {"common.kernels.x": "import services.mapper.core", "services.mapper.core": ""},
    "a service imports a tool": {"services.mapper.service": "import tools.readers", "tools.readers": ""},
    "a tool imports tta": {"tools.evaluation.live": "from tta.launch import start_system", "tta.launch": ""},
}


@pytest.mark.parametrize("case", sorted(YESTERDAY))
def test_the_rule_reports_each_of_yesterdays_breaches(case: str) -> None:
    assert violations(YESTERDAY[case]), case


def test_the_readers_circle_is_reported_as_a_cycle() -> None:
    assert any(v.startswith("import cycle") for v in violations(YESTERDAY["readers and formats import each other"]))


def test_relative_and_submodule_imports_resolve() -> None:
    mods = {"tools.readers": "from . import las\nfrom .scan import Scan\n", "tools.readers.las": "",
            "tools.readers.scan": ""}
    assert set(imports("tools.readers", mods["tools.readers"], mods)) == {"tools.readers.las", "tools.readers.scan"}


CORES = ("services.mapper.core", "services.segmenter.core", "services.fuser.fusion")
IO_PACKAGES = {"zenoh", "fastapi", "starlette", "uvicorn", "httpx"}


def third_party(source: str) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("core", CORES)
def test_the_cores_do_no_io(core: str) -> None:
    """A core and everything of ours it imports, transitively, import no transport or web package."""
    modules = read_tree(REPO)
    seen, todo = set(), [core]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(imports(m, modules[m], modules))
    io = {m: sorted(third_party(modules[m]) & IO_PACKAGES) for m in sorted(seen)}
    assert {m: p for m, p in io.items() if p} == {}
    assert "common.transport" not in seen
