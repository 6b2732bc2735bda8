"""Behaviour is pinned: a few of the golden episodes replay to the same records, field for field.

The whole baseline is checked by hand after a refactor with
``darrms-bench run --scenarios 20 --policies fixed,darrms,full_attention,goal_seeking --out DIR``
and ``python -m tests.golden.digest DIR`` (see ``tests/golden/digest.py``: floats may differ
across CPUs in their last bits, nothing else may).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import digest  # noqa: E402

from benchmarks.episode import run_episode  # noqa: E402
from benchmarks.tasks import make_tasks  # noqa: E402

POLICIES = ("fixed", "darrms", "full_attention", "goal_seeking")
REPLAYED = (0, 7, 13)


def _golden() -> dict[tuple[int, str], dict]:
    return {(r["scenario_index"], r["policy"]): r for r in digest.load(digest.GOLDEN)}


def test_golden_file_is_whole():
    golden = _golden()
    assert len(golden) == 20 * len(POLICIES)
    assert {p for _, p in golden} == set(POLICIES)


@pytest.mark.parametrize("scenario", REPLAYED)
def test_golden_episodes_replay_identically(scenario):
    golden = _golden()
    tasks = [t for t in make_tasks(list(POLICIES), scenario + 1) if t.scenario_index == scenario]
    for task in tasks:
        got = json.loads(json.dumps(digest.behaviour(run_episode(task)), sort_keys=True))
        changed = digest.differences(got, golden[(scenario, task.policy)])
        assert not changed, f"scenario {scenario}, policy {task.policy} changed: {changed}"


def test_floats_may_differ_in_their_last_bits_and_nothing_else_may():
    record = {"mean_return": 36.597813308084774, "steps": 276, "collided": [False, True], "radius": [40.5, 33.9]}
    assert not digest.differences(
        {**record, "mean_return": 36.59781330808477, "radius": [40.5, 33.900000000000006]}, record
    )
    for change in ({"steps": 277}, {"collided": [False, False]}, {"mean_return": 36.5978134}, {"radius": [40.5]}):
        assert digest.differences({**record, **change}, record).keys() == change.keys()
    assert digest.differences({"solves": 1}, {"solves": 1.0}) and digest.differences({}, {"steps": 1})
