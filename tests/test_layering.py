"""The packages' layering: darrms_env knows no planner; policies use only darrms_env's public API.

Inside ``policies`` the rooms are layered too: prediction and planning know
nothing of the team policy, and prediction and planning know nothing of each
other (a prediction becomes a planner trajectory in ``policies.darrms``).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PUBLIC_ENV = {"darrms_env", "darrms_env.checks"}
"""The top-level package and its one public validator module."""


def _imports(package: str) -> list[tuple[str, str]]:
    found = []
    for path in (ROOT / package).rglob("*.py"):
        name = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [(name, alias.name) for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                found.append((name, node.module or ""))
    return found


def test_env_imports_neither_policies_nor_benchmarks():
    bad = [(f, m) for f, m in _imports("darrms_env") if m.split(".")[0] in ("policies", "benchmarks")]
    assert bad == []


def test_policies_use_only_the_public_env_api():
    bad = [
        (f, m)
        for f, m in _imports("policies")
        if (m.startswith("darrms_env.") and m not in PUBLIC_ENV) or m.startswith("benchmarks")
    ]
    assert bad == []


def test_every_policies_subpackage_is_scanned():
    files = {f for f, _ in _imports("policies")}
    for sub in ("prediction", "planning", "darrms"):
        assert any(f.startswith(f"policies/{sub}/") for f in files), sub


def test_prediction_and_planning_know_nothing_of_the_team_policy_or_each_other():
    forbidden = {
        "policies/prediction/": ("policies.darrms", "policies.planning", "policies.radius"),
        "policies/planning/": ("policies.darrms", "policies.prediction", "policies.radius"),
    }
    bad = [
        (f, m)
        for f, m in _imports("policies")
        for room, banned in forbidden.items()
        if f.startswith(room) and m.startswith(banned)
    ]
    assert bad == []
