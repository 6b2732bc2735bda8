"""Records split the radius by encounter (true states) and carry the team's return; old runs are not resumed."""

from __future__ import annotations

import json

import numpy as np

import darrms_env
from benchmarks import cli
from benchmarks.episode import run_episode
from benchmarks.metrics import FAR_M, NEAR_M
from benchmarks.summary import summarize
from benchmarks.tasks import SCHEMA_VERSION, EpisodeTask, derive_seed
from policies.registry import make_policy

RISK_FIELDS = ("radius_near_closing_m", "near_closing_steps", "radius_alone_m", "alone_steps")


def _replay(policy_name, overrides, seed):
    """The episode replayed by hand: each cooperative radius filed by the encounter it was chosen in."""
    env = darrms_env.parallel_env(**overrides)
    policy = make_policy(policy_name)
    policy.reset(env.config, seed)
    obs, infos = env.reset(seed=seed)
    near, alone, returns = [], [], dict.fromkeys(env.coop_agents, 0.0)
    while env.agents:
        living = list(env.agents)
        ws = env.world_state
        idx = np.flatnonzero(ws["alive"])
        near_now, alone_now = darrms_env.encounter_flags(ws["states"][idx])
        flags = {env.world_agents[i]: (n, al) for i, n, al in zip(idx, near_now, alone_now, strict=True)}
        obs, rewards, _, _, infos = env.step(policy.act({a: obs[a] for a in living}, {a: infos[a] for a in living}))
        for a in env.coop_agents:
            if a in infos:
                r = infos[a]["attention_radius"]
                near += [r] if flags[a][0] else []
                alone += [r] if flags[a][1] else []
            returns[a] += rewards.get(a, 0.0)
    return near, alone, float(np.mean(list(returns.values())))


def test_the_radius_split_and_the_return_match_a_replay_from_the_true_state():
    overrides = {"scenario": "symmetric", "max_steps": 400}
    record = run_episode(EpisodeTask(0, 5, "darrms", overrides))
    near, alone, mean_return = _replay("darrms", overrides, 5)
    assert record["near_closing_steps"] == len(near) > 0 and record["alone_steps"] == len(alone) > 0
    assert np.isclose(record["radius_near_closing_m"], np.mean(near))
    assert np.isclose(record["radius_alone_m"], np.mean(alone))
    assert np.isclose(record["mean_return"], mean_return)
    assert record["schema_version"] == SCHEMA_VERSION == 3


def test_an_encounter_that_never_happens_is_null_not_zero():
    # One agent alone in the world: never near anyone, always alone.
    record = run_episode(EpisodeTask(0, 1, "fixed", {"n_coop": 1, "n_noncoop": 0, "max_steps": 50}))
    assert record["near_closing_steps"] == 0 and record["radius_near_closing_m"] is None
    assert record["alone_steps"] == 50 and abs(record["radius_alone_m"] - 100.0) < 1e-5
    s = summarize([record])["policies"]["fixed"]
    assert s["radius_near_closing_m"] is None and s["near_closing_steps"] == 0 and s["alone_steps"] == 50


def test_encounter_flags_threshold_and_closing():
    # Agent 0 at the origin heading +x at 5 m/s; agent 1 ahead at 40 m, parked (closing); agent 2 far away.
    states = np.array([[0.0, 0.0, 5.0, 0.0], [40.0, 0.0, 0.0, 0.0], [500.0, 0.0, 0.0, 0.0]])
    near, alone = darrms_env.encounter_flags(states, NEAR_M, FAR_M)
    assert near.tolist() == [True, True, False] and alone.tolist() == [False, False, True]
    states[0, 3] = np.pi  # heading away: the range opens
    assert darrms_env.encounter_flags(states, NEAR_M, FAR_M)[0].tolist() == [False, False, False]


def test_resuming_a_schema_2_run_is_refused(tmp_path, capsys):
    out = tmp_path / "old"
    argv = ["run", "--scenarios", "1", "--policies", "goal_seeking", "--out", str(out), "--no-plots"]
    argv += ["--no-progress", "--workers", "1", "--set", "max_steps=20"]
    assert cli.main(argv) == 0
    manifest = json.loads((out / "run.json").read_text())
    manifest["identity"]["schema_version"] = 2  # a run made before these fields existed
    (out / "run.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert cli.main([*argv, "--resume"]) == 2
    assert "schema_version: stored 2, now 3" in capsys.readouterr().err
    assert derive_seed(0, 0) == json.loads((out / "records.jsonl").read_text().splitlines()[0])["seed"]
