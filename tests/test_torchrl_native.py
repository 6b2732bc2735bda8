"""The TorchRL-native env: specs, per-agent and per-world done, a collector and a PPO loss on it."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

import darrms_env  # noqa: E402
from darrms_env.observation import departed  # noqa: E402
from darrms_env.torchrl_env import DarrmsTorchEnv  # noqa: E402


def test_specs_check_and_groups():
    from torchrl.envs.utils import check_env_specs

    env = DarrmsTorchEnv(num_envs=3, n_coop=2, n_noncoop=1)
    assert list(env.group_map) == ["coop"]
    check_env_specs(env, seed=0)
    ext = DarrmsTorchEnv(num_envs=2, n_coop=2, n_noncoop=2, noncoop_behavior="external")
    assert list(ext.group_map) == ["coop", "noncoop"]
    check_env_specs(ext, seed=0)


def _drive(single, infos):
    """Goal-seeking actions for every possible agent (coop_0 brakes and stays while the others leave)."""
    cfg = single.config
    u = np.zeros((len(single.possible_agents), 3), dtype=np.float32)
    u[0, 0] = -1.0
    for i, a in enumerate(single.possible_agents[1:], start=1):
        if a in infos:
            state = np.array([[infos[a][k] for k in ("x", "y", "v", "theta")]])
            goal = np.array([[infos[a]["goal_x"], infos[a]["goal_y"]]])
            acc, om = darrms_env.goal_seeking_controls(state, goal, 8.0, darrms_env.ControlBounds.from_config(cfg))[0]
            u[i] = darrms_env.from_physical(acc, om, cfg.r_max, cfg)
    return u


def test_worlds_equal_single_envs_and_agents_stay_done():
    kwargs = dict(max_steps=250)
    env = DarrmsTorchEnv(num_envs=2, **kwargs)
    env.set_seed(5)
    td = env.reset()
    single = darrms_env.parallel_env(**kwargs)
    obs, infos = single.reset(seed=6)  # world 1 is seed 5 + 1
    assert np.array_equal(td["coop", "observation"][1].numpy(), np.stack([obs[a] for a in single.possible_agents]))
    left_seen = False
    while single.agents:
        u = _drive(single, infos)
        td["coop", "action"] = torch.from_numpy(np.stack([u, u]))
        nxt = env.step(td)["next"]
        o, r, term, trunc, infos = single.step({a: u[single.possible_agents.index(a)] for a in single.agents})
        for i, a in enumerate(single.possible_agents):
            done = nxt["coop", "done"][1, i, 0].item()
            if a in o:
                assert np.array_equal(nxt["coop", "observation"][1, i].numpy(), o[a])
                assert nxt["coop", "reward"][1, i, 0].item() == pytest.approx(r[a], rel=1e-6)
                assert done == (term[a] or trunc[a])
            else:
                left_seen = True  # zeros, but inside the declared space (the radius at r_min)
                assert done and np.array_equal(nxt["coop", "observation"][1, i].numpy(), departed(env.config))
                assert env.observation_spec["coop", "observation"].is_in(nxt["coop", "observation"])
        assert nxt["done"][1].item() == (not single.agents)
    assert left_seen


def test_collector_and_ppo_loss_run():
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn

    try:
        from torchrl.collectors import Collector
    except ImportError:  # torchrl < 0.11
        from torchrl.collectors import SyncDataCollector as Collector
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    env = DarrmsTorchEnv(num_envs=4, n_coop=3, n_noncoop=1, max_steps=30)
    n, d = 3, env.observation_spec["coop", "observation"].shape[-1]
    policy_net = nn.Sequential(
        MultiAgentMLP(d, 6, n_agents=n, centralised=False, share_params=True, depth=1, num_cells=32),
        NormalParamExtractor(),
    )
    module = TensorDictModule(
        policy_net, in_keys=[("coop", "observation")], out_keys=[("coop", "loc"), ("coop", "scale")]
    )
    actor = ProbabilisticActor(
        module,
        spec=env.full_action_spec["coop", "action"],
        in_keys=[("coop", "loc"), ("coop", "scale")],
        out_keys=[("coop", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
        log_prob_key=("coop", "sample_log_prob"),
    )
    critic = TensorDictModule(
        MultiAgentMLP(d, 1, n_agents=n, centralised=True, share_params=True, depth=1, num_cells=32),
        in_keys=[("coop", "observation")],
        out_keys=[("coop", "state_value")],
    )
    collector = Collector(env, actor, frames_per_batch=4 * 40, total_frames=4 * 40)
    loss = ClipPPOLoss(actor, critic)
    loss.set_keys(
        reward=("coop", "reward"),
        action=("coop", "action"),
        sample_log_prob=("coop", "sample_log_prob"),
        value=("coop", "state_value"),
        done=("coop", "done"),
        terminated=("coop", "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    for batch in collector:
        assert batch.batch_size[0] == 4 and batch["next", "done"].any()
        with torch.no_grad():
            loss.value_estimator(
                batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        values = loss(batch)
        total = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
        total.backward()
        assert torch.isfinite(total)
    collector.shutdown()


def test_benchmarl_task_builds_the_native_env():
    from darrms_env.benchmarl_task import DarrmsTask

    task = DarrmsTask(config={"n_coop": 2, "n_noncoop": 1, "max_steps": 50})
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    assert env.batch_size == (3,) and task.group_map(env) == {"coop": ["coop_0", "coop_1"]}
    assert task.max_steps(env) == 50 and ("coop", "observation") in task.observation_spec(env).keys(True)
    with pytest.raises(ValueError, match="continuous_actions"):
        task.get_env_fun(1, False, 0, "cpu")
    with pytest.raises(ValueError, match="foo"):  # at construction, not when a run first builds the env
        DarrmsTask(config={"foo": 1})
    with pytest.raises(ValueError, match="'n_coop' = 0"):  # a world no agent acts in, also at construction
        DarrmsTask(config={"n_coop": 0})
    with pytest.raises(TypeError, match=r"'config' = \[1, 2\]"):
        DarrmsTask(config=[1, 2])


def test_a_missing_action_and_bad_seeds_are_named():
    env = DarrmsTorchEnv(num_envs=2, n_coop=2, n_noncoop=1)
    td = env.reset()
    with pytest.raises(ValueError, match=r"\"tensordict\[\('coop', 'action'\)\]\" = None .*the group's actions"):
        env.step(td)
    for seed in ("a", -1):
        with pytest.raises(ValueError, match="'seed' = .*an integer >= 0"):
            env.set_seed(seed)


def test_a_world_of_non_cooperative_agents_alone_has_one_group():
    """``n_coop = 0`` with external drivers used to fail at construction on the empty coop group's specs."""
    from torchrl.envs.utils import check_env_specs

    env = DarrmsTorchEnv(num_envs=2, n_coop=0, n_noncoop=2, noncoop_behavior="external")
    assert env.group_map == {"noncoop": ["noncoop_0", "noncoop_1"]}
    check_env_specs(env, seed=0)
    with pytest.raises(ValueError, match="'n_coop' = 0 .*no agent would take actions"):
        DarrmsTorchEnv(num_envs=2, n_coop=0, n_noncoop=2)  # scripted drivers: nobody to act


def test_a_step_or_a_partial_reset_before_the_first_reset_is_refused():
    """Both were accepted: the step returned departed observations, the partial reset zeros for the other worlds."""
    from tensordict import TensorDict

    env = DarrmsTorchEnv(num_envs=3)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(env.rand_action())
    mask = TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, batch_size=[3])
    with pytest.raises(ValueError, match=r"'_reset'.*every world at the first reset"):
        env.reset(mask)
    env.set_seed(5)
    with pytest.raises(ValueError, match="every world at the first reset"):
        env.reset(mask)
    seeded = DarrmsTorchEnv(num_envs=3)
    seeded.set_seed(5)
    assert torch.equal(env.reset()["coop", "observation"], seeded.reset()["coop", "observation"])  # seeds kept
    out = env.reset(mask)  # once every world has an episode, a partial reset is fine
    assert (out["coop", "observation"][0].abs().sum(-1) > 0).all()
