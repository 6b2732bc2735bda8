"""Bad input at the Python APIs next to the env (policies, ``decode``, ``BatchedCore``) names itself.

Each case reached users as a bare ``KeyError``, ``AttributeError`` or
``IndexError`` from deep inside, or corrupted a world silently.
"""

from __future__ import annotations

import numpy as np
import pytest

import darrms_env
from darrms_env.core import BatchedCore
from policies.registry import make_policy

SCRIPTED = ["darrms", "fixed", "full_attention", "goal_seeking"]


@pytest.fixture(scope="module")
def world():
    env = darrms_env.parallel_env()
    obs, infos = env.reset(seed=0)
    return env, obs, infos


@pytest.mark.parametrize("name", SCRIPTED)
def test_policy_reset_refuses_the_env_and_bad_seeds(world, name):
    env, _, _ = world
    policy = make_policy(name)
    with pytest.raises(TypeError, match="'env_config' = .*DarrmsParallelEnv.*the env's .config, not the env"):
        policy.reset(env)
    for seed in (-1, "a", 1.5):
        with pytest.raises(ValueError, match=r"'seed' = .* an integer >= 0"):
            policy.reset(env.config, seed)


@pytest.mark.parametrize("name", SCRIPTED)
def test_policy_act_refuses_what_is_not_this_worlds_observations_and_infos(world, name):
    env, obs, infos = world
    policy = make_policy(name)
    policy.reset(env.config, 0)
    with pytest.raises(ValueError, match=r"'infos' = \[\] .*an info dict for every agent.*'coop_0' has none"):
        policy.act(obs, {})
    with pytest.raises(TypeError, match="(?s)'observations' = .*a dict keyed by agent"):
        policy.act(list(obs.values()), list(infos.values()))
    stripped = {a: {k: v for k, v in i.items() if k != "goal_x"} for a, i in infos.items()}
    with pytest.raises(ValueError, match=r"\"infos\['coop_0'\]\" = .*missing \['goal_x'\]"):
        policy.act(obs, stripped)
    obs5, infos5 = darrms_env.parallel_env(n_coop=5).reset(seed=0)
    with pytest.raises(ValueError, match=r"'observations' = .*the world reset\(\) was given \(n_coop = 3\)"):
        policy.act(obs5, infos5)
    assert sorted(policy.act(obs, infos)) == ["coop_0", "coop_1", "coop_2"]  # and it still plays


@pytest.mark.parametrize("key", ["perception_bytes", "neighbor_pos", "neighbor_ids", "attention_radius"])
@pytest.mark.parametrize("name", ["darrms", "fixed"])
def test_darrms_names_a_perception_key_missing_from_a_hand_made_info(name, key):
    # 40 m apart, each perceives the others; one slot for two others, so the env's radius is read too
    env = darrms_env.parallel_env(n_coop=3, n_noncoop=0, scenario="symmetric", scenario_radius=20.0, k_neighbors=1)
    obs, infos = env.reset(seed=0)
    policy = make_policy(name)
    policy.reset(env.config, 0)
    infos = {a: {k: v for k, v in i.items() if not (a == "coop_1" and k == key)} for a, i in infos.items()}
    with pytest.raises(ValueError, match=rf"\"infos\['coop_1'\]\" = .*missing \['{key}'\]"):
        policy.act(obs, infos)


def test_make_policy_refuses_a_name_that_is_not_text():
    with pytest.raises(TypeError, match="'policy' = None .*a policy name"):
        make_policy(None)


def test_decode_names_the_whole_dict_and_non_arrays_and_takes_an_empty_batch(world):
    _, obs, _ = world
    with pytest.raises(TypeError, match=r"(?s)'obs' = \{'coop_0'.*decode\(observations\['coop_0'\]\)"):
        darrms_env.decode(obs)
    for bad in (None, "x", np.zeros(29, complex)):
        with pytest.raises(TypeError, match="(?s)'obs' = .*a real array"):
            darrms_env.decode(bad)
    width = obs["coop_0"].shape[-1]
    empty = darrms_env.decode(np.zeros((0, width)))
    assert empty.rel_pos.shape[0] == 0 and empty.speed.shape == (0,)


def test_batched_core_refuses_nan_actions_before_they_spread():
    core = BatchedCore(darrms_env.make_config(), batch_size=1)
    core.reset([0], [0])
    before = core.states.copy()
    with pytest.raises(ValueError, match="'actions' = 'non-finite"):
        core.step(np.full((1, core.n_acting, 3), np.nan))
    assert np.array_equal(core.states, before)
    core.step([[[0.0, 0.0, 0.0]] * core.n_acting])  # a nested list of the right shape is fine


def test_batched_core_names_bad_worlds_and_configs():
    core = BatchedCore(darrms_env.make_config(), batch_size=2)
    for worlds in ([2], [-1], [[0]]):
        with pytest.raises(ValueError, match=r"'worlds' = .*world indices in \[0, 1\]"):
            core.reset(worlds, [0])
    with pytest.raises(TypeError, match="'config' = None .*a DarrmsConfig"):
        BatchedCore(None, batch_size=2)


def test_a_real_parameter_declared_without_a_bound_is_still_bounded():
    """``planner.d_safe_m = 1e300`` passed the checks and crashed an episode with an OverflowError, and a
    ``safety_horizon_s`` of 1e9 s asked for 75 GiB: both are refused before any episode."""
    with pytest.raises(ValueError, match=r"'d_safe_m' = 1e\+300 .*in \[0.0, 1e\+09\] m"):
        make_policy("darrms", {"planner": {"d_safe_m": 1e300}})
    with pytest.raises(ValueError, match=r"'safety_horizon_s' = .*in \[0.0, 60.0\] s"):
        make_policy("darrms", {"policy": {"safety_horizon_s": 1e9}})
    make_policy("darrms", {"planner": {"d_safe_m": 1e9}})  # the bound itself is allowed


@pytest.mark.parametrize("name", SCRIPTED)
def test_an_agent_with_an_empty_info_is_not_acted_for(world, name):
    """SuperSuit's black_death gives a departed agent an empty info (and a zero observation)."""
    env, obs, infos = world
    policy = make_policy(name)
    policy.reset(env.config, 0)
    assert sorted(policy.act(obs, {**infos, "coop_1": {}})) == ["coop_0", "coop_2"]


def test_a_refused_value_is_shown_on_one_line_and_as_it_is():
    from darrms_env.checks import finite_array, short

    assert "\n" not in short(np.arange(40.0)) and short("coop  0") == "'coop  0'"
    with pytest.raises(ValueError, match=r"no NaN or inf\)$"):  # a 0-d array has no index to give
        finite_array("x", np.float64("nan"))
