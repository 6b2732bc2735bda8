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
    u = np.zeros((1, core.n_acting, 3))
    u[0, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"'actions' = 'nan at index \(0, 2, 1\) \(worlds, acting agents, 3\)'"):
        core.step(u)
    with pytest.raises(ValueError, match="'actions' = 'an array of dtype <U1'"):
        core.step(np.full((1, core.n_acting, 3), "a"))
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


def test_hold_controls_refuses_what_corrupted_its_compiled_kernel():
    """A negative ``n_steps`` wrote past a zero-length array in the compiled kernel: heap corruption, abort."""
    bounds = darrms_env.ControlBounds.from_config(darrms_env.make_config())
    states, controls = np.ones((5, 4)), np.zeros((5, 2))
    for args, message in (
        ((-1, bounds, 0.1), "'n_steps' = -1"),
        ((2.7, bounds, 0.1), "'n_steps' = 2.7"),
        ((2, bounds, 0.0), "'dt_s' = 0.0"),
    ):
        with pytest.raises(ValueError, match=message):
            darrms_env.hold_controls(states, controls, *args)
    with pytest.raises(TypeError, match="'bounds' = "):
        darrms_env.hold_controls(states, controls, 2, (1.0, 2.0), 0.1)
    with pytest.raises(ValueError, match=r"'states shape' = \(4,\)"):
        darrms_env.hold_controls(np.ones(4), np.zeros(2), 2, bounds, 0.1)
    with pytest.raises(ValueError, match=r"'controls shape' = \(4, 2\)"):
        darrms_env.hold_controls(states, np.zeros((4, 2)), 2, bounds, 0.1)
    assert darrms_env.hold_controls(states, controls, 0, bounds, 0.1).shape == (1, 5, 4)


def test_state_holds_a_grown_layout_unclipped():
    """``state()`` clipped positions and goals at 1e4 m, inside the layouts the config allows."""
    env = darrms_env.parallel_env(n_coop=60, n_noncoop=4, scenario_radius=3000.0)
    _, infos = env.reset(seed=0)
    state = env.state().reshape(env.config.n_agents, -1)
    far = max(infos, key=lambda a: abs(infos[a]["x"]))
    assert abs(infos[far]["x"]) > 1e4
    assert state[infos[far]["agent_id"], 0] == np.float32(infos[far]["x"])
    assert env.state_space.contains(env.state())


def test_a_failed_first_reset_leaves_the_env_unreset():
    """Bad reset options left the env seeded: its step() then played an empty episode."""
    env = darrms_env.parallel_env()
    with pytest.raises(ValueError):
        env.reset(seed=0, options={"starts": [[0.0, 0.0]] * 4, "goals": [[0.0, 0.0]] * 4})
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({a: np.zeros(3) for a in env.possible_agents})
    fresh = darrms_env.parallel_env()
    assert np.array_equal(env.reset(seed=3)[0]["coop_0"], fresh.reset(seed=3)[0]["coop_0"])


def test_a_failed_reset_of_a_running_world_keeps_its_streams():
    core, twin = (BatchedCore(darrms_env.make_config(), batch_size=2) for _ in range(2))
    for c in (core, twin):
        c.reset([0, 1], [1, 2])
    with pytest.raises(ValueError):
        core.reset([1, 0], None, {"starts": [[0.0, 0.0]] * 4, "goals": [[0.0, 0.0]] * 4})
    core.reset([0, 1]), twin.reset([0, 1])  # new episodes continue the same streams
    assert np.array_equal(core.states, twin.states)


def test_batched_core_reads_a_boolean_mask_as_worlds_not_indices():
    core, twin = (BatchedCore(darrms_env.make_config(), batch_size=3) for _ in range(2))
    core.reset(np.array([True, False, True]), [4, 5])
    twin.reset([0, 2], [4, 5])
    assert np.array_equal(core.states, twin.states) and not core.seeded(1)
    for worlds in ([0.5], ["a"], [True, False]):
        with pytest.raises(ValueError, match=r"'worlds' = .*boolean mask of 3 worlds"):
            core.reset(worlds)


def test_spaces_name_an_agent_that_is_not_text():
    env = darrms_env.parallel_env()
    with pytest.raises(ValueError, match=r"'observation_space\(agent\)' = \['coop_0'\]"):
        env.observation_space(["coop_0"])


@pytest.mark.parametrize(
    ("bad", "message"),
    [(lambda n: np.full((n, 2), np.nan), "finite numbers"), (lambda n: np.zeros((n, 3)), "shape")],
)
def test_a_user_behaviours_bad_controls_are_named(bad, message):
    """NaN controls made the agent vanish from every perception silently; a wrong shape broadcast bare."""

    class Broken:
        scripted = True

        def __init__(self, cfg, rng):
            pass

        def controls(self, which, states, goals, step, coop_states):
            return bad(len(which))

    darrms_env.register_noncoop_behavior("broken_test", Broken)
    try:
        env = darrms_env.parallel_env(noncoop_behavior="broken_test")
        env.reset(seed=0)
        with pytest.raises(ValueError, match=rf"noncoop_behavior 'broken_test': controls\(\).*{message}"):
            env.step({a: np.zeros(3) for a in env.agents})
    finally:
        darrms_env.unregister_noncoop_behavior("broken_test")


def test_a_user_scenario_that_returns_no_layout_is_named():
    class Empty:
        def layout(self, cfg, rng):
            return None

        def view_extent(self, cfg):
            return 100.0

    darrms_env.register_scenario("empty_test", Empty())
    try:
        with pytest.raises(ValueError, match=r"scenario 'empty_test' layout\(\)\" = None"):
            darrms_env.parallel_env(scenario="empty_test").reset(seed=0)
    finally:
        darrms_env.unregister_scenario("empty_test")


def test_state_and_render_before_reset_raise_as_step_does():
    """Both answered with an all-zero world, as if it were an episode."""
    env = darrms_env.parallel_env(render_mode="rgb_array")
    for call in (env.state, env.render, env.render_frame):
        with pytest.raises(RuntimeError, match=r"\(\) called before reset\(\)"):
            call()
    env.reset(seed=0)
    assert env.state().shape == env.state_space.shape and env.render().ndim == 3


def test_a_behaviour_that_fails_to_build_leaves_the_world_unreset():
    """The drivers were built after the worlds had changed: a failure left a seeded world without an episode."""

    class Fragile:
        scripted = True
        built = 0

        def __init__(self, cfg, rng):
            Fragile.built += 1
            if Fragile.built == 1:
                raise RuntimeError("not yet")
            self.draw = rng.random()

        def controls(self, which, states, goals, step, coop_states):
            return np.zeros((len(which), 2))

    darrms_env.register_noncoop_behavior("fragile_test", Fragile)
    try:
        env = darrms_env.parallel_env(noncoop_behavior="fragile_test")
        with pytest.raises(RuntimeError, match="not yet"):
            env.reset(seed=1)
        with pytest.raises(RuntimeError, match="before reset"):
            env.state()
        core = BatchedCore(darrms_env.make_config(noncoop_behavior="fragile_test"), batch_size=1)
        core.reset([0, 0], [1, 2])  # each entry builds its driver on its own streams, as one reset each does
        twin = BatchedCore(darrms_env.make_config(noncoop_behavior="fragile_test"), batch_size=1)
        twin.reset([0], [2])
        assert core._drivers[0].draw == twin._drivers[0].draw
    finally:
        darrms_env.unregister_noncoop_behavior("fragile_test")


def test_exported_helpers_name_what_they_were_given():
    with pytest.raises(ValueError, match=r"'states shape' = \(4,\)"):
        darrms_env.encounter_flags(np.zeros(4))
    with pytest.raises(TypeError, match="'cfg' = {} .*a DarrmsConfig"):
        darrms_env.obs_dim({})


def test_planner_settings_that_hung_or_ran_away_are_refused():
    """``knot_dt_s = 1000`` hung a fatrop solve past any timeout; ``exhaustive_max = 8`` scored 40,320 orders."""
    from policies.darrms import DarrmsParams
    from policies.planning import PlannerConfig

    with pytest.raises(ValueError, match=r"'knot_dt_s' = 1000.0 .*\[0.001, 2.0\]"):
        PlannerConfig(knot_dt_s=1000.0)
    with pytest.raises(ValueError, match=r"'exhaustive_max' = 8 .*\[0, 6\]"):
        DarrmsParams(exhaustive_max=8)


def test_a_team_policy_refuses_a_world_it_cannot_be_safe_in_and_params_that_are_not_params():
    from policies.darrms import DarrmsPolicy, FixedRadiusPolicy

    wide = darrms_env.make_config(body_radius=5.0)  # contact at 10 m, inside the planner's 6 m
    with pytest.raises(ValueError, match=r"'planner.d_safe_m' = 6.0 .*collision distance, 2 \* body_radius = 10 m"):
        DarrmsPolicy().check(wide)
    with pytest.raises(TypeError, match=r"'params' = \{'replan_period': 5\}"):
        DarrmsPolicy({"replan_period": 5})
    with pytest.raises(TypeError, match="'params' = 0"):
        FixedRadiusPolicy(0)


def test_darrms_refuses_observations_of_another_world(world):
    """A 2+3 world's observations were read as a 3+1 world's slots, for a whole episode."""
    policy = make_policy("fixed")
    policy.reset(world[0].config, 0)
    other = darrms_env.parallel_env(n_coop=2, n_noncoop=3)
    obs, infos = other.reset(seed=0)
    with pytest.raises(ValueError, match=r"'observations' = 'shape \(36,\)' .*\(29,\) per agent"):
        policy.act(obs, infos)


def test_repair_order_refuses_an_order_that_leaves_a_follower_out():
    from policies.planning import FollowerPlanner, FollowerSpec, PlannerConfig, choose_order, repair_order

    planner = FollowerPlanner(darrms_env.make_config(), PlannerConfig())
    specs = [FollowerSpec(i, np.array([0.0, 50.0 * i, 5.0, 0.0]), np.array([100.0, 50.0 * i])) for i in range(2)]
    for order in ((0,), (1, 1), (-1, 0), (5,), ("a", 0)):
        with pytest.raises(ValueError, match=r"'order' = .*a permutation of the followers' indices 0..1"):
            repair_order(planner, specs, order, {})
    with pytest.raises(TypeError, match="'budget' = 5"):
        choose_order(planner, specs, budget=5)


@pytest.mark.parametrize(
    ("mangle", "fragment"),
    [
        (lambda v: {**v, "x": "abc"}, "own state or goal of dtype"),
        (lambda v: {**v, "x": [1.0, 2.0]}, "setting an array element with a sequence"),
        (lambda v: {**v, "agent_id": "q"}, "not integers"),
    ],
)
def test_infos_of_the_wrong_kind_are_named_not_a_deep_numpy_error(world, mangle, fragment):
    env, obs, infos = world
    policy = make_policy("darrms")
    policy.reset(env.config, 0)
    with pytest.raises(ValueError, match=rf"'infos' = .*{fragment}.*allowed: the env's infos"):
        policy.act(obs, {a: mangle(v) for a, v in infos.items()})
