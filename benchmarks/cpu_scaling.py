"""Per-agent planner CPU against team size, side by side: every team size's episodes interleaved in one pool.

``darrms-bench scale`` runs its points one after another, minutes apart. On a
machine whose speed swings by a fifth within the hour, the ratio of two points'
CPU then carries that swing too: the same code read N = 32 against N = 4 as
2.88x in one scale run and 3.26x in another. Here the episodes of the points
alternate in one process pool, so each point's CPU is sampled over the same
minutes. The tasks (scenarios, seeds, layouts) are the scale run's, so the
trajectories and bytes are too; only when each episode runs differs. Usage::

    python -m benchmarks.cpu_scaling --agents 4,32 --noncoop 1,2 --scenarios 20 --workers 2

Prints, per point and policy, the median over episodes of the planner CPU per
agent-second (the scale table's column) and of the p99 team decision, and
each point's CPU against the first point's.
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from benchmarks.episode import run_episode
from benchmarks.scale import ScalePoint, point_tasks, scale_points


def interleave(groups: Sequence[Sequence[Any]]) -> list[Any]:
    """Round robin over the groups: the first of each, then the second of each, and so on."""
    marker = object()
    rounds = itertools.zip_longest(*groups, fillvalue=marker)
    return [item for batch in rounds for item in batch if item is not marker]


def run_cpu_scaling(
    points: Sequence[ScalePoint], policies: Sequence[str], seed: int = 0, workers: int = 2
) -> list[dict[str, Any]]:
    """One row per point and policy: median planner CPU per agent-second and p99 decision, and the CPU ratio
    against the first point's (same policy)."""
    groups = [[(p, t) for t in point_tasks(p, policies, seed, {}, None)] for p in points]
    order = interleave(groups)
    with ProcessPoolExecutor(workers) as pool:
        records = list(pool.map(run_episode, [t for _, t in order], chunksize=1))
    rows = []
    for point in points:
        for policy in policies:
            mine = [r for (p, _), r in zip(order, records, strict=True) if p == point and r["policy"] == policy]
            rows.append(
                {
                    "n_coop": point.n_coop,
                    "n_noncoop": point.n_noncoop,
                    "policy": policy,
                    "episodes": len(mine),
                    "planner_cpu_ms_per_s": float(np.median([r["planner_cpu_ms_per_s"] for r in mine])),
                    "decision_cpu_p99_ms": float(np.median([r["decision_cpu_p99_ms"] for r in mine])),
                }
            )
    first = {r["policy"]: r["planner_cpu_ms_per_s"] for r in rows if r["n_coop"] == points[0].n_coop}
    for r in rows:
        r["cpu_ratio_to_first"] = r["planner_cpu_ms_per_s"] / first[r["policy"]]
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    head = "| N coop | N non-coop | policy | episodes | planner CPU ms per agent-s | p99 decision ms | CPU / first N |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['n_coop']} | {r['n_noncoop']} | `{r['policy']}` | {r['episodes']} | "
            f"{r['planner_cpu_ms_per_s']:.2f} | {r['decision_cpu_p99_ms']:.1f} | {r['cpu_ratio_to_first']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="4,32", help="cooperative team sizes, comma-separated")
    parser.add_argument("--noncoop", default=None, help="non-cooperative agents: one value or one per size")
    parser.add_argument("--scenarios", default="20", help="scenarios: one value or one per size")
    parser.add_argument("--policies", default="fixed,darrms")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    args = parser.parse_args(argv)
    ints = lambda text: [int(v) for v in text.split(",")]  # noqa: E731
    noncoop = ints(args.noncoop) if args.noncoop else None
    points = scale_points(ints(args.agents), noncoop, ints(args.scenarios))
    rows = run_cpu_scaling(points, args.policies.split(","), args.seed, args.workers)
    print(json.dumps(rows, indent=1) if args.json else format_table(rows))


if __name__ == "__main__":
    main()
