"""The env's behaviour: determinism, bad input, perception limits, episode rules."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import darrms_env
from darrms_env import INFO_KEYS, decode, from_physical, observation_table, to_physical

ZERO = np.zeros(3, dtype=np.float32)


def _rollout(seed: int, steps: int = 300, **kwargs):
    env = darrms_env.parallel_env(noncoop_behavior="erratic", **kwargs)
    obs, infos = env.reset(seed=seed)
    action_rng = np.random.default_rng(seed + 1)
    trace = [(obs, infos)]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: action_rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        trace.append((obs, infos, rew, term, trunc))
    return trace


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


def test_same_seed_gives_identical_episodes():
    t1, t2 = _rollout(11), _rollout(11)
    assert len(t1) == len(t2) > 100
    for s1, s2 in zip(t1, t2, strict=True):
        for x1, x2 in zip(s1, s2, strict=True):
            _assert_same(x1, x2)


def test_different_seeds_differ():
    t1, t2 = _rollout(1, 20), _rollout(2, 20)
    assert not np.array_equal(t1[-1][0]["coop_0"], t2[-1][0]["coop_0"])


def test_reset_without_seed_continues_the_stream():
    env = darrms_env.parallel_env()
    first, _ = env.reset(seed=5)
    second, _ = env.reset()
    assert not np.array_equal(first["coop_0"], second["coop_0"])


def test_infos_have_fixed_numeric_keys_at_reset_and_step():
    env = darrms_env.parallel_env()
    _, infos = env.reset(seed=0)
    for info in infos.values():
        assert tuple(info) == INFO_KEYS
    _, _, _, _, infos = env.step({a: ZERO for a in env.agents})
    for info in infos.values():
        assert tuple(info) == INFO_KEYS
        for k, v in info.items():
            assert isinstance(v, (int, float, np.ndarray)), k
        assert info["neighbor_ids"].dtype == np.int64


@pytest.mark.parametrize(
    ("actions", "fragment"),
    [
        ({"coop_0": [np.nan, 0, 0]}, r"actions\['coop_0'\]\" = \[nan, 0, 0\].*NaN or inf"),
        ({"coop_0": [np.inf, 0, 0]}, r"actions\['coop_0'\]\" = \[inf, 0, 0\].*NaN or inf"),
        ({"coop_0": [0, 0]}, r"actions\['coop_0'\] shape\" = \(2,\) is not allowed; allowed: \(3,\)"),
        ({"coop_0": np.zeros((1, 3))}, r"actions\['coop_0'\] shape\" = \(1, 3\)"),
        ({"coop_0": "fast"}, r"actions\['coop_0'\]\" = 'fast'.*numbers, not text"),
        ({"coop_0": np.array([1j, 0, 0])}, r"actions\['coop_0'\]\".*a real numeric array"),
        ({"coop_9": ZERO}, "'actions agent' = 'coop_9' is not allowed.*'coop_9' is unknown"),
        ({"noncoop_0": ZERO}, "'noncoop_0' is unknown"),
    ],
)
def test_bad_actions_raise_naming_the_agent(actions, fragment):
    env = darrms_env.parallel_env()
    env.reset(seed=0)
    full = {a: ZERO for a in env.agents}
    full.update(actions)
    with pytest.raises(ValueError, match=fragment):
        env.step(full)


@pytest.mark.parametrize("wrong", ["coop_3", "noncoop_0", 2])
def test_an_unknown_name_in_place_of_a_living_agent_raises_naming_it(wrong):
    """The same number of actions as living agents, one of them under a wrong name: the count alone used to
    pass, and the stacking then raised a bare KeyError for the agent left out."""
    env = darrms_env.parallel_env()
    env.reset(seed=0)
    actions = {a: ZERO for a in env.agents[:-1]} | {wrong: ZERO}
    with pytest.raises(ValueError, match=f"'actions agent' = {wrong!r} is not allowed.*is unknown"):
        env.step(actions)


def test_missing_action_and_non_dict_raise():
    env = darrms_env.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"an action for every agent in env.agents; missing \['coop_2'\]"):
        env.step({"coop_0": ZERO, "coop_1": ZERO})
    with pytest.raises(ValueError, match="'actions' = .* allowed: a dict of agent name -> action"):
        env.step([ZERO, ZERO, ZERO])


def test_out_of_box_actions_are_clipped_and_reported():
    env = darrms_env.parallel_env()
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"coop_0": np.array([5.0, 0, 9.0]), "coop_1": ZERO, "coop_2": ZERO})
    assert infos["coop_0"]["action_clipped"] == 1 and infos["coop_1"]["action_clipped"] == 0
    assert infos["coop_0"]["attention_radius"] == env.config.r_max


def test_action_mapping_round_trips_and_zero_holds_speed():
    cfg = darrms_env.DarrmsConfig()
    phys = to_physical(np.array([[0.0, 0.0, -1.0], [1.0, -1.0, 1.0], [-1.0, 0.5, 0.0]]), cfg)
    np.testing.assert_allclose(phys, [[0, 0, 10], [3, -1, 150], [-5, 0.5, 80]])
    back = from_physical(phys[:, 0], phys[:, 1], phys[:, 2], cfg)
    np.testing.assert_allclose(back, [[0, 0, -1], [1, -1, 1], [-1, 0.5, 0]], atol=1e-7)
    # The unchecked path a policy takes for its own finite controls is the same map, clip included.
    wide = phys * 2.0
    unchecked = from_physical(wide[:, 0], wide[:, 1], wide[:, 2], cfg, checked=False)
    np.testing.assert_array_equal(unchecked, from_physical(wide[:, 0], wide[:, 1], wide[:, 2], cfg))
    assert unchecked.dtype == np.float32 and np.abs(unchecked).max() == 1.0


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda cfg: from_physical(0.0, 0.0, 50.0, None), TypeError, "'cfg' = None"),
        (lambda cfg: from_physical(np.nan, 0.0, 50.0, cfg), ValueError, "'accel' = nan"),
        (lambda cfg: from_physical(0.0, [0.0, np.inf], 50.0, cfg), ValueError, "'omega'"),
        (lambda cfg: from_physical(0.0, 0.0, "far", cfg), ValueError, "'radius_m' = 'far'"),
        (lambda cfg: to_physical(np.array([[np.nan, 0.0, 0.0]]), cfg), ValueError, "'actions'"),
        (lambda cfg: to_physical(np.zeros((1, 3)), {}), TypeError, "'cfg' = {}"),
        (lambda cfg: to_physical(np.array([[2.0, 0.0, 0.0]]), cfg), ValueError, "'actions' = array([[2., 0., 0.]])"),
        (lambda cfg: to_physical(np.zeros(2), cfg), ValueError, "'actions shape' = (2,)"),
        (lambda cfg: from_physical([1.0, 2.0], [0.0, 0.0], [50.0, 60.0, 70.0], cfg), ValueError, "'radius_m': (3,)"),
    ],
)
def test_action_mapping_refuses_what_it_cannot_map(call, error, message):
    """A NaN clipped into the box would reach step() far from the code that made it."""
    with pytest.raises(error, match=re.escape(message) + ".*allowed"):
        call(darrms_env.DarrmsConfig())


def _two_agents(distance: float, radius: float, noise: float = 0.0):
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0, pos_noise_std=noise, vel_noise_std=noise)
    starts = np.array([[0.0, 0.0, 0.0, 0.0], [distance, 0.0, 0.0, np.pi / 2]])
    env.reset(seed=0, options={"starts": starts, "goals": [[0.0, 500.0], [distance, 500.0]]})
    action = from_physical(0.0, 0.0, radius, env.config)
    obs, _, _, _, infos = env.step({"coop_0": action, "coop_1": from_physical(0.0, 0.0, 10.0, env.config)})
    return obs["coop_0"], infos["coop_0"]


def test_radius_really_limits_perception():
    """Just outside r_att: absent from the observation and from perception_bytes; just inside: present."""
    outside_obs, outside = _two_agents(60.5, 60.0)
    inside_obs, inside = _two_agents(59.5, 60.0)
    assert not decode(outside_obs).present.any()
    assert outside["num_attended"] == 0 and (outside["neighbor_ids"] == -1).all()
    assert np.count_nonzero(outside_obs[darrms_env.EGO_DIM :]) == 0
    view = decode(inside_obs)
    assert view.present[0] and inside["num_attended"] == 1 and inside["neighbor_ids"][0] == 1
    assert view.distance[0] == pytest.approx(59.5, abs=1e-3)
    assert inside["perception_bytes"] - outside["perception_bytes"] == darrms_env.SLOT_DIM * 4
    assert outside["perception_bytes"] == darrms_env.EGO_DIM * 4


def test_sensor_range_caps_attention():
    obs, info = _two_agents(149.0, 150.0)
    assert info["num_attended"] == 1
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0, r_obs=100.0, r_max=100.0)
    env.reset(seed=0, options={"starts": [[0, 0], [120, 0]], "goals": [[0, 500], [120, 500]]})
    _, _, _, _, infos = env.step({a: np.ones(3, np.float32) for a in env.agents})
    assert infos["coop_0"]["num_attended"] == 0


def test_neighbours_are_in_ego_frame_nearest_first_with_noise():
    env = darrms_env.parallel_env(n_coop=3, n_noncoop=1, pos_noise_std=0.0, vel_noise_std=0.0)
    starts = [[0, 0, 5, np.pi / 2], [0, 30, 0, 0], [-10, 0, 0, 0], [0, -60, 8, np.pi / 2]]
    env.reset(seed=0, options={"starts": starts, "goals": [[0, 900], [900, 0], [-900, 0], [0, 900]]})
    obs, _ = env.reset(seed=0, options={"starts": starts, "goals": [[0, 900], [900, 0], [-900, 0], [0, 900]]})
    v = decode(obs["coop_0"])
    # Heading +y: ego x is world +y, ego y is world -x.
    np.testing.assert_allclose(v.rel_pos[0], [0, 10], atol=1e-5)  # coop_2 at world (-10, 0): to the left
    np.testing.assert_allclose(v.rel_pos[1], [30, 0], atol=1e-5)
    np.testing.assert_allclose(v.rel_pos[2], [-60, 0], atol=1e-5)
    np.testing.assert_allclose(v.rel_vel[2], [3, 0], atol=1e-5)  # noncoop closing from behind
    assert v.noncoop.tolist() == [False, False, True]
    np.testing.assert_allclose(v.goal_distance, 500, atol=1e-3)  # 900 m away, clipped at goal_clip_m
    np.testing.assert_allclose(v.goal_bearing, 0.0, atol=1e-6)
    noisy = darrms_env.parallel_env(n_coop=3, n_noncoop=1)
    obs_n, _ = noisy.reset(seed=0, options={"starts": starts, "goals": [[0, 900], [900, 0], [-900, 0], [0, 900]]})
    err = decode(obs_n["coop_0"]).rel_pos - v.rel_pos
    assert 0 < np.abs(err).max() < 5 * noisy.config.pos_noise_std


def test_goal_reached_terminates_and_removes_the_agent():
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0)
    env.reset(seed=0, options={"starts": [[0, 0, 10, 0], [0, 50, 0, 0]], "goals": [[2.5, 0], [500, 50]]})
    obs, rew, term, trunc, infos = env.step({a: ZERO for a in env.agents})
    assert term == {"coop_0": True, "coop_1": False} and infos["coop_0"]["reached_goal"] == 1
    assert rew["coop_0"] > env.config.goal_bonus * 0.9
    assert env.agents == ["coop_1"]
    obs, *_ = env.step({"coop_1": ZERO})
    assert list(obs) == ["coop_1"]


@pytest.mark.parametrize("mode", ["terminate", "count"])
def test_collisions_terminate_both_or_are_only_counted(mode):
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0, collision_mode=mode)
    # Head-on at 12 m/s each, 5 m apart: a discrete check might miss it, the swept one must not.
    env.reset(seed=0, options={"starts": [[0, 0, 12, 0], [5, 0, 12, np.pi]], "goals": [[500, 0], [-500, 0]]})
    _, rew, term, _, infos = env.step({a: ZERO for a in env.agents})
    assert infos["coop_0"]["collided"] == 1 and infos["coop_1"]["collided"] == 1
    assert infos["coop_0"]["min_separation"] < env.config.collision_distance
    assert env.collisions == 1
    assert rew["coop_0"] < -env.config.collision_penalty * 0.9
    if mode == "terminate":
        assert all(term.values()) and env.agents == []
    else:
        assert not any(term.values()) and len(env.agents) == 2


def test_collisions_are_attributed_two_noncoop_agents_apart_from_the_team():
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=2, noncoop_speed=12.0)
    starts = [[0, 300, 0, 0], [0, 0, 12, 0], [5, 0, 12, np.pi]]  # the two scripted agents meet head-on
    env.reset(seed=0, options={"starts": starts, "goals": [[0, 900], [500, 0], [-500, 0]]})
    env.step({a: ZERO for a in env.agents})
    assert env.noncoop_collisions == 1 and env.collisions == 0  # no cooperative agent was involved
    assert env.agents == ["coop_0"]


def test_truncation_at_max_steps():
    env = darrms_env.parallel_env(max_steps=3)
    env.reset(seed=0)
    for _ in range(2):
        _, _, _, trunc, _ = env.step({a: ZERO for a in env.agents})
        assert not any(trunc.values())
    _, _, _, trunc, _ = env.step({a: ZERO for a in env.agents})
    assert all(trunc.values()) and env.agents == []
    assert env.step({}) == ({}, {}, {}, {}, {})  # what SuperSuit's black_death does at the end
    assert env.step({"coop_0": ZERO}) == ({}, {}, {}, {}, {})  # a departed agent's action: ignored
    assert env.ignored_agents == ("coop_0",)


def test_attention_cost_grows_with_radius():
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0)
    layout = {"starts": [[0, 0], [0, 300]], "goals": [[300, 0], [300, 300]]}
    env.reset(seed=0, options=layout)
    _, rew, *_ = env.step({"coop_0": np.array([0, 0, -1.0]), "coop_1": np.array([0, 0, 1.0])})
    assert rew["coop_0"] - rew["coop_1"] == pytest.approx(env.config.attention_cost * (1 - (10 / 150) ** 2))


def test_scripted_noncoop_drives_to_its_goal_and_is_seen():
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1)
    env.reset(seed=0, options={"starts": [[0, 0], [0, 100]], "goals": [[0, -300], [200, 100]]})
    assert env.possible_agents == ["coop_0"]
    for _ in range(60):
        _, _, _, _, infos = env.step({"coop_0": from_physical(0.0, 0.0, 150.0, env.config)})
    world = env.world_state
    assert world["states"][1, 2] == pytest.approx(env.config.noncoop_speed, abs=0.1)
    assert world["states"][1, 0] > 40
    assert infos["coop_0"]["neighbor_ids"][0] == 1


def test_external_noncoop_agents_act():
    env = darrms_env.parallel_env(noncoop_behavior="external")
    obs, _ = env.reset(seed=0)
    assert "noncoop_0" in obs and env.observation_space("noncoop_0") == env.observation_space("coop_0")
    _, _, _, _, infos = env.step({a: ZERO for a in env.agents})
    assert infos["noncoop_0"]["is_noncoop"] == 1


def test_observation_table_is_generated_from_the_space():
    cfg = darrms_env.DarrmsConfig()
    table = observation_table(cfg)
    space = darrms_env.parallel_env().observation_space("coop_0")
    assert f"Total size {space.shape[0]}" in table
    assert f"| 6 | attention_radius | {cfg.r_min:g} | {cfg.r_max:g} |" in table


def test_decode_refuses_a_wrong_length():
    with pytest.raises(ValueError, match=r"'observation last dimension' = 9 is not allowed; allowed: 8 \+ 7 \* K"):
        decode(np.zeros(9))


def test_unknown_agent_space_lookup_and_bad_render_mode():
    env = darrms_env.parallel_env()
    with pytest.raises(ValueError, match=r"'observation_space\(agent\)' = 'noncoop_0'.*one of \['coop_0'"):
        env.observation_space("noncoop_0")
    with pytest.raises(ValueError, match=r"'render_mode' = 'video' is not allowed; allowed: None or one of"):
        darrms_env.parallel_env(render_mode="video")
    with pytest.raises(ValueError, match=r"'n_coop' = 0 .*no agent would take actions.*\['external'\]"):
        darrms_env.parallel_env(n_coop=0, n_noncoop=2)


@pytest.mark.parametrize("n", [16, 64, 100, 256])
def test_large_worlds_step_with_the_same_rules(n):
    """The KD-tree path (64+ agents) must agree with the dense path's semantics."""
    env = darrms_env.parallel_env(
        n_coop=n - 1,
        scenario="random",
        arena_half_size=150 * np.sqrt(n / 4),
        density_reference_agents=None,
        collision_mode="count",
    )
    obs, infos = env.reset(seed=3)
    for _ in range(5):
        obs, _, _, _, infos = env.step({a: np.array([1.0, 0.0, 1.0]) for a in env.agents})
    k = env.config.k_slots
    world = env.world_state["states"]
    for a in list(env.agents)[:20]:
        ids = infos[a]["neighbor_ids"]
        me = infos[a]["agent_id"]
        d_true = np.linalg.norm(world[:, :2] - world[me, :2], axis=1)
        d_true[me] = np.inf
        expect = np.flatnonzero(d_true <= 150.0)
        expect = expect[np.argsort(d_true[expect], kind="stable")][:k]
        assert sorted(ids[ids >= 0].tolist()) == sorted(expect.tolist())
        assert infos[a]["min_separation"] == pytest.approx(d_true.min(), rel=0.2)


def test_erratic_with_several_noncoop_agents_survives_one_finishing():
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=2, noncoop_behavior="erratic")
    starts = [[0, 0], [100, 100], [-100, -100]]
    goals = [[0, 300], [101, 100], [-400, -100]]  # noncoop_0 is at its goal after a step
    env.reset(seed=0, options={"starts": starts, "goals": goals})
    for _ in range(30):
        env.step({"coop_0": ZERO})
    assert not env.world_state["alive"][1] and env.world_state["alive"][2]


def test_count_mode_counts_a_lasting_contact_once():
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0, collision_mode="count")
    # Creep together, touch, then brake to rest in contact.
    env.reset(seed=0, options={"starts": [[0, 0, 3, 0], [4.5, 0, 3, np.pi]], "goals": [[500, 0], [-500, 0]]})
    for _ in range(10):
        _, _, _, _, infos = env.step({a: np.array([-1.0, 0, 0]) for a in env.agents})
    assert infos["coop_0"]["collided"] == 1  # still in contact
    assert env.collisions == 1


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"seed": -1}, "'seed' = -1 is not allowed; allowed: an integer >= 0"),
        ({"seed": 1.5}, "'seed' = 1.5"),
        ({"seed": 0, "options": [1, 2]}, r"'options' = \[1, 2\] is not allowed; allowed: a dict"),
        ({"seed": "42"}, "'seed' = '42' is not allowed; allowed: an integer >= 0"),
        ({"seed": []}, r"'seed' = \[\] is not allowed"),
        ({"seed": True}, "'seed' = True is not allowed"),
        ({"seed": [1, 2, 3]}, r"'seed' = \[1, 2, 3\] is not allowed"),
        ({"seed": 0, "options": 7}, "'options' = 7 is not allowed; allowed: a dict"),
        ({"seed": 0, "options": "starts"}, "'options' = 'starts' is not allowed; allowed: a dict"),
    ],
)
def test_bad_reset_arguments_raise(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        darrms_env.parallel_env().reset(**kwargs)


def test_step_before_reset_says_so():
    with pytest.raises(RuntimeError, match="before reset"):
        darrms_env.parallel_env().step({})


def test_numpy_integer_seeds_are_plain_seeds():
    env = darrms_env.parallel_env()
    for seed in (np.int64(3), np.uint8(3)):
        for got, want in zip(env.reset(seed=seed), env.reset(seed=3), strict=True):
            _assert_same(got, want)


_CORNERS = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 50.0], [50.0, 50.0]])


@pytest.mark.parametrize("scale", [1e152, 1e298])
def test_starts_beyond_the_world_extent_are_refused(scale):
    with pytest.raises(ValueError, match=r"options\['starts'\]\".*within the world extent \[-1e\+06, 1e\+06\] m"):
        darrms_env.parallel_env().reset(seed=0, options={"starts": _CORNERS * scale, "goals": _CORNERS})
    with pytest.raises(ValueError, match=r"options\['goals'\]\".*within the world extent"):
        darrms_env.parallel_env().reset(seed=0, options={"starts": _CORNERS, "goals": _CORNERS * scale})


def test_a_layout_at_the_world_extent_stays_finite_and_in_space():
    from darrms_env.scenarios.base import WORLD_EXTENT_M

    env = darrms_env.parallel_env()
    starts = WORLD_EXTENT_M - _CORNERS * 100
    obs, _ = env.reset(seed=0, options={"starts": starts, "goals": -starts})
    for _ in range(5):
        obs, rewards, *_ = env.step({a: np.ones(3) for a in env.agents})
        assert all(np.isfinite(r) for r in rewards.values())
        assert all(env.observation_space(a).contains(o) for a, o in obs.items())


def test_generated_layouts_beyond_the_world_extent_are_refused():
    class Far:
        def layout(self, cfg, rng):
            xy = _CORNERS * 1e200
            return np.column_stack([xy, np.zeros((4, 2))]), xy

        def view_extent(self, cfg):
            return 1.0

    darrms_env.register_scenario("far_away", Far())
    try:
        with pytest.raises(ValueError, match="scenario 'far_away' 'starts'.*within the world extent"):
            darrms_env.parallel_env(scenario="far_away").reset(seed=0)
    finally:
        darrms_env.unregister_scenario("far_away")


@pytest.mark.parametrize(
    ("starts", "fragment"),
    [
        (_CORNERS + 1j, "a real numeric array"),
        (_CORNERS.astype(str), "a real numeric array"),
        (np.ma.masked_array(_CORNERS, mask=np.eye(4, 2, dtype=bool)), "without masked entries"),
    ],
)
def test_starts_are_never_silently_converted(starts, fragment):
    with pytest.raises(ValueError, match=rf"(?s)options\['starts'\]\".*{fragment}"):
        darrms_env.parallel_env().reset(seed=0, options={"starts": starts, "goals": _CORNERS + 100})


@pytest.mark.parametrize(
    ("action", "fragment"),
    [
        ([0, [1, 2], 0], "a numeric array of shape"),
        (np.ma.masked_array([0.0, 0, 0], mask=[1, 0, 0]), "without masked entries"),
        ("0", "numbers, not text"),
    ],
)
def test_malformed_actions_name_the_agent(action, fragment):
    env = darrms_env.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"actions\['coop_1'\]\".*{fragment}"):
        env.step({"coop_0": ZERO, "coop_1": action, "coop_2": ZERO})


def test_an_unmasked_masked_array_is_an_ordinary_action():
    env, twin = darrms_env.parallel_env(), darrms_env.parallel_env()
    env.reset(seed=0), twin.reset(seed=0)
    got = env.step({a: np.ma.masked_array(ZERO) for a in env.agents})
    for part, want in zip(got, twin.step(dict.fromkeys(env.agents, ZERO)), strict=True):
        _assert_same(part, want)


# --------------------------------------------------------------------------
# fuzz: every outcome is a clear refusal naming the argument, or a sound step (issue 11)
# --------------------------------------------------------------------------
_FLOATS = st.one_of(
    st.floats(-2e3, 2e3), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e154, -1e300, 2e6])
)
_ODD = st.one_of(st.none(), st.booleans(), st.text(max_size=3), st.complex_numbers(), st.just([]), st.just([1, [2]]))


def _arrays(rows: int, cols: tuple[int, ...]):
    shaped = st.sampled_from(cols).flatmap(
        lambda c: st.lists(st.lists(_FLOATS, min_size=c, max_size=c), min_size=rows, max_size=rows)
    )
    return st.one_of(shaped.map(np.array), shaped, _ODD, st.lists(_FLOATS, max_size=5))


_SEEDS = st.one_of(st.none(), st.integers(-3, 2**70), st.integers(0, 2**31).map(np.int64), _ODD, st.floats())
_OPTIONS = st.one_of(
    st.none(),
    st.floats(0.5, 1e300).map(lambda k: {"starts": _CORNERS * k, "goals": -_CORNERS * k}),
    _ODD,
    st.integers(),
    st.fixed_dictionaries({"starts": _arrays(4, (2, 4)), "goals": _arrays(4, (2,))}),
    st.fixed_dictionaries({}, optional={"starts": _arrays(4, (2,)), "goals": _arrays(4, (2,))}),
)
_ACTION = st.one_of(st.lists(_FLOATS, min_size=3, max_size=3).map(np.array), _arrays(1, (3,)), _ODD)


def _clear_refusal(exc: Exception, argument: str) -> None:
    assert isinstance(exc, (ValueError, TypeError)), repr(exc)
    assert argument in str(exc) and "is not allowed; allowed:" in str(exc), str(exc)


def _assert_sound(env, obs, rewards=None):
    for a, o in obs.items():
        assert np.isfinite(o).all() and env.observation_space(a).contains(o), (a, o)
    assert all(np.isfinite(r) for r in (rewards or {}).values())


@settings(max_examples=300, deadline=None)
@given(seed=_SEEDS, options=_OPTIONS, actions=st.lists(st.lists(_ACTION, min_size=3, max_size=3), max_size=3))
def test_fuzzed_reset_and_step_refuse_clearly_or_step_soundly(seed, options, actions):
    env = darrms_env.parallel_env()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, _ = env.reset(seed=seed, options=options)
    except Exception as exc:  # noqa: BLE001 - the assertion says what is allowed
        _clear_refusal(exc, "seed" if "seed" in str(exc) else "options")
        return
    _assert_sound(env, obs)
    for row in actions:
        if not env.agents:
            break
        try:
            obs, rewards, *_ = env.step(dict(zip(env.agents, row, strict=False)))  # a short row: missing agents
        except Exception as exc:  # noqa: BLE001
            _clear_refusal(exc, "actions")
            continue
        _assert_sound(env, obs, rewards)


def test_goal_is_a_clipped_distance_and_a_bearing_that_normalising_keeps():
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=0, goal_clip_m=400.0)
    obs, _ = env.reset(seed=0, options={"starts": [[0, 0, 0, 0]], "goals": [[0, 300]]})
    v = decode(obs["coop_0"])
    np.testing.assert_allclose(v.goal_distance, 300, atol=1e-3)
    np.testing.assert_allclose(v.goal_bearing, np.pi / 2, atol=1e-6)  # heading +x, goal at +y: to the left
    space = env.observation_space("coop_0")
    scaled = (obs["coop_0"] - space.low) / (space.high - space.low)  # what a normalising wrapper computes
    assert 0.7 < scaled[3] < 0.8 and scaled[5] == 1.0
