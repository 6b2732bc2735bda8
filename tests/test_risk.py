"""Encounter risk from the true state, and the reward terms built on it."""

import numpy as np
import pytest

import darrms_env
from darrms_env import encounter_flags, near_miss_depth, unattended_threats


def _states(*rows):
    return np.array(rows, dtype=float)


def test_encounter_flags_tell_closing_neighbours_from_being_alone():
    # 0 and 1 head at each other 40 m apart; 2 is 35 m from 1 and moves away from everyone; 3 is far off.
    s = _states([0, 0, 5, 0], [40, 0, 5, np.pi], [40, 35, 5, np.pi / 2], [500, 500, 0, 0])
    near, alone = encounter_flags(s)
    assert near.tolist() == [True, True, False, False]
    assert alone.tolist() == [False, False, False, True]
    near, alone = encounter_flags(s[None], near_m=30.0, far_m=35.0)  # leading world axis
    assert near.shape == (1, 4) and near[0].tolist() == [False, False, False, False]
    assert alone[0].tolist() == [True, False, False, True]  # 0 has no one within 35 m


def test_a_conflict_counts_only_while_sensed_but_outside_the_radius():
    head_on = _states([0, 0, 5, 0], [60, 0, 5, np.pi])  # closest approach 0 m in 6 s
    args = {"r_obs": 150.0, "horizon_s": 8.0, "distance_m": 10.0}
    assert unattended_threats(head_on, np.array([30.0, 30.0]), **args).tolist() == [1, 1]
    assert unattended_threats(head_on, np.array([70.0, 30.0]), **args).tolist() == [0, 1]
    assert unattended_threats(head_on, np.array([30.0, 30.0]), **{**args, "horizon_s": 4.0}).tolist() == [0, 0]
    assert unattended_threats(head_on, np.array([30.0, 30.0]), **{**args, "r_obs": 50.0}).tolist() == [0, 0]
    parallel = _states([0, 0, 5, 0], [60, 30, 5, 0])  # same velocity: never closer than now
    assert unattended_threats(parallel, np.array([10.0, 10.0]), **args).tolist() == [0, 0]


def test_near_miss_depth_is_zero_outside_and_one_at_contact():
    np.testing.assert_allclose(near_miss_depth(np.array([np.inf, 20.0, 5.0, 0.0]), 10.0), [0, 0, 0.5, 1])


@pytest.mark.parametrize("term", ["threat_penalty", "near_miss_penalty", "attended_cost"])
def test_each_reward_option_only_ever_lowers_the_reward_and_defaults_are_off(term):
    starts = [[0, 0, 5, 0], [8, 0, 5, np.pi]]  # head-on, 8 m apart: near miss, attended at any radius
    goals = [[300, 0], [-300, 0]]
    got = {}
    for weight in (0.0, 1.0):
        env = darrms_env.parallel_env(n_coop=2, n_noncoop=0, collision_mode="count", **{term: weight})
        env.reset(seed=0, options={"starts": starts, "goals": goals})
        _, rew, _, _, _ = env.step({a: np.array([0.0, 0.0, -1.0], np.float32) for a in env.agents})
        got[weight] = rew["coop_0"]
    if term == "threat_penalty":  # attended at 10 m (8 m apart): no unattended threat
        assert got[1.0] == got[0.0]
    else:
        assert got[1.0] < got[0.0]
    assert getattr(darrms_env.DarrmsConfig(), term) == 0.0


def test_threat_penalty_charges_a_conflict_left_outside_the_radius():
    starts = [[0, 0, 10, 0], [60, 0, 10, np.pi]]
    goals = [[300, 0], [-300, 0]]
    rew = {}
    for radius_action in (-1.0, 1.0):  # R_min (not seeing the other at 60 m) or R_max
        env = darrms_env.parallel_env(n_coop=2, n_noncoop=0, threat_penalty=1.0)
        env.reset(seed=0, options={"starts": starts, "goals": goals})
        _, r, _, _, _ = env.step({a: np.array([0.0, 0.0, radius_action], np.float32) for a in env.agents})
        rew[radius_action] = r["coop_0"]
    cost_gap = darrms_env.DarrmsConfig().attention_cost * (1 - (10 / 150) ** 2)
    np.testing.assert_allclose(rew[1.0] - rew[-1.0], 1.0 - cost_gap, rtol=1e-9)
