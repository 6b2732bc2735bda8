"""PettingZoo's own test suite, run against every form of the env."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)
from pettingzoo.test.state_test import state_test

import darrms_env
from darrms_env import darrms_v1

SMALL = {"max_steps": 200}


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"noncoop_behavior": "external"},
        {"noncoop_behavior": "erratic", "n_coop": 5, "n_noncoop": 2},
        {"n_coop": 1, "n_noncoop": 0},
        {"scenario": "random", "collision_mode": "count"},
    ],
)
def test_parallel_api(kwargs):
    parallel_api_test(darrms_env.parallel_env(**SMALL, **kwargs), num_cycles=300)


def test_aec_api():
    api_test(darrms_env.env(**SMALL), num_cycles=300)


def test_aec_api_external_noncoop():
    api_test(darrms_env.env(noncoop_behavior="external", **SMALL), num_cycles=300)


def test_seed():
    seed_test(lambda: darrms_env.env(**SMALL), num_cycles=100)
    parallel_seed_test(lambda: darrms_env.parallel_env(**SMALL), num_cycles=100)


def test_render():
    render_test(lambda render_mode: darrms_env.env(render_mode=render_mode, **SMALL))


def test_max_cycles():
    max_cycles_test(darrms_v1)


def test_state():
    state_test(darrms_env.env(**SMALL), darrms_env.parallel_env(**SMALL), num_cycles=200)


def test_registered_with_pettingzoo():
    from pettingzoo import make
    from pettingzoo.utils.deprecated_module import DeprecatedEnv

    env = make("parallel", "darrms-v1", n_coop=2)
    assert env.possible_agents == ["coop_0", "coop_1"]
    assert make("aec", "darrms-v1").possible_agents[0] == "coop_0"
    for kind in ("parallel", "aec"):  # the retired version says what replaced it, as `import darrms_v0` does
        with pytest.raises(DeprecatedEnv, match="darrms_v0 is replaced by darrms_v1"):
            make(kind, "darrms-v0")


def test_pickles_after_stepping_and_rendering():
    env = darrms_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=3)
    env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
    clone = pickle.loads(pickle.dumps(env))
    actions = {a: np.full(3, 0.5, dtype=np.float32) for a in env.agents}
    o1 = env.step(actions)[0]
    o2 = clone.step(actions)[0]
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])
