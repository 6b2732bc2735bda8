"""``darrms-bench scale``: the paired benchmark swept over the team size, as one table and one plot against N.

Each point of the sweep is an ordinary run in its own directory ``OUT/n<N>``,
with its records, manifest and summary, so an interrupted sweep resumes point
by point like ``run`` does. The points are played together
(:func:`benchmarks.executors.run_benchmarks`), their episodes interleaved, so
that their CPU columns sample the same minutes of the machine: per-agent CPU
at N = 32 against N = 4 is a side-by-side ratio. The layouts
grow with the team (``density_reference_agents``), so the density of starts
stays the paper's at every N. The table's columns are summary keys of the
metrics table (:data:`benchmarks.metrics.METRICS`), plus the paired ratios
against the baseline; nothing is computed here that the summary does not.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.executors import run_benchmarks
from benchmarks.records import atomic_write, write_csv, write_json
from benchmarks.summary import summarize, write_summary
from benchmarks.tasks import EpisodeTask, PolicyOverrides, make_tasks
from darrms_env.checks import fail, integer

SWEPT = ("n_coop", "n_noncoop")
FILES = {"md": "scale.md", "csv": "scale.csv", "json": "scale.json", "plot": "scale.png"}


@dataclass(frozen=True)
class ScalePoint:
    """One team size of the sweep: ``n_coop`` cooperative and ``n_noncoop`` non-cooperative agents."""

    n_coop: int
    n_noncoop: int
    scenarios: int

    @property
    def name(self) -> str:
        """The point's run directory under the sweep's."""
        return f"n{self.n_coop}"


def default_noncoop(n_coop: int) -> int:
    """The bar's rule (issue 8): one non-cooperative agent below 8 cooperative ones, two from 8."""
    return 1 if n_coop < 8 else 2


def scale_points(
    agents: Sequence[int], noncoop: Sequence[int] | None = None, scenarios: Sequence[int] = (10,)
) -> list[ScalePoint]:
    """The sweep: ``noncoop`` and ``scenarios`` are one value for every N, or one per N."""
    if not agents or len(set(agents)) != len(agents):
        fail("--agents", list(agents), "at least one cooperative team size, none twice")
    nc = [default_noncoop(n) for n in agents] if noncoop is None else _per_point("--noncoop", noncoop, agents)
    sc = _per_point("--scenarios", scenarios, agents)
    return [
        ScalePoint(integer("--agents", n, 1, 256), integer("--noncoop", m, 0, 255), integer("--scenarios", s, 1))
        for n, m, s in zip(agents, nc, sc, strict=True)
    ]


def _per_point(name: str, values: Sequence[int], agents: Sequence[int]) -> list[int]:
    if len(values) == 1:
        return list(values) * len(agents)
    if len(values) != len(agents):
        fail(name, list(values), f"one value, or one per --agents count ({len(agents)}: {list(agents)})")
    return list(values)


@dataclass(frozen=True)
class Column:
    """A column of the scale table: a policy's summary key (or a paired ratio), its header and format."""

    key: str
    header: str
    fmt: str
    ratio_of: str | None = None  # the paired metric whose ratio against the baseline this is


COLUMNS: tuple[Column, ...] = (
    Column("data_kBps", "data kB/s per agent", ".2f"),
    Column("solves", "solves / episode", ".1f"),
    Column("solves_per_agent", "solves / agent", ".2f"),
    Column("planner_cpu_ms_per_s", "planner CPU ms per agent-s", ".2f"),
    Column("decision_cpu_p99_ms", "p99 team decision ms", ".1f"),
    Column("decision_cpu_max_ms", "worst team decision ms", ".1f"),
    Column("collisions", "team collisions", "d"),
    Column("noncoop_collisions", "non-coop collisions", "d"),
    Column("success_rate", "success", ".1%"),
    Column("time_ratio", "time ratio", ".3f", ratio_of="time_to_goal_s"),
    Column("data_ratio", "data ratio", ".3f", ratio_of="data_kBps"),
)


@dataclass(frozen=True)
class Panel:
    """One panel of ``scale.png``: columns drawn against N (the first solid, the next dashed), per policy."""

    title: str
    keys: tuple[str, ...]
    line: str | None = None  # a reference drawn across: "dt_ms" (the step) or "one" (ratio 1)


PANELS: tuple[Panel, ...] = (
    Panel("data rate per agent (kB/s)", ("data_kBps",)),
    Panel("solves per agent per episode", ("solves_per_agent",)),
    Panel("planner CPU (ms per agent-s, median)", ("planner_cpu_ms_per_s",)),
    Panel("team decision CPU (ms): p99 solid, worst dashed", ("decision_cpu_p99_ms", "decision_cpu_max_ms"), "dt_ms"),
    Panel("collisions: team solid, non-coop pairs dashed", ("collisions", "noncoop_collisions")),
    Panel("success rate", ("success_rate",)),
    Panel("ratio to baseline: time solid, data dashed", ("time_ratio", "data_ratio"), "one"),
)


def point_rows(point: ScalePoint, summary: Mapping[str, Any], layout_scale: float) -> list[dict[str, Any]]:
    """The table's rows of one point: one per policy, baseline first (its ratios are ``None``)."""
    rows = []
    for policy, s in summary["policies"].items():
        row: dict[str, Any] = {
            "n_coop": point.n_coop,
            "n_noncoop": point.n_noncoop,
            "scenarios": summary["n_scenarios"],
            "layout_scale": layout_scale,
            "policy": policy,
        }
        for c in COLUMNS:
            if c.ratio_of is not None:
                row[c.key] = summary["paired"].get(policy, {}).get(c.ratio_of, {}).get("ratio")
            elif c.key == "solves_per_agent":
                row[c.key] = s["solves"] / point.n_coop if s["solves"] is not None else None
            else:
                row[c.key] = s[c.key]
        rows.append(row)
    return rows


def point_tasks(
    point: ScalePoint,
    policies: Sequence[str],
    seed: int,
    env_overrides: Mapping[str, Any],
    policy_overrides: PolicyOverrides | None,
) -> list[EpisodeTask]:
    swept = sorted(set(env_overrides) & set(SWEPT))
    if swept:
        fail("--set", swept, "no team sizes: the sweep sets n_coop and n_noncoop (--agents, --noncoop)")
    overrides = {**env_overrides, "n_coop": point.n_coop, "n_noncoop": point.n_noncoop}
    return make_tasks(policies, point.scenarios, seed, overrides, policy_overrides=policy_overrides)


def run_scale(
    points: Sequence[ScalePoint],
    policies: Sequence[str],
    out: Path,
    *,
    seed: int = 0,
    env_overrides: Mapping[str, Any] | None = None,
    policy_overrides: PolicyOverrides | None = None,
    plots: bool = True,
    run_info: Mapping[str, Any] | None = None,
    **execution: Any,
) -> dict[str, Any]:
    """Run every point (tasks of all of them checked first), then write the table and the plot.

    ``execution`` goes to :func:`run_benchmarks` as it is (workers, backend,
    address, resume, progress, episode_timeout_s).

    Raises what :func:`run_benchmarks` raises; records of finished episodes
    are on disk in each point's directory whatever happens.
    """
    env_overrides = dict(env_overrides or {})
    tasks = {p: point_tasks(p, policies, seed, env_overrides, policy_overrides) for p in points}
    runs = [(ts, out / p.name, {**(run_info or {}), "scale_point": vars(p)}) for p, ts in tasks.items()]
    rows: list[dict[str, Any]] = []
    for (point, point_tasks_), records in zip(tasks.items(), run_benchmarks(runs, **execution), strict=True):
        first = point_tasks_[0]
        summary = summarize(records, policies, config=first.settings)
        write_summary(summary, out / point.name)
        rows += point_rows(point, summary, first.config.layout_scale)
    result = {"policies": list(policies), "points": [vars(p) | {"dir": p.name} for p in points], "rows": rows}
    paths = write_table(result, out)
    if plots:
        from benchmarks.plots import plot_scale

        dt_ms = tasks[points[0]][0].config.dt * 1000.0
        paths["plot"] = plot_scale(rows, list(policies), PANELS, out / FILES["plot"], {"dt_ms": dt_ms, "one": 1.0})
    result["files"] = {k: str(v) for k, v in paths.items()}
    return result


# --- the table ------------------------------------------------------------------------------------
def _cell(value: Any, fmt: str) -> str:
    return "n/a" if value is None else format(value, fmt)


def format_markdown(result: Mapping[str, Any]) -> str:
    header = ["N coop", "N non-coop", "scenarios", "policy"] + [c.header for c in COLUMNS]
    lines = [
        "# darrms-bench scale",
        "",
        f"Policies {', '.join(f'`{p}`' for p in result['policies'])} (baseline first; ratios are against it), "
        "layouts grown with N to keep the density of starts.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    for r in result["rows"]:
        cells = [str(r["n_coop"]), str(r["n_noncoop"]), str(r["scenarios"]), f"`{r['policy']}`"]
        cells += [_cell(r[c.key], c.fmt) for c in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table(result: Mapping[str, Any], out: Path) -> dict[str, Path]:
    """``scale.md``, ``scale.csv`` (one row per N and policy) and ``scale.json`` in ``out``."""
    paths = {k: out / FILES[k] for k in ("md", "csv", "json")}
    atomic_write(paths["md"], format_markdown(result))
    write_csv(paths["csv"], result["rows"], "n_coop")
    write_json(paths["json"], result)
    return paths


__all__ = [
    "COLUMNS",
    "FILES",
    "PANELS",
    "Column",
    "Panel",
    "ScalePoint",
    "default_noncoop",
    "format_markdown",
    "run_scale",
    "scale_points",
]
