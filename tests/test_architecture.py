"""The shape of the house: a pure core, and each heavy dependency imported in exactly one place."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for d in ("marble", "services") for p in (ROOT / d).rglob("*.py"))


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_core_imports_numpy_and_nothing_heavy():
    allowed = {"numpy", "marble", "math", "dataclasses", "__future__", "typing", "collections"}
    for path in (ROOT / "marble" / "core").glob("*.py"):
        extra = imported_modules(path) - allowed
        assert not extra, f"{path.relative_to(ROOT)} imports {extra}: the core is numpy only"


@pytest.mark.parametrize("dependency,home", [
    ("zenoh", "marble/runtime/zenoh_bus.py"),
    ("exudyn", "services/plant/model.py"),
    ("rerun", "services/dashboard/recorder.py"),
])
def test_each_heavy_dependency_is_imported_in_one_place(dependency, home):
    users = [str(p.relative_to(ROOT)) for p in SOURCES if dependency in imported_modules(p)]
    assert set(users) <= {home}, f"{dependency} is imported in {users}; only {home} may import it"
