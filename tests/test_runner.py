"""Tasks, episodes and executors: records, seeds, determinism, policy overrides, pools, resume and failures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import records as rec_io
from benchmarks.episode import run_episode
from benchmarks.executors import EpisodeError, run_benchmark
from benchmarks.metrics import RECORD_FIELDS, TIMING_FIELDS, strip_timing
from benchmarks.tasks import EpisodeTask, derive_seed, load_policy, make_tasks, run_identity
from darrms_env import DarrmsConfig
from policies.baselines import GoalSeekingPolicy

FAIL_SCENARIO = 2


class RaisingPolicy(GoalSeekingPolicy):
    """Goal-seeking, except that it raises on scenario FAIL_SCENARIO of base seed 0 (a policy bug)."""

    name = "raising"

    def reset(self, env_config, seed=None):
        super().reset(env_config, seed)
        self._bad = seed == derive_seed(0, FAIL_SCENARIO)

    def act(self, observations, infos):
        if self._bad:
            raise ZeroDivisionError("planner bug")
        return super().act(observations, infos)


RAISING = f"{__name__}:RaisingPolicy"


def test_seed_is_a_function_of_base_seed_and_index_only():
    seeds = [derive_seed(7, i) for i in range(50)]
    assert len(set(seeds)) == 50
    assert seeds == [derive_seed(7, i) for i in range(50)]
    assert derive_seed(8, 0) != derive_seed(7, 0)
    assert all(0 <= s < 2**53 for s in seeds)
    # The documented formula: the first word of SeedSequence(base).spawn(i + 1)[i], cut to 53 bits.
    child = np.random.SeedSequence(7).spawn(4)[3]
    assert seeds[3] == int(child.generate_state(1, np.uint64)[0] >> np.uint64(11))
    tasks = make_tasks(["goal_seeking", "fixed"], 3, base_seed=7)
    by_index = {}
    for t in tasks:
        by_index.setdefault(t.scenario_index, set()).add(t.seed)
    assert all(len(s) == 1 for s in by_index.values()), "policies must share each scenario's seed"


def test_record_schema_and_values():
    task = make_tasks(["goal_seeking"], 1, base_seed=3)[0]
    rec = run_episode(task)
    assert tuple(rec) == RECORD_FIELDS
    json.dumps(rec, allow_nan=False)  # strict JSON, no NaN/inf
    assert set(TIMING_FIELDS) <= set(rec)
    assert rec["n_coop"] == 3 and len(rec["time_to_goal_s"]) == 3 and len(rec["collided"]) == 3
    assert rec["arrived"] == sum(t is not None for t in rec["time_to_goal_s"])
    assert rec["success"] == (rec["arrived"] == 3 and rec["collisions"] == 0)
    assert rec["sim_time_s"] == pytest.approx(rec["steps"] * 0.1)
    assert rec["attention_radius_mean_m"] == pytest.approx(10.0)  # goal-seeking attends R_min
    assert rec["radius_p5_m"] <= rec["radius_p50_m"] <= rec["radius_p95_m"]
    assert len(rec["radius_trace"]) == int(np.ceil(rec["sim_time_s"] - 1e-9))
    assert rec["data_kBps"] == pytest.approx(rec["perception_kBps"])
    assert rec["data_kBps"] > 0 and rec["planner_cpu_ms_per_s"] >= 0
    for t, collided in zip(rec["time_to_goal_s"], rec["collided"], strict=True):
        assert (t is None) or not collided


def test_same_seed_same_record_except_timing():
    task = EpisodeTask(0, derive_seed(11, 0), "goal_seeking", {"scenario": "random", "noncoop_behavior": "erratic"})
    a, b = run_episode(task), run_episode(task)
    assert strip_timing(a) == strip_timing(b)
    other = run_episode(EpisodeTask(1, derive_seed(11, 1), "goal_seeking", dict(task.env_overrides)))
    assert strip_timing(other) != strip_timing(a)


def test_trace_holds_every_world_agent():
    task = EpisodeTask(0, 5, "goal_seeking", {"scenario": "symmetric"}, record_trace=True)
    rec = run_episode(task)
    trace = rec["trace"]
    pos = np.asarray(trace["positions"])
    assert pos.shape == (rec["steps"] + 1, 4, 2)
    assert trace["noncoop"] == [False, False, False, True]
    assert np.asarray(trace["alive"]).shape == (rec["steps"] + 1, 4)


def _sorted(records):
    return sorted((strip_timing(r) for r in records), key=lambda r: (r["scenario_index"], r["policy"]))


def test_one_worker_and_two_workers_give_the_same_records(tmp_path):
    tasks = make_tasks(["goal_seeking"], 6, base_seed=1, env_overrides={"scenario": "random"})
    inline = run_benchmark(tasks, tmp_path / "w1", workers=1, progress=False)
    pooled = run_benchmark(tasks, tmp_path / "w2", workers=2, progress=False)
    assert _sorted(inline) == _sorted(pooled)
    lines = (tmp_path / "w2" / rec_io.RECORDS_FILE).read_text().splitlines()
    assert len(lines) == 6
    assert _sorted(json.loads(line) for line in lines) == _sorted(pooled)


def test_runs_played_together_keep_their_own_directories_records_and_resume(tmp_path):
    from benchmarks.executors import run_benchmarks

    small = make_tasks(["goal_seeking"], 3, base_seed=1, env_overrides={"n_coop": 2})
    big = make_tasks(["goal_seeking"], 2, base_seed=1, env_overrides={"n_coop": 4})
    alone = [run_benchmark(ts, tmp_path / f"alone{i}", progress=False) for i, ts in enumerate((small, big))]
    runs = [(small, tmp_path / "a", {"point": 2}), (big, tmp_path / "b", {"point": 4})]
    together = run_benchmarks(runs, workers=2, progress=False)
    assert [_sorted(r) for r in together] == [_sorted(r) for r in alone]
    for name, n in (("a", 3), ("b", 2)):
        lines = (tmp_path / name / rec_io.RECORDS_FILE).read_text().splitlines()
        assert len(lines) == n and _sorted(json.loads(line) for line in lines) == _sorted(together["ab".index(name)])
        assert rec_io.read_manifest(tmp_path / name)["args"] == {"point": 2 if name == "a" else 4}
    # An interrupted sweep: one record of "b" lost; resuming plays only that one, into "b".
    path = tmp_path / "b" / rec_io.RECORDS_FILE
    path.write_text(path.read_text().splitlines()[0] + "\n")
    with pytest.raises(rec_io.RunDirError, match="--resume"):
        run_benchmarks(runs, progress=False)
    resumed = run_benchmarks(runs, resume=True, progress=False)
    assert [_sorted(r) for r in resumed] == [_sorted(r) for r in alone]


def test_existing_records_need_resume_and_a_matching_run(tmp_path):
    tasks = make_tasks(["goal_seeking"], 2)
    run_benchmark(tasks, tmp_path, progress=False)
    with pytest.raises(rec_io.RunDirError, match="--resume"):
        run_benchmark(tasks, tmp_path, progress=False)
    with pytest.raises(rec_io.RunDirError, match="different run"):
        run_benchmark(make_tasks(["goal_seeking"], 2, base_seed=9), tmp_path, resume=True, progress=False)
    assert len(run_benchmark(tasks, tmp_path, resume=True, progress=False)) == 2


def test_resume_drops_a_torn_last_line_and_keeps_the_rest_byte_identical(tmp_path):
    tasks = make_tasks(["goal_seeking"], 5)
    run_benchmark(tasks, tmp_path, progress=False)
    path = tmp_path / rec_io.RECORDS_FILE
    lines = path.read_text().splitlines(keepends=True)
    kept = "".join(lines[:2])
    path.write_text(kept + lines[2][:40])  # a write cut by a kill
    records = run_benchmark(tasks, tmp_path, resume=True, progress=False)
    text = path.read_text()
    assert text.startswith(kept)
    assert len(text.splitlines()) == 5 == len(records)
    assert len({rec_io.record_key(r) for r in records}) == 5


def test_a_damaged_middle_line_is_an_error_not_dropped(tmp_path):
    tasks = make_tasks(["goal_seeking"], 3)
    run_benchmark(tasks, tmp_path, progress=False)
    path = tmp_path / rec_io.RECORDS_FILE
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[0] + "{not json\n" + lines[1])
    with pytest.raises(rec_io.RunDirError, match="line 2"):
        run_benchmark(tasks, tmp_path, resume=True, progress=False)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_raising_policy_stops_the_run_naming_the_task_and_keeps_finished_records(tmp_path, workers):
    tasks = make_tasks([RAISING], 4)
    with pytest.raises(EpisodeError) as info:
        run_benchmark(tasks, tmp_path, workers=workers, progress=False)
    message = str(info.value)
    assert f"scenario_index={FAIL_SCENARIO}" in message and "ZeroDivisionError: planner bug" in message
    assert "traceback from the worker" in message
    saved, _, torn = rec_io.load_records(tmp_path / rec_io.RECORDS_FILE)
    assert not torn
    assert {r["scenario_index"] for r in saved} >= ({0, 1} if workers == 1 else set())
    assert FAIL_SCENARIO not in {r["scenario_index"] for r in saved}


def test_ray_backend_gives_the_same_records(tmp_path):
    ray = pytest.importorskip("ray")
    tasks = make_tasks(["goal_seeking"], 3, base_seed=4)
    inline = run_benchmark(tasks, tmp_path / "inline", workers=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_benchmark(tasks, tmp_path / "ray", workers=2, backend="ray", progress=False)
        with pytest.raises(EpisodeError, match=r"episode failed \(policy=.*ZeroDivisionError: planner bug"):
            run_benchmark(make_tasks([RAISING], 4), tmp_path / "ray_fail", backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert _sorted(remote) == _sorted(inline)
    assert len((tmp_path / "ray" / rec_io.RECORDS_FILE).read_text().splitlines()) == 3


def test_bad_arguments_fail_before_any_episode(tmp_path):
    with pytest.raises(ValueError, match="external"):
        make_tasks(["goal_seeking"], 2, env_overrides={"noncoop_behavior": "external"})
    with pytest.raises(ValueError, match="unknown DarrmsConfig parameter"):
        make_tasks(["goal_seeking"], 2, env_overrides={"nope": 1})
    with pytest.raises(ValueError, match="n_scenarios"):
        make_tasks(["goal_seeking"], 0)
    with pytest.raises(ValueError, match="backend"):
        run_benchmark(make_tasks(["goal_seeking"], 1), tmp_path, backend="dask")
    with pytest.raises(ValueError, match="'policy' = 'nope'"):
        make_tasks(["goal_seeking", "nope"], 1)
    with pytest.raises(ValueError, match="twice"):
        make_tasks(["goal_seeking", "goal_seeking"], 1)
    with pytest.raises(ValueError, match="'n_coop' = 0"):
        make_tasks(["goal_seeking"], 1, env_overrides={"n_coop": 0})
    assert not any(tmp_path.iterdir())


def test_the_external_refusal_names_the_scripted_behaviours():
    import darrms_env

    with pytest.raises(ValueError) as info:
        make_tasks(["goal_seeking"], 1, env_overrides={"noncoop_behavior": "external"})
    assert str(list(darrms_env.noncoop_behavior_names(scripted_only=True))) in str(info.value)


def test_policy_overrides_reach_the_policy_and_the_run_identity():
    default = make_tasks(["darrms", "goal_seeking"], 2)
    tuned = make_tasks(["darrms", "goal_seeking"], 2, policy_overrides={"planner": {"kappa": 2.0}, "radius": {}})
    assert tuned[0].policy_overrides == {"planner": {"kappa": 2.0}}  # empty sections dropped
    assert load_policy(tuned[0].policy, tuned[0].policy_overrides).params.planner.kappa == 2.0
    assert load_policy("darrms").params.planner.kappa != 2.0
    # Without policy overrides the hash is the world config's, as it always was.
    assert default[0].config_hash == rec_io.config_hash(DarrmsConfig().to_dict())
    assert tuned[0].config_hash != default[0].config_hash
    assert run_identity(tuned) != run_identity(default)
    assert run_identity(tuned)["configs"][tuned[0].config_hash]["policy_overrides"] == {"planner": {"kappa": 2.0}}
    assert [t.seed for t in tuned] == [t.seed for t in default]


def test_a_policy_default_set_by_hand_is_the_default_run():
    """``--resume --set planner.kappa=1.0`` (the default) was refused as a different run."""
    default = make_tasks(["darrms"], 2)
    for same in ({"planner": {"kappa": 1}}, {"planner": {"kappa": 1.0}, "policy": {"replan_period": 10}}):
        tasks = make_tasks(["darrms"], 2, policy_overrides=same)
        assert tasks[0].policy_overrides == {} and run_identity(tasks) == run_identity(default)
    mixed = make_tasks(["darrms"], 2, policy_overrides={"planner": {"kappa": 1.0, "d_safe_m": 9.0}})
    assert mixed[0].policy_overrides == {"planner": {"d_safe_m": 9.0}}


def test_policy_overrides_change_behaviour_and_resume_refuses_a_mix(tmp_path):
    tasks = make_tasks(["darrms"], 1, base_seed=2)
    tuned = make_tasks(["darrms"], 1, base_seed=2, policy_overrides={"policy": {"replan_period": 3}})
    a, b = run_episode(tasks[0]), run_episode(tuned[0])
    assert a["config_hash"] != b["config_hash"] and a["plan_checks"] != b["plan_checks"]
    run_benchmark(tasks, tmp_path, progress=False)
    with pytest.raises(rec_io.RunDirError, match="different run"):
        run_benchmark(tuned, tmp_path, resume=True, progress=False)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"plannr": {"kappa": 2.0}}, "unknown parameter section"),
        ({"planner": {"kapa": 2.0}}, "unknown PlannerConfig parameter"),
        ({"policy": {"replan_period": 0}}, "replan_period"),
    ],
)
def test_bad_policy_overrides_fail_before_any_episode(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_tasks(["darrms"], 1, policy_overrides=overrides)


# --- issue 11: damaged run directories and infeasible worlds (items 11 and 12) -------------------
DAMAGE = {
    # case: (file, change of the first record or the manifest's bytes, message)
    "record missing a field": ("records", lambda r: {k: v for k, v in r.items() if k != "collisions"}, "lacks"),
    "record missing its key": ("records", lambda r: {k: v for k, v in r.items() if k != "seed"}, "no valid"),
    "fractional scenario_index": ("records", lambda r: {**r, "scenario_index": 0.4}, "scenario_index"),
    "scenario_index as text": ("records", lambda r: {**r, "scenario_index": "0"}, "scenario_index"),
    "policy of the wrong type": ("records", lambda r: {**r, "policy": 5}, "no valid"),
    "run.json is a list": ("manifest", b"[]", "expected a JSON object"),
    "identity is null": ("manifest", b'{"identity": null}', "expected a JSON object"),
    "run.json not UTF-8": ("manifest", b'{"identity": "\xff\xfe"}', "not valid JSON"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_run_directory_is_refused_clearly(tmp_path, case):
    kind, change, message = DAMAGE[case]
    tasks = make_tasks(["goal_seeking"], 2)
    run_benchmark(tasks, tmp_path, progress=False)
    records_path = tmp_path / rec_io.RECORDS_FILE
    if kind == "records":
        first, second = records_path.read_text().splitlines()
        records_path.write_text(json.dumps(change(json.loads(first))) + "\n" + second + "\n")
    else:
        (tmp_path / rec_io.MANIFEST_FILE).write_bytes(change)
    with pytest.raises(rec_io.RunDirError, match=message):
        run_benchmark(tasks, tmp_path, resume=True, progress=False)


def test_non_utf8_bytes_are_damage_in_the_middle_and_a_torn_tail_at_the_end(tmp_path):
    tasks = make_tasks(["goal_seeking"], 3)
    run_benchmark(tasks, tmp_path, progress=False)
    path = tmp_path / rec_io.RECORDS_FILE
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(lines[0] + lines[1] + b'{"policy": "\xff')  # a torn tail, cut inside a bad byte
    assert len(run_benchmark(tasks, tmp_path, resume=True, progress=False)) == 3
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(lines[0] + b"\xff\xfe\n" + lines[2])
    with pytest.raises(rec_io.RunDirError, match="line 2 is not a JSON record"):
        run_benchmark(tasks, tmp_path, resume=True, progress=False)


@pytest.mark.parametrize("name", [rec_io.RECORDS_FILE, rec_io.MANIFEST_FILE])
def test_a_directory_where_a_run_file_should_be_is_refused(tmp_path, name):
    tasks = make_tasks(["goal_seeking"], 1)
    run_benchmark(tasks, tmp_path, progress=False)
    (tmp_path / name).unlink()
    (tmp_path / name).mkdir()
    (tmp_path / name / "x").write_text("x")
    with pytest.raises(rec_io.RunDirError, match=name):
        run_benchmark(tasks, tmp_path, resume=True, progress=False)


@pytest.mark.parametrize(
    "overrides, fragment",
    [
        ({"scenario_radius": 1}, "'scenario_radius' = 1.0"),
        ({"scenario": "random", "arena_half_size": 1}, "enlarge the arena"),
        ({"scenario": "symmetric", "scenario_radius": 1}, "'symmetric' polygon"),
    ],
)
def test_an_infeasible_world_fails_in_make_tasks_not_in_the_first_episode(overrides, fragment):
    with pytest.raises(ValueError, match=fragment):
        make_tasks(["goal_seeking"], 2, env_overrides=overrides)


def test_a_default_section_that_replaces_the_policy_sections_object_is_kept():
    """Dropped as all-default, a planner section let the policy section's planner object win instead."""
    from policies.planning import PlannerConfig

    sections = {"policy": {"planner": PlannerConfig(kappa=2.0)}, "planner": {"kappa": 1.0}}
    tasks = make_tasks(["darrms"], 1, policy_overrides=sections)
    assert load_policy("darrms", tasks[0].policy_overrides).params.planner.kappa == 1.0
