"""Aggregate episode records into the paper's Table, with paired differences.

Every summarised quantity is a row of :data:`benchmarks.metrics.METRICS` (its
``reducer``, ``label``, ``fmt`` and ``paired``); this module only applies
them. Per policy (``summary["policies"][name]``), with today's table:

- ``episodes``; ``collisions`` (sum of the team's colliding pairs: those with
  a cooperative agent, DESIGN §6) and ``collision_episodes``;
  ``noncoop_collisions`` (pairs of two non-cooperative agents, reported
  apart); ``success_rate`` (every cooperative agent home and none of them in
  a collision; never lowered by a non-cooperative pair);
- ``time_to_goal_s``: mean over every cooperative agent that arrived;
- ``makespan_s``: mean over episodes where every cooperative agent arrived;
- ``attention_radius_m``, ``interaction_fraction``, ``data_kBps``: means of
  the per-episode values (each scenario weighs the same);
- ``solves``: mean per episode; ``fallbacks``, ``safety_overrides``: totals
  (like collisions, they are events that should not happen);
- ``planner_cpu_ms_per_s``: the **median** of the per-episode values (noisy);
  ``decision_cpu_p99_ms``: the median over episodes of each episode's 99th
  percentile of one ``act()`` call's CPU; ``decision_cpu_max_ms``: the worst
  call of any episode;
- ``min_separation_m``: the smallest separation seen in any episode.

Paired (``summary["paired"][name]``, every policy against the first, the
baseline): over scenarios both have run, per metric, ``n_pairs``, the two
means, their ``ratio`` (policy / baseline), ``diff_mean`` (policy minus
baseline) and ``diff_ci95``, a Student-t 95% interval on the per-scenario
differences (scipy). ``time_to_goal_s`` pairs the per-episode mean over the
agents that arrived, so scenarios where either policy got no agent home are
left out of that metric (``n_pairs`` says how many remain).

Episodes stopped by the episode timeout are failures, not data: they are left
out of every metric above and counted per policy as ``timed_out`` (a key
present only when some episode timed out, so a normal run's summary is
unchanged), and ``summary.md`` says so under the Table.

Missing values are ``None`` (JSON ``null``), never NaN. The files are written
atomically (temp file, then rename), so a full disk never leaves a truncated
summary behind.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from benchmarks import metrics
from benchmarks.records import TIMED_OUT, atomic_write, by_policy, to_json_value, write_csv, write_json

PAIRED_KEYS = ("n_pairs", "baseline_mean", "mean", "ratio", "diff_mean", "diff_ci95")
CONFIDENCE = 0.95


def policy_keys() -> tuple[str, ...]:
    """A policy's summary keys, in table order."""
    return tuple(m.key for m in metrics.summarised())


def paired_metrics() -> dict[str, str]:
    """Summary metric -> the per-episode record field that is paired."""
    return {m.key: m.pair_field for m in metrics.paired()}


POLICY_KEYS = policy_keys()
PAIRED_METRICS = paired_metrics()


def policy_summary(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The Table's column for one policy's records: each summarised metric's reducer over its field."""
    return {m.key: m.reducer([r[m.field] for r in records]) for m in metrics.summarised()}  # type: ignore[misc]


def paired_difference(baseline: Sequence[float], other: Sequence[float]) -> dict[str, Any]:
    """Means, ratio of means and the t-interval of ``other - baseline`` over matched pairs."""
    b = np.asarray(baseline, dtype=float)
    o = np.asarray(other, dtype=float)
    n = len(b)
    if n == 0:
        return dict.fromkeys(PAIRED_KEYS) | {"n_pairs": 0}
    d = o - b
    mean_b, mean_o, mean_d = float(b.mean()), float(o.mean()), float(d.mean())
    ci: list[float] | None = None
    if n >= 2:
        sem = float(stats.sem(d))
        if sem > 0:
            lo, hi = stats.t.interval(CONFIDENCE, n - 1, loc=mean_d, scale=sem)
            ci = [float(lo), float(hi)]
        else:  # every difference equal: the interval is that point
            ci = [mean_d, mean_d]
    return {
        "n_pairs": n,
        "baseline_mean": mean_b,
        "mean": mean_o,
        "ratio": mean_o / mean_b if mean_b != 0 else None,
        "diff_mean": mean_d,
        "diff_ci95": ci,
    }


def _pairs(
    base: Sequence[Mapping[str, Any]], other: Sequence[Mapping[str, Any]], field: str
) -> tuple[list[float], list[float]]:
    by_scenario = {(r["scenario_index"], r["seed"]): r for r in base}
    xs, ys = [], []
    for r in sorted(other, key=lambda r: r["scenario_index"]):
        b = by_scenario.get((r["scenario_index"], r["seed"]))
        if b is None:
            continue
        x, y = b.get(field), r.get(field)
        if x is None or y is None or not (math.isfinite(x) and math.isfinite(y)):
            continue
        xs.append(float(x))
        ys.append(float(y))
    return xs, ys


def summarize(
    records: Sequence[Mapping[str, Any]],
    policies: Sequence[str] | None = None,
    config: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``summary.json``'s content: ``n_scenarios``, ``config``, ``policies``, ``paired``.

    ``policies`` fixes the column order; the first is the baseline. By default
    the order is that of first appearance in ``records``.
    """
    finished = [r for r in records if not timed_out(r)]
    groups = by_policy(finished, policies)
    names = list(groups)
    paired: dict[str, Any] = {}
    for name in names[1:]:
        entry: dict[str, Any] = {"baseline": names[0]}
        for metric, field in paired_metrics().items():
            entry[metric] = paired_difference(*_pairs(groups[names[0]], groups[name], field))
        paired[name] = entry
    summary = {
        "n_scenarios": len({r["scenario_index"] for r in records if r["policy"] in groups}),
        "config": dict(config) if config is not None else {},
        "policies": {p: policy_summary(rs) for p, rs in groups.items()},
        "paired": paired,
    }
    for p, rs in by_policy([r for r in records if timed_out(r)], names).items():
        if rs:
            summary["policies"][p]["timed_out"] = len(rs)
    return to_json_value(summary)


def timed_out(record: Mapping[str, Any]) -> bool:
    """Whether the record is of an episode stopped by the episode timeout."""
    return record.get(TIMED_OUT) is True


def timed_out_counts(summary: Mapping[str, Any]) -> dict[str, int]:
    """``{policy: episodes timed out}``, for the policies that had any."""
    return {p: s["timed_out"] for p, s in summary["policies"].items() if s.get("timed_out")}


# --- formats -------------------------------------------------------------------------------------
def _fmt(value: Any, spec: str) -> str:
    if value is None:
        return "n/a"
    return format(value, spec)


def _cell(metric: metrics.Metric, policy: Mapping[str, Any]) -> str:
    if not policy.get("episodes", 1) and metric.key != "episodes":
        return "n/a"  # every episode timed out: "0 collisions" would claim a safety no episode showed
    if callable(metric.fmt):
        return metric.fmt(policy)
    return _fmt(policy[metric.key], metric.fmt)


def table_rows() -> list[metrics.Metric]:
    """The rows of summary.md: the paper's Table first, then every other labelled metric in table order."""
    labelled = [m for m in metrics.summarised() if m.label]
    paper = sorted((m for m in labelled if m.paper_row is not None), key=lambda m: m.paper_row or 0)
    return paper + [m for m in labelled if m.paper_row is None]


def _md_table(header: list[str], rows: list[list[str]], align: str) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def format_markdown(summary: Mapping[str, Any]) -> str:
    """The Table (rows = metrics, columns = policies), then the paired differences."""
    names = list(summary["policies"])
    cfg = summary.get("config", {})
    lines = [
        "# darrms-bench summary",
        "",
        f"{summary['n_scenarios']} scenarios, `{_played(cfg)}`, "
        f"{cfg.get('n_coop', '?')} cooperative + {cfg.get('n_noncoop', '?')} non-cooperative "
        f"(`{cfg.get('noncoop_behavior', '?')}`); baseline: `{names[0] if names else '-'}`.",
        "",
    ]
    rows = [[m.label or ""] + [_cell(m, summary["policies"][p]) for p in names] for m in table_rows()]
    lines += _md_table(["Metric"] + [f"`{p}`" for p in names], rows, "---")
    if summary["paired"]:
        lines += ["", f"Paired differences against the baseline (policy minus baseline, {CONFIDENCE:.0%} CI):", ""]
        header = ["Comparison", "Metric", "Pairs", "Baseline mean", "Policy mean", "Ratio", "Mean diff", "95% CI"]
        lines += _md_table(header, _paired_rows(summary["paired"]), "---")
    failed = timed_out_counts(summary)
    if failed:
        listed = ", ".join(f"`{p}`: {n}" for p, n in failed.items())
        lines += ["", f"**Timed out** (episodes stopped by --episode-timeout, left out of every metric): {listed}."]
    return "\n".join(lines) + "\n"


def _played(cfg: Mapping[str, Any]) -> str:
    """The scenario family, or the user's layouts (by hash) when they replaced it."""
    sha = cfg.get("layouts_sha256")
    return f"layouts {sha[:12]}" if sha else str(cfg.get("scenario", "?"))


def _paired_rows(paired: Mapping[str, Any]) -> list[list[str]]:
    rows = []
    for name, entry in paired.items():
        for m in metrics.paired():
            e = entry[m.key]
            ci = e["diff_ci95"]
            rows.append(
                [
                    f"`{name}` vs `{entry['baseline']}`",
                    m.paired or "",
                    str(e["n_pairs"]),
                    _fmt(e["baseline_mean"], ".4g"),
                    _fmt(e["mean"], ".4g"),
                    _fmt(e["ratio"], ".3f"),
                    _fmt(e["diff_mean"], "+.4g"),
                    f"[{ci[0]:+.4g}, {ci[1]:+.4g}]" if ci else "n/a",
                ]
            )
    return rows


def csv_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per policy: its metrics, then its paired statistics against the baseline."""
    rows = []
    any_timed_out = bool(timed_out_counts(summary))
    for i, (name, s) in enumerate(summary["policies"].items()):
        row: dict[str, Any] = {"policy": name, "role": "baseline" if i == 0 else "compared"}
        row.update({k: s.get(k) for k in policy_keys()})
        if any_timed_out:
            row["timed_out"] = s.get("timed_out", 0)
        entry = summary["paired"].get(name, {})
        for metric in paired_metrics():
            e = entry.get(metric, {})
            ci = e.get("diff_ci95") or [None, None]
            row[f"{metric}_n_pairs"] = e.get("n_pairs")
            row[f"{metric}_ratio"] = e.get("ratio")
            row[f"{metric}_diff_mean"] = e.get("diff_mean")
            row[f"{metric}_diff_ci95_low"] = ci[0]
            row[f"{metric}_diff_ci95_high"] = ci[1]
        rows.append(row)
    return rows


def write_summary(summary: Mapping[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """Write ``summary.md``, ``summary.csv`` and ``summary.json`` into ``out_dir``."""
    out = Path(out_dir)
    paths = {"md": out / "summary.md", "csv": out / "summary.csv", "json": out / "summary.json"}
    atomic_write(paths["md"], format_markdown(summary))
    write_csv(paths["csv"], csv_rows(summary), "policy")
    write_json(paths["json"], summary)
    return paths


def key_ratios(summary: Mapping[str, Any]) -> dict[str, dict[str, float | None]]:
    """``{policy: {metric: ratio}}`` for every compared policy, for the CLI's last JSON line."""
    return {name: {m: entry[m]["ratio"] for m in paired_metrics()} for name, entry in summary["paired"].items()}
