"""The package floors: imports only go down, no import circle, and no pipeline module imports the synthetic rig.

Every ``import`` statement counts, at module level or inside a function: a deferred import still ties the
importing module to the imported one. Stage modules are named to the CLI by strings in gsdata/registry.py
(importlib at run time), which is the one sanctioned way for the spine to reach the floors above it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
FLOORS = {"gsdata": 0, "capture": 1, "tracking": 2, "training": 3, "synth": 4}
"""Bottom to top: the spine and what every stage shares, then the stages, then the synthetic rig and the
evaluators (the only readers of ground truth), which nothing below imports."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for top in FLOORS for p in sorted((REPO / top).rglob("*.py"))}


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The module an imported dotted name lands in (the deepest one that exists), None outside the repo."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(path: Path, modules: dict[str, Path]) -> list[tuple[str, int]]:
    """(imported module, line) for every import statement of the file that reaches a module of the repo."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            target = _resolve(name, modules)
            if target is not None:
                found.append((target, node.lineno))
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int]]]:
    modules = _modules()
    return {name: imports_of(path, modules) for name, path in modules.items()}


def _floor(module: str) -> int:
    return FLOORS[module.split(".")[0]]


def test_imports_only_go_down_a_floor(graph) -> None:
    up = [f"{m}:{line} imports {t} (floor {_floor(t)} above {_floor(m)})"
          for m, edges in graph.items() for t, line in edges if _floor(t) > _floor(m)]
    assert not up, "\n".join(up)


def test_no_pipeline_module_imports_the_synthetic_rig(graph) -> None:
    leaks = [f"{m}:{line} imports {t}" for m, edges in graph.items() for t, line in edges
             if t.split(".")[0] == "synth" and m.split(".")[0] != "synth"]
    assert not leaks, "\n".join(leaks)


def find_cycle(graph: dict[str, list[tuple[str, int]]]) -> list[str] | None:
    """One import circle among the modules (a package's own __init__ re-exports count), or None."""
    edges = {m: sorted({t for t, _ in e if t != m and not m.startswith(t + ".")}) for m, e in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in edges.get(m, ()):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state and (found := visit(t)):
                return found
        state[m] = 2
        stack.pop()
        return None

    for m in sorted(edges):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_there_is_no_import_circle(graph) -> None:
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle or [])


def test_the_walk_sees_deferred_imports_and_circles(tmp_path: Path) -> None:
    source = tmp_path / "probe.py"
    source.write_text("def f():\n    from capture.ingest.source import source_of\n    import synth.eval\n")
    assert [t for t, _ in imports_of(source, _modules())] == ["capture.ingest.source", "synth.eval"]
    fake = {"gsdata.a": [("capture.b", 3)], "capture.b": [("gsdata.a", 1)], "gsdata.c": [("gsdata.a", 2)]}
    assert find_cycle(fake) in (["gsdata.a", "capture.b", "gsdata.a"], ["capture.b", "gsdata.a", "capture.b"])
    assert find_cycle({"gsdata.a": [("gsdata.b", 1)], "gsdata.b": []}) is None


TEST_ONLY = ("lpips",)
"""Reference packages installed for the tests to check our ports against; no repository module imports them."""


def test_reference_packages_stay_in_the_tests() -> None:
    found = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else []
            found += [f"{name}:{node.lineno} imports {n}" for n in names if n.split(".")[0] in TEST_ONLY]
    assert not found, "\n".join(found)
