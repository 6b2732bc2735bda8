"""The packages' layering: darrms_env knows no planner; policies use only darrms_env's public API."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(package: str) -> list[tuple[str, str]]:
    found = []
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [(path.name, alias.name) for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                found.append((path.name, node.module or ""))
    return found


def test_env_imports_neither_policies_nor_benchmarks():
    bad = [(f, m) for f, m in _imports("darrms_env") if m.split(".")[0] in ("policies", "benchmarks")]
    assert bad == []


def test_policies_use_only_the_public_env_api():
    bad = [(f, m) for f, m in _imports("policies") if m.startswith("darrms_env.") or m.startswith("benchmarks")]
    assert bad == []
