"""The env inside the MARL stacks users plug it into."""

from __future__ import annotations

import numpy as np
import pytest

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
