"""Summary statistics on synthetic records, checked against hand computations."""

from __future__ import annotations

import csv
import json
import math

import design_schema
import numpy as np
import pytest
from scipy import stats

from benchmarks.plots import PLOT_FILES, write_plots
from benchmarks.summary import (
    PAIRED_KEYS,
    PAIRED_METRICS,
    POLICY_KEYS,
    format_markdown,
    paired_difference,
    summarize,
    write_summary,
)


def _record(
    policy, i, ttg, data, cpu, collisions=0, radius=50.0, solves=10, fallbacks=0, overrides=0, noncoop_collisions=0
):
    arrived = [t for t in ttg if t is not None]
    return {
        "policy": policy,
        "scenario_index": i,
        "seed": 1000 + i,
        "time_to_goal_s": ttg,
        "mean_time_to_goal_s": float(np.mean(arrived)) if arrived else None,
        "makespan_s": max(arrived) if len(arrived) == len(ttg) else None,
        "collisions": collisions,
        "noncoop_collisions": noncoop_collisions,
        "success": len(arrived) == len(ttg) and collisions == 0,
        "mean_return": 30.0 - collisions,
        "attention_radius_mean_m": radius,
        "radius_near_closing_m": radius if i % 4 else None,  # no closing encounter: no value, not 0
        "near_closing_steps": 10 if i % 4 else 0,
        "radius_alone_m": radius / 2,
        "alone_steps": 100,
        "interaction_fraction": 0.25,
        "data_kBps": data,
        "solves": solves,
        "fallbacks": fallbacks,
        "safety_overrides": overrides,
        "planner_cpu_ms_per_s": cpu,
        "decision_cpu_p99_ms": 10 * cpu,
        "decision_cpu_max_ms": 20 * cpu + i,
        "min_separation_m": 6.0 + i,
        "radius_trace": [radius] * (5 + i),
        "check_kBps": 0.0,
        "plan_checks": 0,
        "plans_kept": 0,
        "order_searches": 0,
        "decision_overruns": 0,
        "prediction_failures": 0,
        "input_faults": 0,
    }


@pytest.fixture
def synthetic():
    rng = np.random.default_rng(0)
    base, other = [], []
    for i in range(8):
        t = 30 + rng.normal(size=3)
        base.append(
            _record(
                "fixed", i, t.tolist(), 470 + rng.normal(), 5 + rng.random(), radius=100.0, noncoop_collisions=i % 2
            )
        )
        t2 = (t + 2 + rng.normal(size=3)).tolist()
        if i == 5:
            t2 = [None, None, None]  # nobody arrived: left out of the time pairing
        other.append(_record("darrms", i, t2, 220 + rng.normal(), 3 + rng.random(), collisions=int(i == 5)))
    other.append(_record("darrms", 99, [31.0, 31.0, 31.0], 200.0, 2.0))  # no baseline partner
    return base, other


def test_paired_statistics_match_a_hand_computation(synthetic):
    base, other = synthetic
    s = summarize(base + other, ["fixed", "darrms"], config={"scenario": "circle_crossing"})
    for metric, field in PAIRED_METRICS.items():
        by_i = {r["scenario_index"]: r[field] for r in base}
        pairs = [(by_i[r["scenario_index"]], r[field]) for r in other if r["scenario_index"] in by_i]
        pairs = [(x, y) for x, y in pairs if x is not None and y is not None]
        x, y = np.array(pairs).T
        d = y - x
        n = len(d)
        half = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n)
        got = s["paired"]["darrms"][metric]
        assert set(got) == set(PAIRED_KEYS)
        assert got["n_pairs"] == n == (7 if metric == "time_to_goal_s" else 8)
        assert got["ratio"] == pytest.approx(y.mean() / x.mean())
        assert got["diff_mean"] == pytest.approx(d.mean())
        assert got["diff_ci95"] == pytest.approx([d.mean() - half, d.mean() + half])
    assert s["paired"]["darrms"]["baseline"] == "fixed"
    assert "fixed" not in s["paired"]


def test_policy_aggregates(synthetic):
    base, other = synthetic
    s = summarize(base + other, ["fixed", "darrms"])
    assert s["n_scenarios"] == 9
    d = s["policies"]["darrms"]
    assert set(d) == set(POLICY_KEYS) and set(d) >= design_schema.POLICY_KEYS
    assert d["episodes"] == 9 and d["collisions"] == 1 and d["collision_episodes"] == 1
    assert d["success_rate"] == pytest.approx(8 / 9)
    arrived = [t for r in other for t in r["time_to_goal_s"] if t is not None]
    assert d["time_to_goal_s"] == pytest.approx(np.mean(arrived))  # over agents, not episodes
    assert d["planner_cpu_ms_per_s"] == pytest.approx(np.median([r["planner_cpu_ms_per_s"] for r in other]))
    assert d["solves"] == pytest.approx(10.0)
    assert s["policies"]["fixed"]["attention_radius_m"] == pytest.approx(100.0)
    assert d["makespan_s"] == pytest.approx(np.mean([r["makespan_s"] for r in other if r["makespan_s"] is not None]))
    fixed = s["policies"]["fixed"]
    # Non-cooperative pairs are totalled apart and leave the team's collisions and success alone.
    assert fixed["noncoop_collisions"] == 4 and fixed["collisions"] == 0 and fixed["success_rate"] == 1.0
    assert d["decision_cpu_p99_ms"] == pytest.approx(np.median([r["decision_cpu_p99_ms"] for r in other]))
    assert d["decision_cpu_max_ms"] == pytest.approx(max(r["decision_cpu_max_ms"] for r in other))


def test_degenerate_pairs_give_null_or_point_intervals():
    assert paired_difference([], [])["ratio"] is None
    one = paired_difference([2.0], [3.0])
    assert one["diff_mean"] == 1.0 and one["diff_ci95"] is None and one["ratio"] == 1.5
    same = paired_difference([1.0, 2.0, 3.0], [2.0, 3.0, 4.0])
    assert same["diff_ci95"] == [1.0, 1.0]
    assert paired_difference([0.0, 0.0], [1.0, 2.0])["ratio"] is None


def test_summary_files_are_strict_and_complete(tmp_path, synthetic):
    base, other = synthetic
    other[0]["planner_cpu_ms_per_s"] = None  # e.g. an episode with no agent-seconds
    s = summarize(base + other, ["fixed", "darrms"], config={"scenario": "circle_crossing", "n_coop": 3})
    paths = write_summary(s, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert set(data) == {"n_scenarios", "config", "policies", "paired"}
    json.dumps(data, allow_nan=False)
    assert "NaN" not in paths["json"].read_text()
    md = paths["md"].read_text()
    for label in (
        "Average attention radius (m)",
        "Average time to destination (s)",
        "Average resource consumption rate (kB/s)",
        "Success rate",
        "Planner CPU",
        "95% CI",
    ):
        assert label in md
    assert md == format_markdown(s)
    rows = list(csv.DictReader(paths["csv"].open()))
    assert [r["policy"] for r in rows] == ["fixed", "darrms"]
    assert rows[0]["data_kBps_ratio"] == "" and float(rows[1]["data_kBps_ratio"]) > 0


def test_plots_are_written(tmp_path, synthetic):
    base, other = synthetic
    paths = write_plots(base + other, tmp_path, ["fixed", "darrms"], collision_distance_m=4.0)
    assert [p.name for p in paths] == list(PLOT_FILES)
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_a_policy_with_no_finished_episode_reads_n_a_not_zero_collisions():
    """Every episode timed out: 0 collisions would claim a safety no episode showed."""
    from benchmarks import metrics
    from benchmarks.summary import _cell

    collisions = next(m for m in metrics.summarised() if m.key == "collisions")
    episodes = next(m for m in metrics.summarised() if m.key == "episodes")
    none_finished = {"episodes": 0, "collisions": 0, "collision_episodes": 0}
    assert _cell(collisions, none_finished) == "n/a" and _cell(episodes, none_finished) == "0"
    assert _cell(collisions, {**none_finished, "episodes": 2}) == "0 / 0"
