"""The batched core: B worlds stepped together equal B single envs with the same seeds, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import darrms_env
from darrms_env import INFO_KEYS
from darrms_env.actions import clip_actions
from darrms_env.core import BatchedCore

CONFIGS = {
    "erratic_3_noncoop": dict(n_coop=3, n_noncoop=3, noncoop_behavior="erratic", max_steps=120),
    "random_terminate": dict(scenario="random", n_coop=4, n_noncoop=1, max_steps=150),
    "external_count": dict(noncoop_behavior="external", n_coop=2, n_noncoop=2, collision_mode="count", max_steps=90),
    "symmetric": dict(scenario="symmetric", max_steps=100),
    "kdtree_70": dict(n_coop=69, n_noncoop=1, scenario="random", arena_half_size=200.0, max_steps=25),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_batched_worlds_equal_single_envs_over_whole_episodes_with_autoreset(name):
    kwargs = CONFIGS[name]
    batch = 3 if name == "kdtree_70" else 5
    seeds = [11 + 7 * b for b in range(batch)]
    envs = [darrms_env.parallel_env(**kwargs) for _ in range(batch)]
    core = BatchedCore(envs[0].config, batch)
    single = [env.reset(seed=s) for env, s in zip(envs, seeds, strict=True)]
    group = core.reset(np.arange(batch), seeds)
    _compare(envs, core.dense([group]), [(o, i, None, None, None) for o, i in single])
    rng = np.random.default_rng(0)
    episodes_done = 0
    for _ in range(2 * kwargs["max_steps"] + 5):
        u = rng.uniform(-1.2, 1.2, (batch, core.n_acting, 3))
        results = [env.step({a: u[b, env.possible_agents.index(a)] for a in env.agents}) for b, env in enumerate(envs)]
        clipped_u, clipped = clip_actions(u)
        out = core.dense(core.step(clipped_u), clipped)
        _compare(envs, out, [(r[0], r[4], r[1], r[2], r[3]) for r in results])
        for b, env in enumerate(envs):
            assert env.collisions == core.collisions[b] and env.noncoop_collisions == core.noncoop_collisions[b]
        finished = np.flatnonzero(~core.running())
        for b in finished.tolist():
            assert not envs[b].agents
            obs, infos = envs[b].reset()  # a new episode on the same streams
            _compare([envs[b]], core.dense([core.reset([b])]), [(obs, infos, None, None, None)], worlds=[b])
        episodes_done += len(finished)
    assert episodes_done >= batch  # every world finished at least one whole episode


def _compare(envs, out, results, worlds=None):
    for e, (env, (obs, infos, rew, term, trunc)) in enumerate(zip(envs, results, strict=True)):
        b = e if worlds is None else worlds[e]
        agents = list(obs)
        ids = [env.possible_agents.index(a) for a in agents]
        assert out["active"][b].sum() == len(agents) and out["active"][b, ids].all()
        for a, i in zip(agents, ids, strict=True):
            assert out["obs"][b, i].tobytes() == obs[a].tobytes(), (b, a)
            if rew is not None:
                assert out["reward"][b, i] == rew[a] and out["terminated"][b, i] == term[a]
                assert out["truncated"][b, i] == trunc[a]
            for key in INFO_KEYS:
                want = np.asarray(infos[a][key])
                got = out[key][b, i]
                assert got.shape == want.shape and np.array_equal(got, want), (b, a, key)


def test_one_world_reset_leaves_the_others_alone():
    core = BatchedCore(darrms_env.make_config(), 3)
    core.reset([0, 1, 2], [1, 2, 3])
    u = np.zeros((3, core.n_acting, 3))
    for _ in range(5):
        core.step(u)
    before = core.states.copy()
    core.reset([1], [9])
    assert np.array_equal(core.states[[0, 2]], before[[0, 2]])
    assert core.steps.tolist() == [5, 0, 5]


def test_bad_batch_and_seeds_are_refused():
    with pytest.raises(ValueError, match="batch_size"):
        BatchedCore(darrms_env.make_config(), 0)
    core = BatchedCore(darrms_env.make_config(), 2)
    with pytest.raises(ValueError, match="seeds"):
        core.reset([0, 1], [1])
