"""The architecture the folders name: api -> compositor -> services <- worker, the command line on top.

Parsed from the sources (every import statement, lazy ones inside functions too), so a new
import that crosses the layers fails here rather than in a newcomer's head."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Which top-level packages each package may import (besides itself and third-party code).
ALLOWED = {
    "services": set(),
    "worker": {"services"},
    "compositor": {"services"},
    "api": {"services", "compositor"},
    "bench": {"services", "worker", "compositor"},
    "cli": {"services", "worker", "compositor", "api", "bench"},
    "benchmarks": {"services", "worker", "compositor", "bench"},
}


def imported_names(path: Path) -> set[str]:
    """Every absolute import in ``path``, lazy ones too: ``import a.b`` gives a.b, ``from a.b import
    c`` gives a.b and a.b.c (c may be a module)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def imported_packages(path: Path) -> set[str]:
    return {name.split(".")[0] for name in imported_names(path)} & set(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_layers_below_it(package):
    crossing = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = imported_packages(path) - ALLOWED[package] - {package}
        if bad:
            crossing[str(path.relative_to(ROOT))] = sorted(bad)
    assert not crossing, f"{package} may import only {sorted(ALLOWED[package])}: {crossing}"


def _modules() -> dict[str, Path]:
    """Every module of the project's packages, by dotted name."""
    modules = {}
    for package in ALLOWED:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def _module_imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``path`` imports."""
    return imported_names(path) & set(modules)


def test_no_module_imports_itself_through_others():
    """No import circle, lazy imports inside functions included: a circle is two modules that
    cannot be read (or moved) one without the other."""
    modules = _modules()
    graph = {name: _module_imports(path, modules) - {name} for name, path in modules.items()}
    circles = []

    def reaches(start: str, goal: str) -> list[str] | None:
        seen, stack = set(), [(start, [start])]
        while stack:
            node, trail = stack.pop()
            for nxt in graph[node]:
                if nxt == goal:
                    return trail + [nxt]
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, trail + [nxt]))
        return None

    for name in sorted(graph):
        trail = reaches(name, name)
        if trail:
            circles.append(" -> ".join(trail))
    assert not circles, "import circles:\n" + "\n".join(circles)


MAX_FUNCTION_LINES = 100


@pytest.mark.parametrize("package", ["api", "services", "worker", "compositor", "cli"])
def test_no_function_is_longer_than_a_screenful_or_two(package):
    long = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them):\n" + "\n".join(long)
