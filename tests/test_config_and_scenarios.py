"""Config validation, the seeded scenarios, and the registries behind the config's choices."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import darrms_env
from darrms_env import DarrmsConfig, parameter_table


def generate(cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return darrms_env.get_scenario(cfg.scenario).layout(cfg, rng)


@pytest.mark.parametrize(
    ("name", "value", "fragment"),
    [
        ("dt", 0.0, "'dt' = 0.0"),
        ("v_max", float("nan"), "'v_max' = nan"),
        ("r_min", 200.0, "'r_min'"),
        ("r_max", 300.0, "r_max <= r_obs"),
        ("n_coop", 2.5, "an integer"),
        ("scenario", "grid", "one of ['circle_crossing', 'random', 'symmetric']"),
        ("noncoop_behavior", "evil", "'noncoop_behavior' = 'evil'"),
        ("k_neighbors", -1, "'k_neighbors'"),
        ("baseline_radius", -5.0, "'baseline_radius'"),
        ("n_coop", 300, "'n_coop' = 300"),
    ],
)
def test_out_of_range_config_names_parameter_value_and_range(name, value, fragment):
    with pytest.raises(ValueError, match="allowed") as err:
        DarrmsConfig(**{name: value})
    assert fragment in str(err.value)


def test_unknown_parameter_is_rejected_by_the_env():
    with pytest.raises(ValueError, match="unknown DarrmsConfig parameter.*'vmax'"):
        darrms_env.parallel_env(vmax=3)


def test_too_many_agents_in_total():
    with pytest.raises(ValueError, match="at most 256"):
        DarrmsConfig(n_coop=200, n_noncoop=100)


def test_parameter_table_lists_every_field_with_unit():
    rows = parameter_table()
    names = [r["name"] for r in rows]
    assert names == [f for f in DarrmsConfig.__dataclass_fields__]
    assert all(r["unit"] and r["meaning"] for r in rows)
    assert {r["name"]: r["default"] for r in rows}["v_max"] == "12.0"


@pytest.mark.parametrize("scenario", ["circle_crossing", "random", "symmetric"])
def test_scenarios_are_seeded_and_spaced(scenario):
    cfg = DarrmsConfig(scenario=scenario, n_coop=5, n_noncoop=1)
    a = generate(cfg, np.random.default_rng(7))
    b = generate(cfg, np.random.default_rng(7))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    starts, goals = a
    assert starts.shape == (6, 4) and goals.shape == (6, 2)
    d = np.linalg.norm(starts[:, None, :2] - starts[None, :, :2], axis=-1)
    assert d[np.triu_indices(6, 1)].min() >= cfg.min_start_separation - 1e-9
    # Every agent starts facing its goal.
    to_goal = np.arctan2(goals[:, 1] - starts[:, 1], goals[:, 0] - starts[:, 0])
    np.testing.assert_allclose(np.cos(to_goal - starts[:, 3]), 1.0, atol=1e-12)


def test_circle_crossing_goals_are_near_antipodes_and_seed_changes_layout():
    cfg = DarrmsConfig()
    s1, g1 = generate(cfg, np.random.default_rng(1))
    s2, _ = generate(cfg, np.random.default_rng(2))
    assert not np.allclose(s1, s2)
    assert np.allclose(np.linalg.norm(s1[:, :2], axis=1), cfg.scenario_radius)
    assert (np.linalg.norm(g1 + s1[:, :2], axis=1) <= cfg.goal_jitter + 1e-9).all()


def test_symmetric_is_the_papers_square_with_noncoop_top_left():
    starts, goals = generate(DarrmsConfig(scenario="symmetric"), np.random.default_rng(0))
    r = DarrmsConfig().scenario_radius
    np.testing.assert_allclose(starts[3, :2], [-r, r], atol=1e-9)  # noncoop_0 is the 4th agent
    np.testing.assert_allclose(np.abs(starts[:, :2]), r, atol=1e-9)
    np.testing.assert_allclose(goals, -starts[:, :2], atol=1e-9)


FIXED = {"density_reference_agents": None}
"""Layout sizes as given, not grown with the team: how a crowded layout is built on purpose."""


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"scenario": "circle_crossing", "n_coop": 60, "n_noncoop": 0, **FIXED}, "'scenario_radius' = 150.0.*at least"),
        ({"scenario": "random", "n_coop": 250, "n_noncoop": 0, "arena_half_size": 50.0, **FIXED}, "= 250 .*at most"),
        ({"scenario": "random", "min_start_goal_distance": 1000.0}, "'min_start_goal_distance'.*diagonal"),
        ({"scenario": "symmetric", "n_coop": 40, "scenario_radius": 10.0}, "'scenario_radius' = 10.0.*raise"),
    ],
)
def test_impossible_layouts_fail_fast_with_a_clear_message(kwargs, fragment):
    env = darrms_env.parallel_env(**kwargs)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=fragment):
        env.reset(seed=0)
    assert time.perf_counter() - t0 < 5.0  # generous: it must not hang, not be fast


def test_crowded_random_layout_gives_up_after_bounded_draws():
    # Below the packing bound but too crowded for rejection sampling.
    env = darrms_env.parallel_env(scenario="random", n_coop=120, n_noncoop=0, arena_half_size=110.0, **FIXED)
    with pytest.raises(ValueError, match="too crowded|at most"):
        env.reset(seed=0)


def test_user_layout_through_reset_options():
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=1)
    starts = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 50.0]])
    goals = np.array([[100.0, 0.0], [-50.0, 0.0], [0.0, -50.0]])
    _, infos = env.reset(seed=0, options={"starts": starts, "goals": goals})
    assert infos["coop_1"]["x"] == 50.0 and infos["coop_1"]["goal_x"] == -50.0
    assert math.isclose(infos["coop_1"]["theta"], math.pi)
    full = np.column_stack([starts, [3.0, 4.0, 5.0], [0.1, 0.2, 0.3]])
    _, infos = env.reset(options={"starts": full, "goals": goals})
    assert infos["coop_0"]["v"] == 3.0 and infos["coop_0"]["theta"] == 0.1


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        ({"starts": np.zeros((2, 2)), "goals": np.zeros((3, 2))}, r"options\['starts'\] shape\" = \(2, 2\)"),
        ({"starts": np.zeros((3, 2)), "goals": np.zeros((2, 2))}, r"options\['goals'\] shape\" = \(2, 2\)"),
        ({"starts": np.zeros((3, 2))}, "both 'starts' and 'goals'"),
        ({"starts": [[0, 0], [1, 0], [50, 50]], "goals": np.zeros((3, 2))}, "would collide"),
        ({"starts": [[0, 0], [10, 0], [np.nan, 50]], "goals": np.zeros((3, 2))}, "finite"),
        ({"starts": [[0, 0], [10, 0, 1, 0], [0, 50]], "goals": np.zeros((3, 2))}, "rows are all of one length"),
        ({"starts": None, "goals": None}, "allowed: a real numeric array$"),
        ({"starts": [[0, 0, 13, 0], [10, 0, 1, 0], [0, 50, 1, 0]], "goals": np.zeros((3, 2))}, "v_max = 12.0"),
    ],
)
def test_bad_user_layouts_are_rejected(options, fragment):
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=1)
    with pytest.raises(ValueError, match=fragment):
        env.reset(seed=0, options=options)


class Line:
    """A user scenario: every agent on the x axis, driving up to y = 200."""

    def layout(self, cfg, rng):
        x = 30.0 * np.arange(cfg.n_agents) + rng.uniform(0, 1)
        starts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x), np.full_like(x, np.pi / 2)])
        return starts, np.column_stack([x, np.full_like(x, 200.0)])

    def view_extent(self, cfg):
        return 250.0


class Parked:
    """A user behaviour: scripted, brakes to a stop and stays there."""

    scripted = True

    def __init__(self, cfg, rng):
        self.brake = cfg.a_min

    def controls(self, which, states, goals, step, coop_states):
        return np.column_stack([np.full(len(which), self.brake), np.zeros(len(which))])


class Remote:
    """A user behaviour whose agents take actions (not scripted)."""

    scripted = False

    def controls(self, which, states, goals, step, coop_states):
        raise AssertionError("never called")


@pytest.fixture
def user_extensions():
    darrms_env.register_scenario("line", Line())
    darrms_env.register_noncoop_behavior("parked", Parked)
    darrms_env.register_noncoop_behavior("remote", Remote)
    try:
        yield
    finally:  # leave the registries as found: the README's tables read them
        darrms_env.unregister_scenario("line")
        darrms_env.unregister_noncoop_behavior("parked")
        darrms_env.unregister_noncoop_behavior("remote")


def test_built_in_names_come_from_the_registries():
    assert darrms_env.scenario_names() == ("circle_crossing", "random", "symmetric") == darrms_env.SCENARIOS
    assert (
        darrms_env.noncoop_behavior_names()
        == ("straight", "erratic", "pursuit", "external")
        == darrms_env.NONCOOP_BEHAVIORS
    )
    assert darrms_env.noncoop_behavior_names(scripted_only=True) == ("straight", "erratic", "pursuit")
    allowed = {r["name"]: r["allowed"] for r in parameter_table()}
    assert allowed["scenario"] == "circle_crossing, random, symmetric"
    assert allowed["noncoop_behavior"] == "straight, erratic, pursuit, external"


def test_a_user_scenario_and_behaviour_become_valid_choices_and_run(user_extensions):
    assert "line" in darrms_env.scenario_names() and "line" in darrms_env.SCENARIOS
    assert darrms_env.noncoop_behavior_names(scripted_only=True) == ("straight", "erratic", "pursuit", "parked")
    assert "line" in {r["name"]: r["allowed"] for r in parameter_table()}["scenario"]
    env = darrms_env.parallel_env(scenario="line", noncoop_behavior="parked", start_speed=0.0, render_mode="rgb_array")
    _, infos = env.reset(seed=1)
    assert infos["coop_1"]["y"] == 0.0 and infos["coop_1"]["goal_y"] == 200.0
    for _ in range(100):
        env.step({a: np.array([1.0, 0.0, 0.0]) for a in env.agents})
    world = env.world_state["states"]
    assert (world[:3, darrms_env.Y] > 50).all()  # the cooperative agents drove
    assert world[3, darrms_env.Y] == 0.0 and world[3, darrms_env.V] == 0.0  # the parked one did not
    assert env.render().shape == (env.config.render_size,) * 2 + (3,)
    env.close()


class Broken(Line):
    """A user scenario whose layout is unusable in the ways a user layout is refused."""

    def __init__(self, damage):
        self.damage = damage

    def layout(self, cfg, rng):
        starts, goals = super().layout(cfg, rng)
        return self.damage(starts), goals


@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        (lambda s: np.where(np.arange(s.size).reshape(s.shape) == 0, np.nan, s), "finite numbers"),
        (lambda s: s[:, :3], "shape.* = \\(4, 3\\)"),
        (lambda s: np.vstack([s[:1], s[:1] + 0.1, s[2:]]), "collision_distance"),
        (lambda s: np.column_stack([s[:, :2], np.full(len(s), 99.0), s[:, 3]]), "v_max"),
    ],
)
def test_a_registered_scenario_gets_a_user_layouts_checks(damage, fragment):
    """A NaN start used to reach the observations and rewards; now reset names the scenario."""
    darrms_env.register_scenario("broken", Broken(damage), replace=True)
    try:
        env = darrms_env.parallel_env(scenario="broken")
        with pytest.raises(ValueError, match=f"(?s)scenario 'broken' 'starts'.*{fragment}"):
            env.reset(seed=0)
    finally:
        darrms_env.unregister_scenario("broken")


def test_a_user_behaviour_that_is_not_scripted_acts(user_extensions):
    env = darrms_env.parallel_env(noncoop_behavior="remote")
    assert "remote" not in darrms_env.noncoop_behavior_names(scripted_only=True)
    assert env.possible_agents[-1] == "noncoop_0"
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.zeros(3) for a in env.agents})
    assert infos["noncoop_0"]["is_noncoop"] == 1


def test_registries_refuse_bad_entries_and_unknown_names():
    with pytest.raises(ValueError, match=r"'scenario' = 'grid' is not allowed; allowed: one of \['circle_crossing'"):
        darrms_env.get_scenario("grid")
    with pytest.raises(ValueError, match="'noncoop_behavior' = 'evil'"):
        darrms_env.get_noncoop_behavior("evil")
    with pytest.raises(ValueError, match="'scenario name' = 'random'.*not yet registered"):
        darrms_env.register_scenario("random", Line())
    with pytest.raises(ValueError, match="'scenario name' = 'my layout'.*identifier"):
        darrms_env.register_scenario("my layout", Line())
    with pytest.raises(TypeError, match=r"missing \['view_extent'\]"):
        darrms_env.register_scenario("half", type("Half", (), {"layout": Line.layout})())
    with pytest.raises(TypeError, match=r"missing \['scripted'\]"):
        darrms_env.register_noncoop_behavior("unmarked", type("Unmarked", (), {"controls": Parked.controls}))
    with pytest.raises(ValueError, match="'noncoop_behavior name' = 'nope'"):
        darrms_env.unregister_noncoop_behavior("nope")
    assert darrms_env.scenario_names() == ("circle_crossing", "random", "symmetric")


# --- issue 11: no silent conversions, no holes (items 5 and 6) -----------------------------------
def _param_sets():
    from benchmarks.settings import SECTIONS
    from darrms_env.checks import ParamSet

    return [cls for cls in SECTIONS.values() if issubclass(cls, ParamSet)]


@pytest.mark.parametrize("cls", _param_sets(), ids=lambda c: c.__name__)
def test_every_real_field_given_as_a_fraction_is_stored_as_a_float(cls):
    import dataclasses
    from fractions import Fraction

    reals = [f for f in dataclasses.fields(cls) if f.metadata.get("kind") == "real" and f.default is not None]
    assert reals
    for f in reals:
        built = cls(**{f.name: Fraction(f.default).limit_denominator(10**6)})
        assert type(getattr(built, f.name)) is float, f.name


def test_fractions_reach_the_dynamics_and_noise_as_floats():
    from fractions import Fraction

    fields = {
        "dt": Fraction(1, 10),
        "v_max": Fraction(12),
        "a_min": Fraction(-5),
        "a_max": Fraction(3),
        "vel_noise_std": Fraction(1, 2),
        "scenario_radius": Fraction(150),
    }
    env = darrms_env.parallel_env(**fields)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, rewards, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    for a, o in obs.items():
        assert o.dtype == np.float32 and np.all(np.isfinite(o)) and env.observation_space(a).contains(o)
    assert all(isinstance(r, float) for r in rewards.values())
    assert env.world_state["states"].dtype == np.float64


def test_a_choice_given_as_a_one_element_array_is_refused_by_name():
    with pytest.raises(ValueError, match=r"'scenario' = array\(\['random'\]"):
        DarrmsConfig(scenario=np.array(["random"]))


def test_config_must_be_a_darrms_config():
    with pytest.raises(TypeError, match="'DarrmsConfig' = .* allowed: a DarrmsConfig or None"):
        darrms_env.parallel_env(config={"dt": 0.1})


def test_max_cycles_is_max_steps_and_giving_both_is_refused():
    assert darrms_env.make_config(max_cycles=50).max_steps == 50
    with pytest.raises(ValueError, match="'max_cycles' = 50 .* not both"):
        darrms_env.make_config(max_cycles=50, max_steps=60)


def test_env_refuses_max_cycles_and_max_steps_together():
    with pytest.raises(ValueError, match="not both"):
        darrms_env.parallel_env(max_cycles=5, max_steps=6)
    assert darrms_env.parallel_env(max_cycles=5).config.max_steps == 5
