"""Tables for the README, generated from the code so that docs cannot drift.

``darrms-bench docs --write README.md`` rewrites every block between
``<!-- BEGIN GENERATED: name -->`` and ``<!-- END GENERATED: name -->``;
``tests/test_docs.py`` fails when the README is stale.
"""

from __future__ import annotations

import re
from pathlib import Path

from darrms_env import DarrmsConfig, observation_table, parameter_table
from darrms_env import actions as act


def parameters_markdown() -> str:
    rows = ["| parameter | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    rows += [
        f"| `{r['name']}` | {r['default']} | {r['unit']} | {r['allowed']} | {r['meaning']} |" for r in parameter_table()
    ]
    return "\n".join(rows)


def action_markdown() -> str:
    doc = act.__doc__ or ""
    return "\n".join(line for line in doc.splitlines() if line.startswith("|"))


def blocks() -> dict[str, str]:
    return {
        "observation": observation_table(DarrmsConfig()),
        "action": action_markdown(),
        "parameters": parameters_markdown(),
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
    """Rewrite the generated blocks of ``path``; True if anything changed."""
    old = path.read_text()
    new = render(old)
    if new != old:
        path.write_text(new)
    return new != old
