"""RLlib (``pip install 'darrms-env[rllib]'``): its PettingZoo wrappers and PPO, past departures to whole episodes."""

from __future__ import annotations

import numpy as np
import pytest
from arrivals import ARRIVALS

import darrms_env

pytest.importorskip("ray.rllib")
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv, PettingZooEnv  # noqa: E402


def test_parallel_wrapper_whole_episodes_with_actions_for_every_agent():
    """A loop that samples an action for every possible agent each step, as a naive user writes it."""
    env = ParallelPettingZooEnv(darrms_env.parallel_env(**ARRIVALS))
    rng = np.random.default_rng(0)
    departures_before_end = 0
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        assert set(obs) == set(env.possible_agents)
        gone: set[str] = set()
        while True:
            actions = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.possible_agents}
            obs, rew, term, trunc, infos = env.step(actions)
            assert set(obs) == set(env.possible_agents) - gone  # the agents that leave now get a last observation
            assert {i["ignored_actions"] for i in infos.values()} == {len(gone)}
            if term["__all__"] or trunc["__all__"]:
                break
            left = {a for a in obs if term[a] or trunc[a]}
            departures_before_end += len(left)
            gone |= left
        assert not env.par_env.agents
    assert departures_before_end >= 3


def test_aec_wrapper_whole_episodes():
    env = PettingZooEnv(darrms_env.env(**ARRIVALS))
    rng = np.random.default_rng(0)
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        stepped = dict.fromkeys(env.possible_agents, 0)
        while True:
            agent = env.env.agent_selection  # obs also holds the last observations of agents that just left
            assert agent in obs
            stepped[agent] += 1
            obs, _, term, trunc, _ = env.step({agent: rng.uniform(-1, 1, 3).astype(np.float32)})
            if term["__all__"] or trunc["__all__"]:
                break
        assert len(set(stepped.values())) > 1  # agents left at different steps


def test_ppo_trains_past_departures():
    """One PPO iteration on RLlib's new API stack, one policy shared by the team."""
    ray = pytest.importorskip("ray")
    torch = pytest.importorskip("torch")
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    torch.set_num_threads(1)
    register_env("darrms_arrivals", lambda _: ParallelPettingZooEnv(darrms_env.parallel_env(**ARRIVALS)))
    config = (
        PPOConfig()
        .environment("darrms_arrivals")
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *args, **kwargs: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec()}))
        .env_runners(num_env_runners=0, rollout_fragment_length=64)
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1)
        .debugging(seed=0)
    )
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        algo = config.build_algo()
        result = algo.train()
        algo.stop()
    finally:
        ray.shutdown()
    runs = result["env_runners"]
    assert runs["num_episodes"] >= 2 and runs["episode_len_max"] <= ARRIVALS["max_steps"]
    steps = runs["num_agent_steps_sampled"]
    assert len(set(steps.values())) > 1  # agents left at different steps
