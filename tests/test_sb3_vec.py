"""The SB3 vector-env adapter: B worlds x n agents as B*n sub-envs, equal to single envs, and PPO learns on it."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import darrms_env  # noqa: E402
from darrms_env.observation import departed  # noqa: E402
from darrms_env.sb3 import DarrmsVecEnv  # noqa: E402


def test_sub_envs_are_agents_of_worlds_seeded_like_single_envs():
    venv = DarrmsVecEnv(num_worlds=2, n_coop=3, n_noncoop=1, max_steps=40)
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (6, venv.observation_space.shape[0])
    single = darrms_env.parallel_env(n_coop=3, n_noncoop=1, max_steps=40)
    want, _ = single.reset(seed=4)  # world 1 is seed 3 + 1
    assert np.array_equal(obs[3:], np.stack([want[a] for a in single.possible_agents]))
    zero = np.zeros((6, 3), dtype=np.float32)
    for t in range(40):
        obs, rew, dones, infos = venv.step(zero)
        o, r, *_ = single.step({a: zero[0] for a in single.agents})
        if t < 39:
            assert np.array_equal(obs[3:], np.stack([o[a] for a in single.possible_agents]))
            assert np.allclose(rew[3:], [r[a] for a in single.possible_agents])
    assert dones.all() and infos[3]["TimeLimit.truncated"] and "terminal_observation" in infos[3]


def test_observations_stay_in_the_space_after_agents_leave():
    """A departed agent's observation is zeros inside the space: a normaliser or a check built from the bounds holds."""
    crowded = dict(body_radius=6.0, scenario_radius=30.0, min_start_separation=5.0, max_steps=100)
    venv = DarrmsVecEnv(num_worlds=2, density_reference_agents=None, **crowded)  # they collide and leave early
    venv.seed(0)
    obs, rng, gone = venv.reset(), np.random.default_rng(0), 0
    for _ in range(250):
        obs, _, _, infos = venv.step(rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32))
        assert all(venv.observation_space.contains(o) for o in obs)
        ends = [i["terminal_observation"] for i in infos if "terminal_observation" in i]
        assert all(venv.observation_space.contains(o) for o in ends)
        gone += int((obs == departed(venv.config)).all(axis=1).sum())
    assert gone > 0


def test_sb3_ppo_learns_a_few_steps():
    from stable_baselines3 import PPO

    venv = DarrmsVecEnv(num_worlds=2, n_coop=2, n_noncoop=1, max_steps=20)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128


@pytest.mark.parametrize(
    ("module", "missing", "extra"),
    [("darrms_env.sb3", "stable_baselines3", "sb3"), ("darrms_env.torchrl_env", "torchrl", "torchrl")],
)
def test_an_adapter_without_its_stack_names_the_extra(monkeypatch, module, missing, extra):
    import importlib
    import sys

    for name in [m for m in sys.modules if m == missing or m.startswith(missing + ".")]:
        monkeypatch.setitem(sys.modules, name, None)  # as if not installed
    monkeypatch.setitem(sys.modules, missing, None)
    monkeypatch.delitem(sys.modules, module, raising=False)
    with pytest.raises(ImportError, match=rf"pip install 'darrms-env\[{extra}\]'"):
        importlib.import_module(module)


def test_bad_actions_and_seeds_are_named():
    venv = DarrmsVecEnv(num_worlds=2, n_coop=3, n_noncoop=1)
    venv.reset()
    for actions in (np.zeros((venv.num_envs - 1, 3)), np.zeros(venv.num_envs * 3)):  # a flat array used to pass
        with pytest.raises(ValueError, match=r"'actions shape' = .*\(6, 3\) \(sub-envs, 3\)"):
            venv.step(actions)
    for seed in ("a", -1):
        with pytest.raises(ValueError, match="'seed' = .*an integer >= 0"):
            venv.seed(seed)


def test_a_step_before_reset_is_refused():
    """It auto-reset from OS entropy, ignoring an earlier seed(), and reported every world done."""
    env = DarrmsVecEnv(num_worlds=2)
    env.seed(3)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros((env.num_envs, 3)))


def test_attribute_calls_check_their_indices():
    """``set_attr(..., indices=[0])`` set the attribute for every sub-env; an index past the end was accepted."""
    env = DarrmsVecEnv(num_worlds=2)
    with pytest.raises(ValueError, match=r"'indices' = \[0\] .*share one object"):
        env.set_attr("render_mode", "rgb_array", indices=[0])
    env.set_attr("render_mode", None, indices=range(env.num_envs))
    with pytest.raises(ValueError, match="'indices' = 100"):
        env.get_attr("n", [100])
    assert env.get_attr("n", np.int64(1)) == [env.n] and env.env_is_wrapped(object, [0, 1]) == [False, False]
