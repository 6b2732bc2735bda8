"""Tables for the README, generated from the code so that docs cannot drift.

``darrms-bench docs --write README.md`` rewrites every block between
``<!-- BEGIN GENERATED: name -->`` and ``<!-- END GENERATED: name -->``;
``tests/test_docs.py`` fails when the README is stale.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

from benchmarks.settings import SECTIONS, WORLD
from darrms_env import DarrmsConfig, observation_table
from darrms_env import actions as act
from darrms_env.checks import ParamSet, parameter_rows
from policies.registry import section_values


def parameter_markdown(section: str) -> str:
    """One parameter set's table; ``default`` is what a run gets without ``--set`` (e.g. the policy's planner)."""
    rows = ["| parameter | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    rows += [
        f"| `{r['name']}` | {r['default']} | {r['unit']} | {r['allowed']} | {r['meaning']} |"
        for r in _rows(SECTIONS[section], _defaults(section))
    ]
    return "\n".join(rows)


def _defaults(section: str) -> Any:
    return DarrmsConfig() if section == WORLD else section_values()[section]


def _rows(cls: type, defaults: Any) -> list[dict[str, str]]:
    if issubclass(cls, ParamSet):
        rows = parameter_rows(cls)
    else:  # a set not yet declared with ``param``: its fields' types stand in for the ranges
        rows = [
            {"name": f.name, "default": "", "unit": "-", "allowed": str(f.type).replace(" | ", " or "), "meaning": ""}
            for f in dataclasses.fields(cls)
            if not dataclasses.is_dataclass(getattr(defaults, f.name))
        ]
    return [{**r, "default": repr(getattr(defaults, r["name"]))} for r in rows]


def action_markdown() -> str:
    doc = act.__doc__ or ""
    return "\n".join(line for line in doc.splitlines() if line.startswith("|"))


def blocks() -> dict[str, str]:
    return {
        "observation": observation_table(DarrmsConfig()),
        "action": action_markdown(),
        **{section: parameter_markdown(section) for section in SECTIONS},
    }


_BLOCK = re.compile(r"(<!-- BEGIN GENERATED: (\w+) -->\n)(.*?)(<!-- END GENERATED: \2 -->)", re.S)


def render(text: str) -> str:
    """``text`` with every generated block replaced by its current content."""
    table = blocks()

    def sub(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in table:
            raise ValueError(f"README block {name!r} is unknown; known blocks: {sorted(table)}")
        return f"{m.group(1)}{table[name]}\n{m.group(4)}"

    return _BLOCK.sub(sub, text)


def write(path: Path) -> bool:
    """Rewrite the generated blocks of ``path``; True if anything changed.

    A file without any block is refused (``ValueError``): "already current" would hide a wrong path.
    """
    old = path.read_text()
    if not _BLOCK.search(old):
        marks = "<!-- BEGIN GENERATED: NAME --> ... <!-- END GENERATED: NAME -->"
        raise ValueError(f"it has no generated block ({marks}) to update; known blocks: {sorted(blocks())}")
    new = render(old)
    if new != old:
        path.write_text(new)
    return new != old
