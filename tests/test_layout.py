"""The layout the code promises (README "Architecture"): the algorithm apart from the programs,
imports without circles, small modules and functions, one guidance seam."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "ground_server", "uav_node", "rvsdrl")
PROGRAMS = ("ground_server", "uav_node")
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 50


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def imports_of(path: Path, known: set[str]) -> set[str]:
    """The project modules ``path`` imports, at any depth of its code."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        found |= {n for n in names if n in known}
    return found


def import_graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports_of(path, known) - {name} for name, path in mods.items()}


def test_no_import_circles() -> None:
    graph = import_graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for dep in sorted(graph[m]):
            if state.get(dep) == 1:
                cycle = [*stack[stack.index(dep) :], dep]
                raise AssertionError("import circle: " + " → ".join(cycle))
            if dep not in state:
                visit(dep)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_algorithm_and_the_tools_never_import_a_program() -> None:
    """``common`` and ``rvsdrl`` import neither the ground server nor the node program (the
    command starts them as processes); the programs do not import each other; ``common``
    imports nothing above it."""
    for name, deps in import_graph().items():
        top = name.split(".")[0]
        above = (*PROGRAMS, "rvsdrl") if top == "common" else PROGRAMS
        bad = {d for d in deps if d.split(".")[0] in above and d.split(".")[0] != top}
        assert not bad, f"{name} imports {sorted(bad)}"


def test_modules_and_functions_are_small() -> None:
    long = []
    for name, path in modules().items():
        text = path.read_text()
        if text.count("\n") > MAX_MODULE_LINES:
            long.append(f"{name}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                body = node.body[1:] if ast.get_docstring(node) else node.body
                lines = node.end_lineno - body[0].lineno + 1 if body else 0
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name}: a body of {lines} lines")
    assert not long, "\n".join(long)


def test_every_stage_holds_a_guide() -> None:
    """The stages call their guide unconditionally (the null guide is the as-written one)."""
    for name, path in modules().items():
        assert "guide is None" not in path.read_text(), name
        assert "guide is not None" not in path.read_text(), name


def test_the_wire_contract_does_not_need_torch() -> None:
    """Keys and messages import without torch: a client in another language or a monitor
    needs msgpack, numpy and pydantic only."""
    import subprocess
    import sys

    code = "import sys, common.wire.keys, common.wire.messages; print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert out.stdout.strip() == "False"
