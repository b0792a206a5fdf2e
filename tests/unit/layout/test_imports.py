"""Which way imports go (docs/design.md §12), read from the source: no cycle among the project's
modules, protocol/ free of services/, Zenoh only in services/mesh/, no service importing another."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PACKAGES = ("protocol", "services")
SERVICES = ("sim", "oracle", "embedding", "teacher", "distill", "student", "evaluate")
"""the mesh services: none imports another (what several need lives in services/core or protocol)"""


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """Every project module and the project modules it imports, anywhere in its body."""
    modules = {_module(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    out: dict[str, set[str]] = {}
    for name, path in modules.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
                found |= {f"{node.module}.{a.name}" for a in node.names}
        out[name] = {m for m in found if m in modules and m != name}
    return out


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def _package_of(module: str) -> str:
    """``services.cli.main`` -> ``services.cli``; a module directly under a package is itself."""
    return module if module.count(".") < 1 else ".".join(module.split(".")[:2])


def test_no_module_imports_itself_through_others():
    graph = _imports()
    # a package's __init__ importing its own submodules is how a package exposes them, not a cycle
    graph = {m: {d for d in deps if not d.startswith(m + ".")} for m, deps in graph.items()}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_protocol_imports_nothing_of_services():
    bad = {m: sorted(d for d in deps if d.startswith("services")) for m, deps in _imports().items() if m.startswith("protocol")}
    assert not {m: d for m, d in bad.items() if d}


def test_only_services_mesh_imports_zenoh():
    users = []
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                if any(n == "zenoh" or n.startswith("zenoh.") for n in names):
                    users.append(_module(path))
    assert users and all(u.startswith("services.mesh") for u in users), users


def test_no_mesh_service_imports_another():
    crossings = set()
    for module, deps in _imports().items():
        own = _package_of(module).removeprefix("services.")
        if own not in SERVICES:
            continue
        for dep in deps:
            other = _package_of(dep).removeprefix("services.")
            if other in SERVICES and other != own:
                crossings.add((module, dep))
    assert not crossings, sorted(crossings)


def test_the_demo_does_not_run_the_command_line():
    assert not any(d.startswith("services.cli") for d in _imports()["services.demo"])
