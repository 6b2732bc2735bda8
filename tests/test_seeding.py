"""Every vector stack gives its worlds distinct, reproducible seeds: seed ``s`` -> worlds ``s, s + 1, ...``."""

from __future__ import annotations

import numpy as np
import pytest

import darrms_env

CFG = {"max_steps": 40}
WORLDS = 4


def _single(seed: int) -> np.ndarray:
    """The observations of every acting agent of one env reset with ``seed``, ``(n, D)``."""
    env = darrms_env.parallel_env(**CFG)
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.possible_agents])


def _worlds(obs: np.ndarray) -> np.ndarray:
    """Sub-env observations ``(B * n, D)`` (agent ``i`` of world ``b`` is row ``b * n + i``) as ``(B, n, D)``."""
    return obs.reshape(WORLDS, -1, obs.shape[-1])


def _all_distinct(worlds: np.ndarray) -> bool:
    return len({w.tobytes() for w in worlds}) == len(worlds)


def _first_observations(model, venv) -> np.ndarray:
    """What ``model.learn`` saw after its first ``venv.reset()`` (it seeds at construction, resets in learn)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Grab(BaseCallback):
        def _on_training_start(self) -> None:
            self.first = self.model._last_obs.copy()

        def _on_step(self) -> bool:
            return True

    grab = Grab()
    model.learn(total_timesteps=8 * venv.num_envs, callback=grab)
    return grab.first


# --- DarrmsVecEnv (SB3) ----------------------------------------------------------------------------
def test_darrms_vec_env_worlds_are_single_envs_seeded_s_plus_b():
    pytest.importorskip("stable_baselines3")
    from darrms_env.sb3 import DarrmsVecEnv

    venv = DarrmsVecEnv(num_worlds=WORLDS, **CFG)
    assert venv.seed(10) == [10 + b for b in range(WORLDS) for _ in range(3)]
    worlds = _worlds(venv.reset())
    for b in range(WORLDS):
        assert np.array_equal(worlds[b], _single(10 + b))
    # Two runs seeded num_worlds apart share no world; unseeded worlds draw fresh entropy, each its own.
    other = DarrmsVecEnv(num_worlds=WORLDS, **CFG)
    other.seed(10 + WORLDS)
    both = np.concatenate([worlds, _worlds(other.reset())])
    assert _all_distinct(both)
    unseeded = np.concatenate([_worlds(DarrmsVecEnv(num_worlds=WORLDS, **CFG).reset()) for _ in range(2)])
    assert _all_distinct(unseeded)


def test_sb3_ppo_seed_reaches_darrms_vec_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from darrms_env.sb3 import DarrmsVecEnv

    venv = DarrmsVecEnv(num_worlds=WORLDS, **CFG)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=24, n_epochs=1, seed=7, device="cpu")
    got = _worlds(_first_observations(model, venv))  # PPO(seed=7) called venv.seed(7); learn() reset
    assert all(np.array_equal(got[b], _single(7 + b)) for b in range(WORLDS))


# --- SuperSuit + SB3 -------------------------------------------------------------------------------
def _supersuit(num_cpus: int = 0):
    ss = pytest.importorskip("supersuit")
    pytest.importorskip("stable_baselines3")
    env = ss.black_death_v3(darrms_env.parallel_env(**CFG))
    return ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), WORLDS, num_cpus=num_cpus, base_class="stable_baselines3"
    )


def test_supersuit_seeding_wrapper_gives_distinct_worlds_and_takes_ppo_seed():
    pytest.importorskip("stable_baselines3")  # before the imports below, which need it
    from stable_baselines3 import PPO

    from darrms_env.sb3 import SuperSuitSeeding

    venv = _supersuit()
    with pytest.raises(AttributeError):  # why the wrapper exists: SuperSuit's vector env has no seed
        venv.seed(0)
    venv = SuperSuitSeeding(venv)
    assert venv.seed(10) == [10 + b for b in range(WORLDS) for _ in range(3)]
    worlds = _worlds(venv.reset())
    for b in range(WORLDS):
        assert np.array_equal(worlds[b], _single(10 + b))
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=24, n_epochs=1, seed=3, device="cpu")
    got = _worlds(_first_observations(model, venv))
    assert all(np.array_equal(got[b], _single(3 + b)) for b in range(WORLDS))


def test_supersuit_seeding_wrapper_refuses_process_splits_whose_worlds_repeat():
    pytest.importorskip("stable_baselines3")
    from darrms_env.sb3 import SuperSuitSeeding

    venv = _supersuit(num_cpus=2)
    try:
        with pytest.raises(ValueError, match="num_cpus=0"):
            SuperSuitSeeding(venv)
    finally:
        venv.close()


# --- TorchRL -----------------------------------------------------------------------------------------
def test_darrms_torch_env_worlds_are_single_envs_seeded_s_plus_b():
    pytest.importorskip("torchrl")
    from darrms_env.torchrl_env import DarrmsTorchEnv

    env = DarrmsTorchEnv(num_envs=WORLDS, **CFG)
    env.set_seed(10)
    worlds = env.reset()["coop", "observation"].numpy()
    for b in range(WORLDS):
        assert np.array_equal(worlds[b], _single(10 + b))
    other = DarrmsTorchEnv(num_envs=WORLDS, **CFG)
    other.set_seed(10 + WORLDS)
    assert _all_distinct(np.concatenate([worlds, other.reset()["coop", "observation"].numpy()]))
    unseeded = [DarrmsTorchEnv(num_envs=WORLDS, **CFG).reset()["coop", "observation"].numpy() for _ in range(2)]
    assert _all_distinct(np.concatenate(unseeded))


def test_torchrl_pettingzoo_wrapper_seed_is_the_first_reset_and_later_episodes_continue():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    def wrapped(seed):
        return PettingZooWrapper(darrms_env.parallel_env(**CFG), use_mask=True, categorical_actions=False, seed=seed)

    a, b = wrapped(5), wrapped(5)
    first = a.reset()["coop", "observation"].numpy()
    assert np.array_equal(first, b.reset()["coop", "observation"].numpy())
    env = darrms_env.parallel_env(**CFG)  # what the wrapper did: reset(seed=5) once, then unseeded resets
    env.reset(seed=5)
    obs, _ = env.reset()
    assert np.array_equal(first, np.stack([obs[x] for x in env.possible_agents]))
    assert not np.array_equal(first, a.reset()["coop", "observation"].numpy())  # a new episode, not a replay
