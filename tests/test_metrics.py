"""The metrics table drives records, summary, CSV, Markdown and plots: adding a metric is one row."""

from __future__ import annotations

import csv
import json

import design_schema

from benchmarks import cli, metrics
from benchmarks.metrics import RECORD_FIELDS, TIMING_FIELDS, Metric, Plot
from benchmarks.summary import PAIRED_METRICS, POLICY_KEYS, table_rows


def test_the_table_gives_the_record_schema_and_the_summary_keys():
    assert RECORD_FIELDS == design_schema.RECORD_FIELDS
    assert TIMING_FIELDS == ("planner_cpu_ms_per_s", "decision_cpu_p99_ms", "decision_cpu_max_ms", "wall_time_s")
    assert set(POLICY_KEYS) >= design_schema.POLICY_KEYS
    assert set(PAIRED_METRICS) == design_schema.PAIRED_METRICS
    assert PAIRED_METRICS["time_to_goal_s"] == "mean_time_to_goal_s"  # paired per episode, over arrived agents
    labels = [m.label for m in table_rows()]
    # The paper's Table first, in its order.
    assert labels[:3] == [
        "Average attention radius (m)",
        "Average time to destination (s)",
        "Average resource consumption rate (kB/s)",
    ]
    assert labels[-1] == "Episodes"


ROW = Metric(
    "arrived_share",
    lambda ep: len(ep.arrived_times) / len(ep.stats.coop),
    reducer=metrics.mean,
    label="Share of agents home",
    fmt=".2f",
    paired="share of agents home",
    plot=Plot("arrived_share.png", "distribution", "Share home", "share", "episodes"),
)


def test_adding_a_metric_is_one_row(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(metrics, "METRICS", (*metrics.METRICS, ROW))
    out = tmp_path / "run"
    argv = ["run", "--policies", "goal_seeking,fixed", "--scenarios", "2", "--out", str(out), "--workers", "1"]
    assert cli.main([*argv, "--no-progress", "--set", "max_steps=150"]) == 0
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert all(tuple(r) == (*RECORD_FIELDS, "arrived_share") for r in records)
    assert all(r["arrived_share"] == r["arrived"] / r["n_coop"] for r in records)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policies"]["fixed"]["arrived_share"] is not None
    assert summary["paired"]["fixed"]["arrived_share"]["n_pairs"] == 2
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert "arrived_share" in rows[0] and "arrived_share_ratio" in rows[1]
    md = (out / "summary.md").read_text()
    assert "Share of agents home" in md and "share of agents home" in md
    assert (out / "arrived_share.png").stat().st_size > 0
    final = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "arrived_share" in final["ratios"]["fixed"]
