"""Agents that leave: their actions are ignored and counted by default, refused with ``strict_actions``."""

from __future__ import annotations

import numpy as np
import pytest
from arrivals import ARRIVALS

import darrms_env


def _random_actions(env, rng, agents=None):
    return {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in (env.possible_agents if agents is None else agents)}


def _until_first_departure(env, rng):
    """Step with actions for the living agents until someone leaves; the step count when they did."""
    while len(env.agents) == len(env.possible_agents):
        env.step(_random_actions(env, rng, env.agents))
        assert env.agents, "everyone left at once: pick another seed"
    return env.step_count


def test_departed_agents_actions_are_ignored_and_counted():
    env = darrms_env.parallel_env(**ARRIVALS)
    _, infos = env.reset(seed=2)
    assert env.ignored_agents == () and {i["ignored_actions"] for i in infos.values()} == {0}
    rng = np.random.default_rng(0)
    _until_first_departure(env, rng)
    departed = [a for a in env.possible_agents if a not in env.agents]
    _, rewards, _, _, infos = env.step(_random_actions(env, rng))  # every possible agent, as TorchRL sends
    assert set(rewards) <= set(env.possible_agents) - set(departed)
    assert env.ignored_agents == tuple(departed)
    assert {i["ignored_actions"] for i in infos.values()} == {len(departed)}
    env.step(_random_actions(env, rng, env.agents))  # only the living: nothing ignored
    assert env.ignored_agents == ()
    _, infos = env.reset(seed=3)
    assert env.ignored_agents == () and {i["ignored_actions"] for i in infos.values()} == {0}


def test_ignored_actions_change_nothing():
    """Two envs, one sent only the living agents' actions, one also the departed agents' (never read)."""
    a, b = (darrms_env.parallel_env(**ARRIVALS) for _ in range(2))
    a.reset(seed=2)
    b.reset(seed=2)
    rng = np.random.default_rng(1)
    ignored = 0
    while a.agents:
        living = _random_actions(a, rng, a.agents)
        extra = {d: np.full(3, np.nan) for d in b.possible_agents if d not in b.agents}
        got_a, got_b = a.step(living), b.step({**living, **extra})
        ignored += len(b.ignored_agents)
        for x, y in zip(got_a[:4], got_b[:4], strict=True):
            assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
    assert ignored > 0 and not b.agents


def test_after_everyone_left_departed_actions_are_ignored_too():
    env = darrms_env.parallel_env(**ARRIVALS)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    while env.agents:
        env.step(_random_actions(env, rng))
    assert env.step(_random_actions(env, rng)) == ({}, {}, {}, {}, {})
    assert env.ignored_agents == tuple(env.possible_agents)


def test_unknown_agents_and_missing_living_agents_still_raise():
    env = darrms_env.parallel_env(**ARRIVALS)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    _until_first_departure(env, rng)
    with pytest.raises(ValueError, match="'coop_9'.*is unknown"):
        env.step({**_random_actions(env, rng), "coop_9": np.zeros(3)})
    with pytest.raises(ValueError, match="missing"):
        env.step(_random_actions(env, rng, env.agents[1:]))
    with pytest.raises(ValueError, match="'noncoop_0'.*is unknown"):  # scripted: never takes actions
        env.step({**_random_actions(env, rng), "noncoop_0": np.zeros(3)})


def test_strict_actions_refuses_departed_agents():
    env = darrms_env.parallel_env(**ARRIVALS, strict_actions=True)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    _until_first_departure(env, rng)
    gone = next(a for a in env.possible_agents if a not in env.agents)
    with pytest.raises(ValueError, match=f"'{gone}'.*has left the world"):
        env.step(_random_actions(env, rng))
    env.step(_random_actions(env, rng, env.agents))  # the living agents alone are fine


def test_strict_actions_is_a_checked_flag():
    with pytest.raises(ValueError, match="strict_actions"):
        darrms_env.parallel_env(strict_actions="yes")


def test_aec_form_plays_whole_episodes_past_departures():
    """The AEC wrapper asks departed agents for ``None`` (a dead step) and never forwards them an action."""
    env = darrms_env.env(**ARRIVALS)
    rng = np.random.default_rng(0)
    for seed in (2, 3):
        env.reset(seed=seed)
        dead_steps, steps = 0, 0
        for _ in env.agent_iter():
            _, _, term, trunc, info = env.last()
            assert info["ignored_actions"] == 0
            dead_steps += term or trunc
            env.step(None if term or trunc else rng.uniform(-1, 1, 3).astype(np.float32))
            steps += 1
        assert dead_steps == 3 and steps > 3 and not env.agents


def test_aec_form_refuses_an_action_for_a_done_agent_clearly():
    env = darrms_env.env(**ARRIVALS)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for agent in env.agent_iter():
        _, _, term, trunc, _ = env.last()
        if term or trunc:
            with pytest.raises(ValueError, match=f"action of '{agent}'.*None: the agent is done"):
                env.step(np.zeros(3, dtype=np.float32))
            break
        env.step(rng.uniform(-1, 1, 3).astype(np.float32))
    else:
        raise AssertionError("no agent left")


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.array([np.nan, 0.0, 0.0]), "finite numbers"),
        (None, "the agent is alive"),
        (np.zeros(7), r"shape.* = \(7,\)"),
    ],
)
def test_aec_form_refuses_a_bad_action_on_the_call_that_gives_it(action, message):
    """It used to be accepted, and refused only when the last agent's step ran the world."""
    env = darrms_env.env(n_coop=3, n_noncoop=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"action of 'coop_0'.*{message}"):
        env.step(action)


def test_aec_observe_names_an_unknown_agent():
    env = darrms_env.env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"'agent' = 'bob' is not allowed; allowed: one of the env's agents \["):
        env.observe("bob")
    assert env.observe("coop_0").shape == env.observation_space("coop_0").shape
