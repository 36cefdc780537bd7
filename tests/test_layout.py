"""The architecture the folders name: api -> services <- worker, the command line on top.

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
    "api": {"services"},
    "cli": {"services", "worker", "api", "benchmarks"},
    "benchmarks": {"services", "worker", "cli"},
}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names & set(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_layers_below_it(package):
    crossing = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = imported_packages(path) - ALLOWED[package] - {package}
        if bad:
            crossing[str(path.relative_to(ROOT))] = sorted(bad)
    assert not crossing, f"{package} may import only {sorted(ALLOWED[package])}: {crossing}"
