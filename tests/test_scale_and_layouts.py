"""Teams that grow (density rule), the pursuit driver, user layouts (--layouts), attribution and `scale`."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

import darrms_env
from benchmarks import cli
from benchmarks.episode import run_episode
from benchmarks.layouts import layouts_sha256, load_layouts
from benchmarks.metrics import TIMING_FIELDS
from benchmarks.scale import ScalePoint, scale_points
from benchmarks.tasks import make_tasks
from darrms_env import DarrmsConfig, make_config
from darrms_env.control import goal_seeking_controls
from darrms_env.dynamics import ControlBounds
from darrms_env.noncoop import get_noncoop_behavior
from darrms_env.scenarios import get_scenario
from darrms_env.scenarios.base import min_pairwise
from policies.baselines import GoalSeekingPolicy

FAMILIES = ("circle_crossing", "random", "symmetric")


class WideGoalSeeking(GoalSeekingPolicy):
    """Goal-seeking at the largest radius: a cheap second policy for CLI runs."""

    name = "wide"

    def act(self, observations, infos):
        actions = super().act(observations, infos)
        return {a: np.array([u[0], u[1], 1.0], dtype=np.float32) for a, u in actions.items()}


WIDE = f"{__name__}:WideGoalSeeking"


# --- the density rule ------------------------------------------------------------------------------
@pytest.mark.parametrize(("n_coop", "n_noncoop"), [(3, 1), (2, 1), (1, 0)])
def test_teams_up_to_the_reference_keep_the_given_sizes(n_coop, n_noncoop):
    cfg = DarrmsConfig(n_coop=n_coop, n_noncoop=n_noncoop)
    assert cfg.layout_scale == 1.0
    assert cfg.scaled_scenario_radius == cfg.scenario_radius and cfg.scaled_arena_half_size == cfg.arena_half_size
    fixed = cfg.replace(density_reference_agents=None)
    for family in FAMILIES:
        a = get_scenario(family).layout(cfg.replace(scenario=family), np.random.default_rng(5))
        b = get_scenario(family).layout(fixed.replace(scenario=family), np.random.default_rng(5))
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # bit for bit


def test_layouts_grow_as_sqrt_n_so_the_area_density_of_starts_stays():
    base = DarrmsConfig()
    density = base.n_agents / (math.pi * base.scenario_radius**2)
    for n_coop, n_noncoop in [(8, 2), (16, 2), (32, 4)]:
        cfg = DarrmsConfig(n_coop=n_coop, n_noncoop=n_noncoop)
        assert cfg.layout_scale == pytest.approx(math.sqrt(cfg.n_agents / 4))
        assert cfg.n_agents / (math.pi * cfg.scaled_scenario_radius**2) == pytest.approx(density)
        assert cfg.scaled_arena_half_size == pytest.approx(cfg.arena_half_size * cfg.layout_scale)
        starts, _ = get_scenario("circle_crossing").layout(cfg, np.random.default_rng(0))
        np.testing.assert_allclose(np.linalg.norm(starts[:, :2], axis=1), cfg.scaled_scenario_radius)
        assert get_scenario("random").view_extent(cfg.replace(scenario="random")) == cfg.scaled_arena_half_size
    assert DarrmsConfig(n_coop=32, n_noncoop=4, density_reference_agents=8).layout_scale == pytest.approx(
        math.sqrt(4.5)
    )
    with pytest.raises(ValueError, match="'density_reference_agents' = 0"):
        DarrmsConfig(density_reference_agents=0)


def test_a_grown_layout_gets_a_grown_episode_unless_max_steps_is_given():
    """The benchmark's horizon grows with the layout, so the paper's time per metre holds at every N."""
    paper = make_tasks(["fixed"], 1, 0)[0].config
    assert paper.max_steps == DarrmsConfig().max_steps  # 3 + 1: the paper's run is unchanged
    for family in FAMILIES:
        big = make_tasks(["fixed"], 1, 0, {"n_coop": 32, "n_noncoop": 4, "scenario": family})[0].config
        assert big.max_steps == math.ceil(paper.max_steps * big.layout_scale)
        starts, goals = get_scenario(family).layout(big, np.random.default_rng(0))
        farthest_s = np.linalg.norm(starts[:, :2] - goals, axis=1).max() / big.v_max
        assert farthest_s < 0.8 * big.max_steps * big.dt  # a straight flight leaves room for detours
    given = make_tasks(["fixed"], 1, 0, {"n_coop": 32, "n_noncoop": 4, "max_steps": 500})[0].config
    assert given.max_steps == 500


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize(("n_coop", "n_noncoop"), [(8, 2), (32, 4)])
def test_every_family_runs_32_plus_4_and_never_starts_overlapped(family, n_coop, n_noncoop):
    cfg = DarrmsConfig(scenario=family, n_coop=n_coop, n_noncoop=n_noncoop)
    spacing = max(cfg.min_start_separation, cfg.collision_distance)
    for seed in range(3):
        starts, goals = get_scenario(family).layout(cfg, np.random.default_rng(seed))
        assert starts.shape == (cfg.n_agents, 4) and goals.shape == (cfg.n_agents, 2)
        assert min_pairwise(starts[:, :2]) >= spacing - 1e-9
    env = darrms_env.parallel_env(scenario=family, n_coop=n_coop, n_noncoop=n_noncoop, noncoop_behavior="pursuit")
    obs, infos = env.reset(seed=1)
    assert len(env.agents) == n_coop
    for _ in range(3):
        obs, *_, infos = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    assert env.collisions == 0


def test_symmetric_generalises_on_the_squares_circle_all_meeting_at_the_centre():
    cfg = DarrmsConfig(scenario="symmetric", n_coop=16, n_noncoop=2)
    starts, goals = get_scenario("symmetric").layout(cfg, np.random.default_rng(0))
    r = np.linalg.norm(starts[:, :2], axis=1)
    np.testing.assert_allclose(r, cfg.scaled_scenario_radius * math.sqrt(2))  # equidistant from the centre
    np.testing.assert_allclose(goals, -starts[:, :2], atol=1e-9)
    first_noncoop = starts[cfg.n_coop, :2]
    assert first_noncoop[0] < 0 < first_noncoop[1]  # top-left, as in the paper


def test_a_crowded_generated_layout_fails_naming_the_size_to_change():
    env = darrms_env.parallel_env(
        scenario="circle_crossing",
        n_coop=40,
        scenario_radius=20.0,
        min_start_separation=0,
        density_reference_agents=None,
    )
    with pytest.raises(ValueError, match="'scenario_radius' = 20.0 .*collision distance"):
        env.reset(seed=0)


# --- pursuit ---------------------------------------------------------------------------------------
def test_pursuit_aims_the_goal_seeking_law_at_the_nearest_living_cooperative_agent():
    cfg = DarrmsConfig(n_coop=2, n_noncoop=2, noncoop_behavior="pursuit")
    pursuit = get_noncoop_behavior("pursuit")(cfg, np.random.default_rng(0))
    states = np.array([[0.0, 0.0, 5.0, 0.0], [100.0, 100.0, 5.0, 1.0]])
    goals = np.array([[-50.0, 0.0], [0.0, 300.0]])
    coop = np.array([[10.0, 40.0, 3.0, 0.0], [90.0, 60.0, 3.0, 0.0]])
    bounds = ControlBounds.from_config(cfg)
    got = pursuit.controls(np.arange(2), states, goals, 0, coop)
    want = goal_seeking_controls(states, coop[[0, 1], :2], np.full(2, cfg.noncoop_speed), bounds)
    np.testing.assert_allclose(got, want)
    alone = pursuit.controls(np.arange(2), states, goals, 0, np.empty((0, 4)))
    np.testing.assert_allclose(alone, goal_seeking_controls(states, goals, np.full(2, cfg.noncoop_speed), bounds))


def test_pursuit_catches_a_team_that_stands_still():
    env = darrms_env.parallel_env(n_coop=3, n_noncoop=1, noncoop_behavior="pursuit", collision_mode="count")
    env.reset(seed=2)
    for _ in range(400):
        env.step({a: np.array([-1.0, 0.0, 0.0], dtype=np.float32) for a in env.agents})
    assert env.collisions >= 1 and env.noncoop_collisions == 0


def test_pursuit_is_a_cli_choice():
    args = cli.build_parser().parse_args(["run", "--noncoop-behavior", "pursuit"])
    assert args.noncoop_behavior == "pursuit"


# --- attribution and success (DESIGN §6) -------------------------------------------------------------
NONCOOP_CRASH = {
    # Two cooperative agents with a free trip that outlasts the crash; two non-cooperative ones head-on far away.
    "starts": [[0.0, 0.0], [0.0, -60.0], [-60.0, 400.0], [60.0, 400.0]],
    "goals": [[150.0, 0.0], [150.0, -60.0], [200.0, 400.0], [-200.0, 400.0]],
}


def test_a_noncoop_pair_collision_is_reported_apart_and_never_lowers_success():
    tasks = make_tasks(["goal_seeking"], 1, 0, {"n_coop": 2, "n_noncoop": 2}, layouts=[NONCOOP_CRASH])
    rec = run_episode(tasks[0])
    assert rec["noncoop_collisions"] == 1 and rec["collisions"] == 0
    assert rec["arrived"] == 2 and rec["success"] is True
    assert rec["scenario"] == "layouts"


def test_team_decision_cpu_is_recorded_per_episode_as_timing():
    rec = run_episode(make_tasks(["goal_seeking"], 1)[0])
    assert {"decision_cpu_p99_ms", "decision_cpu_max_ms"} <= set(TIMING_FIELDS)
    assert 0.0 <= rec["decision_cpu_p99_ms"] <= rec["decision_cpu_max_ms"]


# --- --layouts ---------------------------------------------------------------------------------------
ENCOUNTERS = [
    {"starts": [[-60, 0], [60, 0], [0, -60], [0, 60]], "goals": [[60, 0], [-60, 0], [0, 60], [0, -60]]},
    {"starts": [[-60, 5, 8, 0], [60, -5, 8, 3.1], [-40, -40, 0, 0.8], [80, 80, 10, -2.4]],
     "goals": [[60, 5], [-60, -5], [40, 40], [-80, -80]]},
]  # fmt: skip


def _write(tmp_path, entries, name="layouts.json"):
    path = tmp_path / name
    path.write_text(json.dumps(entries))
    return path


def test_json_and_npz_layouts_load_alike_and_reach_the_episode(tmp_path):
    cfg = make_config()
    entries = [ENCOUNTERS[0], ENCOUNTERS[0]]
    from_json = load_layouts(_write(tmp_path, entries), cfg)
    npz = tmp_path / "layouts.npz"
    np.savez(npz, starts=np.array([e["starts"] for e in entries]), goals=np.array([e["goals"] for e in entries]))
    assert layouts_sha256(load_layouts(npz, cfg)) == layouts_sha256(from_json)
    tasks = make_tasks(["goal_seeking", "fixed"], 2, 0, layouts=from_json, record_trace=True)
    assert [t.scenario_index for t in tasks] == [0, 0, 1, 1]  # paired: every policy plays every entry
    trace = run_episode(tasks[0])["trace"]
    np.testing.assert_allclose(trace["positions"][0], ENCOUNTERS[0]["starts"])
    np.testing.assert_allclose(trace["goals"], ENCOUNTERS[0]["goals"])


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda e: e[1].update(starts=[[0, 0, 1]] * 4), r"entry 1 'starts' shape"),
        (lambda e: e[0].update(goals=[[0, 0]] * 3), r"entry 0 agents.*n_coop \+ n_noncoop = 3 \+ 1 = 4"),
        (lambda e: e[0]["starts"].__setitem__(2, [float("nan"), 0]), r"entry 0 'starts'.*first is at index \(2, 0\)"),
        (lambda e: e[1]["starts"].__setitem__(1, [-59, 5, 8, 0]), r"entry 1 'starts'.*collide"),
        (lambda e: e[0].update(speed=3), r"entry 0 keys"),
        (lambda e: e.clear(), r"non-empty list"),
        (lambda e: e[1]["goals"].__setitem__(3, [True, 5]), r"entry 1 'goals'.*numbers, not true or false"),
    ],
)
def test_bad_layouts_name_the_entry_and_the_field(tmp_path, mutate, fragment):
    entries = json.loads(json.dumps(ENCOUNTERS))
    mutate(entries)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(entries))  # NaN is written as JSON's NaN, which json reads back
    with pytest.raises(ValueError, match=fragment):
        load_layouts(path, make_config())


def test_unreadable_layouts_exit_2_naming_the_file(tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text("[{")
    npz = tmp_path / "missing.npz"
    np.savez(npz, starts=np.zeros((1, 4, 2)))
    empty, objects = tmp_path / "empty.npz", tmp_path / "objects.npz"
    np.savez(empty, starts=np.zeros((0, 4, 2)), goals=np.zeros((0, 4, 2)))
    np.savez(objects, starts=np.array([None, 1], dtype=object), goals=np.zeros((1, 4, 2)))
    text = tmp_path / "text.npz"
    text.write_text("starts, goals\n")
    for path, fragment in [
        (text, "an .npz file .*this one is not a zip"),  # numpy's message spoke of pickles to trust
        (tmp_path / "absent.json", "readable"),
        (broken, "valid JSON"),
        (npz, "^(?!.*'--layouts').*missing\\.npz arrays' = \\['starts'\\] .*missing \\['goals'\\]"),  # not nested
        (empty, "S >= 1"),  # it used to say "'empty.npz' = 'list'"
        (objects, "'--layouts' = .*numeric arrays"),  # it used to be numpy's message alone
    ]:
        code = cli.main(["run", "--layouts", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
        assert code == 2
        err = capsys.readouterr().err
        assert path.name in err and re.search(fragment, err)
    code = cli.main(["run", "--layouts", str(_write(tmp_path, ENCOUNTERS)), "--scenarios", "3", "--out", "x"])
    assert code == 2 and "drop --scenarios" in capsys.readouterr().err
    code = cli.main(["run", "--layouts", str(_write(tmp_path, ENCOUNTERS)), "--scenario-family", "random"])
    assert code == 2 and "--scenario-family would be ignored" in capsys.readouterr().err


def test_the_layouts_are_part_of_the_run_identity(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--policies", f"goal_seeking,{WIDE}", "--workers", "1", "--no-progress", "--no-plots"]
    path = _write(tmp_path, ENCOUNTERS[:1])
    assert cli.main([*args, "--layouts", str(path), "--out", str(out)]) == 0
    final = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert final["n_scenarios"] == 1 and final["episodes"] == 2
    assert cli.main([*args, "--layouts", str(path), "--out", str(out), "--resume"]) == 0
    capsys.readouterr()
    moved = json.loads(json.dumps(ENCOUNTERS[:1]))
    moved[0]["goals"][0] = [61, 0]
    assert cli.main([*args, "--layouts", str(_write(tmp_path, moved, "b.json")), "--out", str(out), "--resume"]) == 2
    assert "different run" in capsys.readouterr().err


# --- scale ---------------------------------------------------------------------------------------------
def test_scale_points_take_one_value_or_one_per_n():
    assert scale_points([4, 8, 16], None, [50, 50, 20]) == [
        ScalePoint(4, 1, 50),
        ScalePoint(8, 2, 50),
        ScalePoint(16, 2, 20),
    ]
    assert [p.n_noncoop for p in scale_points([4, 8], [3], [5])] == [3, 3]
    with pytest.raises(ValueError, match="'--noncoop' = \\[1, 2\\] .*one per --agents count \\(3"):
        scale_points([4, 8, 16], [1, 2], [5])
    with pytest.raises(ValueError, match="none twice"):
        scale_points([4, 4], None, [5])


def test_scale_writes_one_table_and_one_plot_and_resumes(tmp_path, capsys):
    out = tmp_path / "scale"
    args = ["scale", "--agents", "1,2", "--noncoop", "0,1", "--scenarios", "2,1", "--policies", f"goal_seeking,{WIDE}"]
    args += ["--workers", "1", "--no-progress", "--out", str(out), "--set", "max_steps=300"]
    assert cli.main(args) == 0
    capsys.readouterr()
    result = json.loads((out / "scale.json").read_text())
    assert [(r["n_coop"], r["n_noncoop"], r["scenarios"], r["policy"]) for r in result["rows"]] == [
        (1, 0, 2, "goal_seeking"),
        (1, 0, 2, WIDE),
        (2, 1, 1, "goal_seeking"),
        (2, 1, 1, WIDE),
    ]
    wide = result["rows"][3]
    assert wide["data_ratio"] > 1.0 and result["rows"][2]["data_ratio"] is None  # wide perceives more
    for key in ("collisions", "noncoop_collisions", "success_rate", "decision_cpu_p99_ms", "time_ratio"):
        assert key in wide
    for name in ("scale.md", "scale.csv", "scale.png", "n1/records.jsonl", "n2/summary.json"):
        assert (out / name).exists()
    assert "| 2 | 1 | 1 | `goal_seeking` |" in (out / "scale.md").read_text()
    before = (out / "n2" / "records.jsonl").read_text()
    assert cli.main([*args, "--resume"]) == 0  # nothing left to run: the same records
    assert (out / "n2" / "records.jsonl").read_text() == before
    assert cli.main(args) == 2  # without --resume the records are refused
    assert "--resume" in capsys.readouterr().err
    assert cli.main([*args, "--resume", "--seed", "8"]) == 2  # it used to name only tasks_sha256
    assert "option seed: stored 0, now 8" in capsys.readouterr().err


def test_scale_refuses_team_sizes_in_set(tmp_path, capsys):
    assert cli.main(["scale", "--agents", "2", "--set", "n_coop=3", "--out", str(tmp_path)]) == 2
    assert "the sweep sets n_coop" in capsys.readouterr().err


def test_interleave_takes_the_groups_in_turn():
    from benchmarks.executors import interleave

    assert interleave([[1, 2], ["a", "b"]]) == [1, "a", 2, "b"]  # equal groups: round robin
    assert interleave([[1, 2, 3, 4], ["a"]]) == [1, 2, "a", 3, 4]  # a short group spread over the whole
    assert interleave([]) == [] and interleave([[], [1]]) == [1]
