"""A trained policy beside the scripted ones, from Python: what the training examples print at the end.

:func:`evaluate_learned` runs the paired benchmark (the same as ``darrms-bench
run --policies fixed,darrms,learned:PATH``) and returns a small Markdown table
of what a learner cares about: return, reach rate, collisions, time to goal,
data rate, and the attention radius near a closing neighbour and alone.
Rates are over cooperative agent-episodes; the radii are the summary's means
over episodes (see :mod:`benchmarks.metrics`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmarks.executors import run_benchmark
from benchmarks.metrics import FAR_M, NEAR_M
from benchmarks.records import by_policy
from benchmarks.summary import summarize, timed_out
from benchmarks.tasks import make_tasks
from policies.learned import PREFIX, load_mlp

COLUMNS = (
    "Policy",
    "Return",
    "Reach rate",
    "Collided agents (pairs)",
    "Time to goal (s)",
    "Data (kB/s)",
    f"Radius, closing within {NEAR_M:g} m (m)",
    f"Radius, no one within {FAR_M:g} m (m)",
    "Near / alone",
)


def evaluate_learned(
    path: str | Path,
    *,
    scenarios: int = 20,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    workers: int = 1,
    policies: Sequence[str] = ("fixed", "darrms"),
    out: str | Path | None = None,
) -> str:
    """The paired benchmark of ``learned:PATH`` beside ``policies`` (the first the baseline), as Markdown.

    ``overrides`` are the world's (default: the ``env`` the file says it was
    trained with, so the policy meets the world it knows). The run's files go
    to ``out`` (default: a temporary directory, removed afterwards).
    """
    world = dict(load_mlp(path).meta.get("env", {}) if overrides is None else overrides)
    names = [*policies, f"{PREFIX}{path}"]
    tasks = make_tasks(names, scenarios, seed, world)
    if out is not None:
        return _table(run_benchmark(tasks, out, workers=workers, progress=False), names)
    with tempfile.TemporaryDirectory(prefix="darrms-eval-") as tmp:
        return _table(run_benchmark(tasks, tmp, workers=workers, progress=False), names)


def _table(records: list[dict[str, Any]], names: Sequence[str]) -> str:
    summary = summarize(records, names)
    groups = by_policy([r for r in records if not timed_out(r)], names)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for name in names:
        s, rs = summary["policies"][name], groups[name]
        agents = max(1, sum(r["n_coop"] for r in rs))
        reach = sum(r["arrived"] for r in rs) / agents
        collided = sum(sum(r["collided"]) for r in rs) / agents
        near, alone = s["radius_near_closing_m"], s["radius_alone_m"]
        cells = [
            f"`{name}`",
            _f(s["mean_return"], ".2f"),
            f"{reach:.1%}",
            f"{collided:.1%} ({s['collisions']})",
            _f(s["time_to_goal_s"], ".2f"),
            _f(s["data_kBps"], ".2f"),
            _f(near, ".1f"),
            _f(alone, ".1f"),
            _f(near / alone if near is not None and alone else None, ".2f"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _f(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


__all__ = ["COLUMNS", "evaluate_learned"]
