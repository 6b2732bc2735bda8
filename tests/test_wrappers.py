"""The env inside the MARL stacks users plug it into."""

from __future__ import annotations

import numpy as np
import pytest
from arrivals import ARRIVALS

import darrms_env


def test_supersuit_vector_stack_steps():
    ss = pytest.importorskip("supersuit")
    env = darrms_env.parallel_env(max_steps=60)
    env = ss.black_death_v3(env)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="gymnasium")
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2 * 3, darrms_env.parallel_env().observation_space("coop_0").shape[0])
    rng = np.random.default_rng(0)
    for _ in range(150):  # past max_steps: auto-reset must work too
        obs, rew, term, trunc, infos = venv.step(rng.uniform(-1, 1, (6, 3)).astype(np.float32))
        assert obs.shape[0] == 6 and np.isfinite(obs).all() and rew.shape == (6,)
    venv.close()


def test_torchrl_pettingzoo_wrapper_rolls_out():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(darrms_env.parallel_env(max_steps=50), use_mask=True, categorical_actions=False)
    assert env.group_map == {"coop": ["coop_0", "coop_1", "coop_2"]}  # one group: shared spaces
    td = env.rollout(20)
    assert td.batch_size[0] == 20
    assert td["next", "coop", "observation"].shape == (20, 3, 29)
    # Infos become specs: fixed numeric keys, including the per-slot neighbour ids.
    assert td["next", "coop", "info", "neighbor_ids"].shape == (20, 3, 3)
    assert (td["next", "coop", "info", "perception_bytes"] >= darrms_env.EGO_DIM * 4).all()


def _torchrl_rollout(done_on_any: bool, steps: int):
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    torch.manual_seed(0)  # the random policy draws from torch's generator
    env = PettingZooWrapper(
        darrms_env.parallel_env(**ARRIVALS), use_mask=True, done_on_any=done_on_any, categorical_actions=False, seed=0
    )
    td = env.rollout(steps, break_when_any_done=False)  # auto-resets: several whole episodes
    done = td["next", "coop", "done"].squeeze(-1).numpy()  # (T, 3)
    root = td["next", "done"].squeeze(-1).numpy()  # (T,)
    return td, done, root


def test_torchrl_wrapper_agents_leave_one_by_one_with_done_on_any_false():
    td, done, root = _torchrl_rollout(False, 100)
    ends = np.flatnonzero(root)
    assert len(ends) >= 4 and np.array_equal(root, done.all(axis=1))  # an episode ends when the last agent leaves
    # Departures before the end: someone done, the episode running; its later actions were ignored and counted.
    assert (done.any(axis=1) & ~root).sum() >= 10
    ignored = td["next", "coop", "info", "ignored_actions"].numpy()  # (T, 3); departed agents' infos are stale
    mask = td["next", "coop", "mask"].numpy()
    # Each step TorchRL sends every agent's action: the ones of agents gone by the step before are ignored,
    # and every agent still there says how many.
    t, i = np.nonzero(mask[:-1] & ~root[:-1, None])
    assert np.array_equal(ignored[t + 1, i], (~mask[:-1]).sum(axis=1)[t]) and ignored[t + 1, i].max() >= 1


def test_torchrl_wrapper_resets_at_the_first_departure_with_done_on_any_true():
    _, done, root = _torchrl_rollout(True, 100)
    assert np.array_equal(root, done.any(axis=1))  # the whole episode ends at the first departure
    # ... while the agents still in the world keep done False: GAE must OR in the root done.
    assert (root & ~done.all(axis=1)).sum() >= 3


def _sb3_ppo_counts(venv, agents_per_world: int, gone_obs: np.ndarray) -> tuple[int, int]:
    """A short PPO run; (sub-env steps of agents that had left, world ends) it went through.

    ``gone_obs`` is what a departed agent observes: SuperSuit's black death gives zeros, the
    project's adapter zeros inside the space. A living agent's never equals either (its ego block holds r_obs).
    """
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)

    class Count(BaseCallback):
        departed = ends = 0

        def _on_step(self) -> bool:
            gone = (self.locals["new_obs"] == gone_obs).all(axis=1)
            dones = self.locals["dones"]
            Count.departed += int((gone & ~dones).sum())
            Count.ends += int(dones.sum()) // agents_per_world
            return True

    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=32 * venv.num_envs * 2, callback=Count())
    assert model.num_timesteps >= 64 * venv.num_envs
    return Count.departed, Count.ends


def test_sb3_ppo_on_supersuit_learns_past_departures_and_world_ends():
    ss = pytest.importorskip("supersuit")
    pytest.importorskip("stable_baselines3")
    from darrms_env.sb3 import SuperSuitSeeding

    env = ss.black_death_v3(darrms_env.parallel_env(**ARRIVALS))
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="stable_baselines3")
    departed, ends = _sb3_ppo_counts(SuperSuitSeeding(venv), 3, np.zeros(venv.observation_space.shape))
    assert departed >= 10 and ends >= 4


def test_sb3_ppo_on_darrms_vec_env_learns_past_departures_and_world_ends():
    pytest.importorskip("stable_baselines3")
    from darrms_env.sb3 import DarrmsVecEnv

    venv = DarrmsVecEnv(num_worlds=2, **ARRIVALS)
    departed, ends = _sb3_ppo_counts(venv, 3, darrms_env.observation.departed(venv.config))
    assert departed >= 10 and ends >= 4
