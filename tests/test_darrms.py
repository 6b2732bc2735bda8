"""The team policies' decisions: information limits, radius behaviour, accounting, safety."""

from __future__ import annotations

import numpy as np
import pytest

import darrms_env
from policies.base import TeamPolicy
from policies.darrms import DarrmsParams, DarrmsPolicy, FixedRadiusPolicy
from policies.planning import PlannerConfig
from policies.registry import POLICIES, make_policy


def _radius_of(action: np.ndarray, cfg: darrms_env.DarrmsConfig) -> float:
    return float(darrms_env.to_physical(action[None], cfg)[0, 2])


def _episode(policy: TeamPolicy, env, options=None, seed: int = 0, steps: int = 10_000):
    obs, infos = env.reset(seed=seed, options=options)
    policy.reset(env.config, seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        live = env.agents
        actions = policy.act({a: obs[a] for a in live}, {a: infos[a] for a in live})
        trace.append(actions)
        obs, _, _, _, infos = env.step(actions)
    return trace


def test_every_registered_policy_is_a_team_policy():
    for name in POLICIES:
        assert isinstance(make_policy(name), TeamPolicy)
    with pytest.raises(ValueError, match="known policies"):
        make_policy("nope")


LAYOUT = {
    "starts": [[-150, 0], [150, 0], [0, -150], [400, 400]],
    "goals": [[150, 0], [-150, 0], [0, 150], [400, 900]],
}


@pytest.mark.slow
@pytest.mark.parametrize("k_neighbors", [None, 1])
@pytest.mark.parametrize("name", ["darrms", "fixed"])
def test_an_agent_outside_every_radius_changes_no_decision(name, k_neighbors):
    """Moving the non-cooperative agent around far away must leave every action unchanged, also when
    one slot leaves teammates out and the team tells each agent of them (``beyond_slots``)."""
    moved = {"starts": [*LAYOUT["starts"][:3], [-500, -420]], "goals": [*LAYOUT["goals"][:3], [-900, -420]]}
    env = darrms_env.parallel_env(k_neighbors=k_neighbors)
    a = _episode(make_policy(name), env, LAYOUT, steps=80)
    b = _episode(make_policy(name), env, moved, steps=80)
    assert len(a) == len(b) == 80
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for agent in x:
            np.testing.assert_array_equal(x[agent], y[agent])


def test_the_same_move_inside_a_radius_does_change_decisions():
    """Control for the test above: the policy does react to what it perceives."""
    near = {"starts": [*LAYOUT["starts"][:3], [-100, 10]], "goals": [*LAYOUT["goals"][:3], [500, 10]]}
    env = darrms_env.parallel_env()
    a = _episode(make_policy("darrms"), env, LAYOUT, steps=40)
    b = _episode(make_policy("darrms"), env, near, steps=40)
    assert any(not np.array_equal(x["coop_0"], y["coop_0"]) for x, y in zip(a, b, strict=True))


def test_fixed_radius_policy_always_attends_100_m():
    env = darrms_env.parallel_env()
    trace = _episode(make_policy("fixed"), env, steps=50)
    radii = {round(_radius_of(act, env.config), 3) for step in trace for act in step.values()}
    assert radii == {100.0}


def test_darrms_shrinks_the_radius_when_calm_and_plans_nothing():
    """Two agents far apart and driving apart: small radius, gamma_opt only, no solves."""
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=0)
    layout = {"starts": [[0, 0], [0, 200]], "goals": [[-300, 0], [300, 200]]}
    policy = DarrmsPolicy()
    trace = _episode(policy, env, layout, steps=60)
    final = _radius_of(trace[-1]["coop_0"], env.config)
    assert final < 0.5 * env.config.baseline_radius
    assert policy.accounting.solves == 0 and policy.accounting.interacting_agent_steps == 0


def test_darrms_grows_the_radius_and_plays_when_a_noncoop_closes_in():
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1)
    layout = {"starts": [[0, 0, 10, 0], [120, 3, 10, np.pi]], "goals": [[400, 0], [-400, 3]]}
    policy = DarrmsPolicy()
    trace = _episode(policy, env, layout, steps=30)
    radii = [_radius_of(step["coop_0"], env.config) for step in trace]
    calm = _episode(
        DarrmsPolicy(), env, {"starts": layout["starts"][:1] + [[0, 400, 10, 0]], "goals": layout["goals"]}, steps=30
    )
    calm_radii = [_radius_of(step["coop_0"], env.config) for step in calm]
    assert radii[-1] > calm_radii[-1] + 20  # risk raised the radius
    assert policy.accounting.solves > 0 and policy.accounting.interacting_agent_steps > 0
    assert policy.accounting.prediction_bytes > 0 and policy.accounting.planner_bytes > 0


def test_head_on_noncoop_is_avoided_without_collision():
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1)
    layout = {"starts": [[0, 0, 10, 0], [150, 1, 10, np.pi]], "goals": [[300, 0], [-300, 1]]}
    _episode(DarrmsPolicy(), env, layout)
    assert env.collisions == 0


@pytest.mark.slow
def test_failed_solves_fall_back_safely_and_are_counted(monkeypatch):
    """A planner that fails every solve never crashes the episode; each failure is counted."""
    params = DarrmsParams(planner=PlannerConfig(knot_dt_s=0.2, max_iter=1))
    policy = DarrmsPolicy(params)
    env = darrms_env.parallel_env()
    trace = _episode(policy, env, steps=200)
    assert len(trace) == 200 or not env.agents
    assert policy.accounting.fallbacks > 0
    assert policy.accounting.fallbacks <= policy.accounting.solves


def test_safety_check_overrides_counts_and_evades():
    """A threat too close for the plan's margins: the best evasive manoeuvre takes over and is counted."""
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1, pos_noise_std=0.0, vel_noise_std=0.0)
    layout = {"starts": [[0, 0, 12, 0], [20, 0, 10, np.pi]], "goals": [[300, 0], [-300, 0]]}
    policy = DarrmsPolicy()
    trace = _episode(policy, env, layout, steps=40)
    assert policy.accounting.safety_overrides >= 1
    omega = darrms_env.to_physical(trace[0]["coop_0"][None], env.config)[0, 1]
    assert abs(omega) == pytest.approx(env.config.omega_max, rel=1e-5)  # it swerves
    assert env.collisions == 0


def test_the_evasive_choice_answers_the_imminent_threat_first():
    """Later steps' clearance is credited: a brush 2 s ahead must not outweigh a neighbour closing now."""
    from policies.darrms.safety import SafetyCheck

    check = SafetyCheck(darrms_env.DarrmsConfig(), 2.0, 1.0)
    pose = np.array([0.0, 0.0, 10.0, 0.0])
    t = check.t[:, None]
    closing = np.hstack([np.full_like(t, 6.0), 6.0 - 4.0 * t])  # crossing from the left, 6 m ahead
    later = np.hstack([np.full_like(t, 12.0), -12.0 + 6.0 * t])  # comes up from the right, late
    others = np.stack([closing, later])
    paths = check.paths(pose, check.candidates)
    gaps = np.linalg.norm(paths[:, None] - others[None], axis=-1)  # (candidate, other, step)
    flat = int(np.argmax(gaps.min(axis=(1, 2))))
    chosen = check.evasive(pose, others)
    c = int(np.flatnonzero((check.candidates == chosen).all(axis=1))[0])
    assert c != flat
    early = gaps[:, 0, :8].min(axis=1)  # clearance from the closing one over the next 0.8 s
    assert early[flat] < darrms_env.DarrmsConfig().collision_distance < check.limit_m <= early[c]


def test_two_teammates_evading_each_other_choose_together():
    """Answering each other in turn, two teammates can mirror each other's swerve; chosen together, the
    pair takes the best joint clearance, at least as good as the turn-by-turn answer."""
    from policies.darrms.safety import SafetyCheck

    check = SafetyCheck(darrms_env.DarrmsConfig(), 2.0, 1.5)
    a, b = np.array([0.0, 0.0, 10.0, 0.0]), np.array([16.0, 1.0, 10.0, np.pi])
    none = np.zeros((0, check.steps, 2))
    ua, ub = check.joint(a, none, b, none)
    pa, pb = check.paths(a, ua[None])[0], check.paths(b, ub[None])[0]
    joint_gap = np.min(np.linalg.norm(pa - pb, axis=1) + check.urgency)
    first = check.evasive(a, check.paths(b, np.zeros((1, 2))))  # a answers b's straight line
    second = check.evasive(b, check.paths(a, first[None]))  # then b answers a's evasion
    turn_gap = np.min(
        np.linalg.norm(check.paths(a, first[None])[0] - check.paths(b, second[None])[0], axis=1) + check.urgency
    )
    assert joint_gap >= turn_gap
    assert np.min(np.linalg.norm(pa - pb, axis=1)) > darrms_env.DarrmsConfig().collision_distance


def test_teammates_evading_at_once_see_each_others_evasion():
    """A teammate that overrides after another avoids that one's evasive path, and both are re-answered."""
    env = darrms_env.parallel_env(n_coop=8, n_noncoop=2, max_steps=400)
    policy = make_policy("darrms")
    _episode(policy, env, seed=2)
    assert policy.accounting.safety_overrides > 0
    assert env.collisions == 0


def test_same_seed_same_decisions_and_counts():
    env = darrms_env.parallel_env(noncoop_behavior="erratic")
    p1, p2 = make_policy("darrms"), make_policy("darrms")
    a, b = _episode(p1, env, seed=4), _episode(p2, env, seed=4)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for agent in x:
            np.testing.assert_array_equal(x[agent], y[agent])
    assert p1.accounting.as_dict() == p2.accounting.as_dict()


def test_goal_seeking_ignores_everyone():
    env = darrms_env.parallel_env()
    policy = make_policy("goal_seeking")
    trace = _episode(policy, env, steps=20)
    assert {round(_radius_of(act, env.config), 3) for step in trace for act in step.values()} == {env.config.r_min}
    assert policy.accounting.solves == 0 and policy.accounting.data_bytes == policy.accounting.perception_bytes


def test_bad_params_are_rejected():
    with pytest.raises(ValueError, match="radius_mode"):
        DarrmsParams(radius_mode="huge")
    with pytest.raises(ValueError, match="replan_period"):
        DarrmsParams(replan_period=0)
    with pytest.raises(RuntimeError, match="before reset"):
        DarrmsPolicy().act({}, {})


def _coop_1_actions(a_start, steps: int = 30):
    """coop_1 (B) and coop_0 (A) both may see noncoop_0 (N); A and B never see each other."""
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=1)
    starts = [a_start, [0, -40, 8, np.pi / 2], [5, 0, 10, -np.pi / 2]]
    goals = [[a_start[0], a_start[1] + 400], [0, 400], [5, -400]]
    trace = _episode(DarrmsPolicy(), env, {"starts": starts, "goals": goals}, steps=steps)
    return [step["coop_1"] for step in trace]


def test_a_shared_noncoop_does_not_join_teammates_who_cannot_see_each_other():
    """Whether A attends N must not change B's decisions: nothing can pass from A to B."""
    sees_n = _coop_1_actions([0, 125, 8, np.pi / 2])  # A sees N (125 m away), never B (>= 150 m)
    blind = _coop_1_actions([400, 125, 8, np.pi / 2])  # A sees nobody
    for x, y in zip(sees_n, blind, strict=True):
        np.testing.assert_array_equal(x, y)


def _fail_every_solve(monkeypatch):
    from policies.planning import backends

    monkeypatch.setattr(backends, "status", lambda solver_stats: (False, "injected failure", 0))


def test_fallback_plans_are_flown(monkeypatch):
    """When every solve fails, agents fly the planner's fallback: braking and turning while the
    non-cooperative agent is near, goal seeking once it is clear."""
    _fail_every_solve(monkeypatch)
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1)
    layout = {"starts": [[0, 0, 10, 0], [150, 1, 10, np.pi]], "goals": [[300, 0], [-300, 1]]}
    policy = DarrmsPolicy()
    trace = _episode(policy, env, layout, steps=120)
    assert policy.accounting.fallbacks > 0 and policy.accounting.fallbacks == policy.accounting.solves
    accels = [darrms_env.to_physical(step["coop_0"][None], env.config)[0, 0] for step in trace]
    assert min(accels) < 0  # braking from the fallback as the two close in


@pytest.mark.parametrize("seed", [0, 1])
def test_when_every_solve_fails_the_team_still_arrives_without_collisions(monkeypatch, seed):
    """Issue 11 item 9: the fallback goal-seeks under the safety check instead of braking away for ever."""
    _fail_every_solve(monkeypatch)
    env = darrms_env.parallel_env()
    policy = DarrmsPolicy()
    obs, infos = env.reset(seed=seed)
    policy.reset(env.config, seed)
    arrived = set()
    while env.agents:
        live = env.agents
        obs, _, _, trunc, infos = env.step(policy.act({a: obs[a] for a in live}, {a: infos[a] for a in live}))
        arrived |= {a for a, i in infos.items() if i["reached_goal"]}
        assert not any(trunc.values()), "truncated: some agent never arrived"
    assert policy.accounting.fallbacks > 0  # every solve failed (status patched), each game fell back
    assert arrived == set(env.possible_agents)
    assert env.collisions == 0


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"predictor": "kalman"}, "'predictor'"),
        ({"exhaustive_max": -1}, "'exhaustive_max'"),
        ({"node_cap": 0}, "'node_cap'"),
        ({"replan_period": True}, "'replan_period'"),
        ({"fixed_radius_m": float("nan")}, "'fixed_radius_m'"),
        ({"safety_margin_m": "x"}, "'safety_margin_m'"),
    ],
)
def test_bad_policy_params_name_the_parameter(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        DarrmsParams(**kwargs)


def test_fixed_radius_outside_the_configs_range_is_rejected_at_reset():
    policy = DarrmsPolicy(DarrmsParams(radius_mode="fixed", fixed_radius_m=500.0))
    with pytest.raises(ValueError, match=r"'fixed_radius_m' = 500.0.*\[r_min, r_max\]"):
        policy.reset(darrms_env.DarrmsConfig())


def test_the_worlds_baseline_radius_is_the_fixed_policys_to_check():
    """An env-only world with r_max below the paper's 100 m baseline was refused by the config."""
    cfg = darrms_env.make_config(r_max=50.0)
    darrms_env.parallel_env(r_max=50.0).reset(seed=0)
    DarrmsPolicy().check(cfg)
    with pytest.raises(ValueError, match=r"'baseline_radius' = 100.0 .*\[r_min, r_max\] = \[10.0, 50.0\]"):
        FixedRadiusPolicy().check(cfg)
    FixedRadiusPolicy(DarrmsParams(fixed_radius_m=40.0)).check(cfg)


def test_a_world_without_neighbour_slots_is_refused_before_any_episode():
    """With k_neighbors = 0 the team saw nobody and played every episode blind, into collisions."""
    cfg = darrms_env.make_config(k_neighbors=0)
    for policy in (DarrmsPolicy(), FixedRadiusPolicy()):
        for call in (policy.check, policy.reset):
            with pytest.raises(ValueError, match=r"'k_neighbors' = 0 .*at least 1"):
                call(cfg)
    DarrmsPolicy().check(darrms_env.make_config(k_neighbors=1))
    DarrmsPolicy().check(darrms_env.make_config(n_coop=1, n_noncoop=0, k_neighbors=0))  # alone: nothing to see


def test_every_attended_noncoop_is_a_leader(monkeypatch):
    """With two non-cooperative agents in view, the game is played against both predictions."""
    import policies.darrms.policy as darrms

    seen_leaders = []
    original = darrms.choose_order

    def spy(planner, followers, leader, **kwargs):
        seen_leaders.append(len(leader))
        return original(planner, followers, leader, **kwargs)

    monkeypatch.setattr(darrms, "choose_order", spy)
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=2)
    layout = {
        "starts": [[0, 0, 10, 0], [100, 8, 10, np.pi], [100, -8, 10, np.pi]],
        "goals": [[400, 0], [-400, 8], [-400, -8]],
    }
    _episode(DarrmsPolicy(), env, layout, steps=40)
    assert max(seen_leaders) == 2
    assert env.collisions == 0


# --- decisions that stay cheap ---------------------------------------------------------
def test_link_rule_drops_receding_agents_and_keeps_linked_ones():
    from policies.darrms.interaction import LinkRule
    from policies.darrms.perception import Neighbour

    rule = LinkRule(join_margin_m=5.0, clear_m=16.0)
    pose = np.array([0.0, 0.0, 10.0, 0.0])  # heading +x at 10 m/s
    ahead = Neighbour(1, np.array([30.0, 0.0]), np.array([-10.0, 0.0]), False)  # closing
    behind = Neighbour(2, np.array([-30.0, 0.0]), np.array([-10.0, 0.0]), False)  # receding, far
    close = Neighbour(3, np.array([-10.0, 0.0]), np.array([-10.0, 0.0]), False)  # receding but within clear_m
    edge = Neighbour(4, np.array([0.0, 38.0]), np.array([10.0, -1.0]), False)  # closing, inside radius - margin? no
    linked = rule.links(pose, 40.0, [ahead, behind, close, edge], frozenset())
    assert [n.id for n in linked] == [1, 3]
    # Once linked, the teammate near the edge stays while perceived: the radius may breathe.
    assert 4 in [n.id for n in rule.links(pose, 40.0, [edge], frozenset({4}))]


def test_standing_plans_are_kept_while_they_keep_their_margin():
    from policies.darrms.plans import KeepRule, TeamPlans
    from policies.planning import Plan, Trajectory

    n, dt = 20, 0.2
    t = np.arange(n + 1) * dt
    states = np.zeros((n + 1, 4))
    states[:, 0], states[:, 2] = 10.0 * t, 10.0
    plan = Plan(states=states, controls=np.zeros((n, 2)), knot_dt_s=dt, cost=1.0, success=True)
    plans = TeamPlans(0.1)
    plans.store("a", plan, 0)
    rule = KeepRule(horizon_s=2.0, drift_m=1.0, d_safe_m=6.0, kappa=1.0, tolerance_m=0.0)
    far = Trajectory(np.column_stack([10.0 + 10.0 * t, np.full(n + 1, 20.0)]), np.ones(n + 1))  # from now on
    near = Trajectory(np.column_stack([10.0 + 10.0 * t, np.full(n + 1, 6.5)]), np.ones(n + 1))
    pose = {"a": np.array([10.0, 0.0, 10.0, 0.0])}  # one second (10 steps) on, on its plan
    kept, nbytes = plans.keeps_margin(["a"], pose, [far], 10, rule)
    assert kept and nbytes > 0
    assert not plans.keeps_margin(["a"], pose, [near], 10, rule)[0]  # 6.5 m < 6 + 1*sigma
    assert not plans.keeps_margin(["a"], {"a": np.array([12.0, 0.0, 10.0, 0.0])}, [far], 10, rule)[0]  # drifted
    assert not plans.keeps_margin(["a"], {"a": np.array([25.0, 0.0, 10.0, 0.0])}, [far], 25, rule)[0]  # too short


def test_a_plan_near_its_end_still_says_where_its_agent_goes():
    """A kept plan ends within the safety check's look-ahead; past its end the agent goes on as it ends."""
    from policies.darrms.plans import TeamPlans
    from policies.planning import Plan

    n, dt = 20, 0.2
    t = np.arange(n + 1) * dt
    states = np.zeros((n + 1, 4))
    states[:, 0], states[:, 2] = 10.0 * t, 10.0
    plans = TeamPlans(0.1)
    plans.store("a", Plan(states=states, controls=np.zeros((n, 2)), knot_dt_s=dt, cost=1.0, success=True), 0)
    ahead = np.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(plans.positions("a", 30, ahead)[:, 0], [35.0, 40.0, 50.0])  # 3 s in: 1 s left
    assert plans.positions("b", 30, ahead) is None


def test_a_plan_is_read_once_per_step_and_afresh_after_a_new_one():
    """Every neighbour's safety check asks for a teammate's path: the same step and times give the same
    read-only array, a later step or a new plan a fresh one."""
    from policies.darrms.plans import TeamPlans
    from policies.planning import Plan

    n, dt = 20, 0.2
    t = np.arange(n + 1) * dt
    states = np.zeros((n + 1, 4))
    states[:, 0], states[:, 2] = 10.0 * t, 10.0
    plan = Plan(states=states, controls=np.zeros((n, 2)), knot_dt_s=dt, cost=1.0, success=True)
    assert plan.trajectory() is plan.trajectory()  # built once: a plan never changes
    plans = TeamPlans(0.1)
    plans.store("a", plan, 0)
    ahead = np.array([0.5, 1.0])
    first = plans.positions("a", 10, ahead)
    assert plans.positions("a", 10, ahead) is first and not first.flags.writeable
    np.testing.assert_allclose(plans.positions("a", 20, ahead)[:, 0], [25.0, 30.0])
    still = states.copy()
    still[:, 0], still[:, 2] = 0.0, 0.0
    plans.store("a", Plan(states=still, controls=np.zeros((n, 2)), knot_dt_s=dt, cost=1.0, success=True), 20)
    np.testing.assert_allclose(plans.positions("a", 20, ahead)[:, 0], [0.0, 0.0])


def test_checks_keeps_and_budget_are_counted_and_deterministic():
    env = darrms_env.parallel_env(n_coop=6, n_noncoop=1)

    def counts(**params) -> dict[str, int]:
        policy = DarrmsPolicy(DarrmsParams(radius_mode="fixed", **params))
        _episode(policy, env, seed=3, steps=150)
        return policy.accounting.as_dict()

    acct = counts()
    assert acct == counts()
    assert acct["plan_checks"] >= acct["plans_kept"] > 0
    assert acct["check_bytes"] > 0 and acct["data_bytes"] >= acct["check_bytes"]
    tight = counts(decision_budget_solves=2)
    assert tight["decision_overruns"] > 0 and acct["decision_overruns"] == 0
    heavy = counts(decision_budget_work=2.0)  # two small solves' work: one solve against obstacles spends it
    assert heavy["decision_overruns"] > 0 and heavy == counts(decision_budget_work=2.0)


# --------------------------------------------------------------------------
# faults the team survives (issue 11, items 8 and 10)
# --------------------------------------------------------------------------
def _faulty_episode(policy, fault=lambda step, obs, infos: None, seed: int = 0, **env_kwargs):
    """A whole episode in which ``fault`` may damage the policy's inputs (copies) before each decision."""
    env = darrms_env.parallel_env(**env_kwargs)
    obs, infos = env.reset(seed=seed)
    policy.reset(env.config, seed)
    trace, step = [], 0
    while env.agents:
        live = env.agents
        seen_obs = {a: obs[a].copy() for a in live}
        seen_infos = {a: {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in infos[a].items()} for a in live}
        fault(step, seen_obs, seen_infos)
        actions = policy.act(seen_obs, seen_infos)
        assert all(np.isfinite(u).all() for u in actions.values())
        trace.append(actions)
        obs, _, _, _, infos = env.step(actions)
        step += 1
    return env, trace


def test_a_raising_predictor_restarts_its_track_and_the_episode_goes_on(monkeypatch):
    from policies.prediction import registry
    from policies.prediction.cv import ConstantVelocityPredictor

    class Singular(ConstantVelocityPredictor):
        """Fails every third prediction, as a filter whose covariance went singular would."""

        calls = 0

        def predict(self, *args, **kwargs):
            Singular.calls += 1
            if Singular.calls % 3 == 0:
                raise np.linalg.LinAlgError("Singular matrix")
            return super().predict(*args, **kwargs)

    monkeypatch.setitem(registry.PREDICTORS, "singular", Singular)
    policy = DarrmsPolicy(DarrmsParams(predictor="singular"))
    env, _ = _faulty_episode(policy)
    assert policy.accounting.prediction_failures > 0
    assert env.step_count < env.config.max_steps  # the team finished rather than stalled


def test_a_nan_neighbour_slot_is_ignored_for_the_step():
    def nan_neighbour(step, obs, infos):
        for info in infos.values():
            info["neighbor_pos"][0] = np.nan

    clean, damaged = DarrmsPolicy(), DarrmsPolicy()
    _faulty_episode(clean)
    env, _ = _faulty_episode(damaged, nan_neighbour)
    assert damaged.accounting.input_faults > 0 and clean.accounting.input_faults == 0
    assert env.step_count < env.config.max_steps


def test_the_team_is_perceived_in_one_batch_as_each_agent_alone():
    from policies.darrms.perception import perceive, perceive_team

    env = darrms_env.parallel_env(n_coop=4, n_noncoop=2)
    obs, infos = env.reset(seed=3)
    policy = make_policy("goal_seeking")
    policy.reset(env.config)
    for _ in range(100):  # toward the middle, attending all the sensor sees
        actions = policy.act(obs, infos)
        obs, *_, infos = env.step({a: np.array([*u[:2], 1.0], dtype=np.float32) for a, u in actions.items()})
    infos[env.agents[0]]["neighbor_vel"][0] = np.nan  # one unsound slot, dropped and counted
    seen, dropped, _full = perceive_team(env.agents, obs, infos)
    alone = {a: perceive(obs[a], infos[a]) for a in env.agents}
    assert sum(len(s) for s in seen.values()) > 0
    assert dropped == sum(d for _, d in alone.values())
    for a in env.agents:
        got, want = seen[a], alone[a][0]
        assert [(n.id, n.noncoop) for n in got] == [(n.id, n.noncoop) for n in want]
        assert all(
            np.array_equal(g.pos, w.pos) and np.array_equal(g.vel, w.vel) for g, w in zip(got, want, strict=True)
        )
    obs[env.agents[1]] = obs[env.agents[1]][:-1]
    with pytest.raises(ValueError, match="observations"):
        perceive_team(env.agents, obs, infos)


def test_an_agent_with_full_slots_is_told_of_the_agents_they_left_out():
    """K = 1: coop_0's slot holds coop_1; the team tells it of coop_2 and coop_3 (their own pose) and of the
    non-cooperative agent coop_1 perceives, within its reach only; an agent with a free slot is told nothing."""
    from policies.darrms.perception import SCANNED_BYTES, TOLD_BYTES, Roster, beyond_slots, own_velocity, perceive_team

    env = darrms_env.parallel_env(n_coop=4, n_noncoop=1, k_neighbors=1)
    layout = {
        "starts": [[0, 0], [10, 0], [40, 0], [140, 0], [16, 0]],
        "goals": [[0, 300], [10, 300], [40, 300], [140, 300], [16, 300]],
    }
    obs, infos = env.reset(seed=0, options=layout)
    team = [a for a in env.agents if not infos[a]["is_noncoop"]]
    seen, _, full = perceive_team(team, obs, infos)
    assert full == set(team)  # every agent perceives someone within its radius
    assert [n.id for n in seen["coop_0"]] == [1] and [n.id for n in seen["coop_1"]] == [4]
    roster = Roster.of(team, infos)
    pose = {a: np.array([infos[a][k] for k in ("x", "y", "v", "theta")]) for a in team}
    told, nbytes = beyond_slots(seen, {"coop_0"}, pose, {"coop_0": 50.0}, roster)
    extra = told["coop_0"][1:]
    assert sorted(n.id for n in extra) == [2, 4]  # coop_3 (140 m) is beyond reach
    # three teammates' poses and coop_1's one non-cooperative reading compared, two messages taken in
    assert nbytes == 3 * SCANNED_BYTES + SCANNED_BYTES + 2 * TOLD_BYTES
    mate = next(n for n in extra if n.id == 2)
    np.testing.assert_array_equal(mate.pos, pose["coop_2"][:2])
    np.testing.assert_array_equal(mate.vel, own_velocity(pose["coop_2"]))
    assert next(n for n in extra if n.id == 4) is seen["coop_1"][0]  # coop_1's reading, relayed as it is
    assert all(told[a] is seen[a] for a in team[1:])  # only agents with full slots are told
    told, _ = beyond_slots(seen, {"coop_0"}, pose, {"coop_0": 200.0}, roster)
    assert sorted(n.id for n in told["coop_0"]) == [1, 2, 3, 4]


def test_an_overridden_player_whose_set_is_deferred_stays_overridden(monkeypatch):
    """Deferral must not forget an override: the player's standing plan is the one the safety check threw out."""
    from policies.planning import SolveBudget

    env = darrms_env.parallel_env()
    up, down = np.pi / 2, -np.pi / 2
    head_on = {  # coop_0 and coop_1 close head-on at 10 m/s each: one set, which needs a solve
        "starts": [[0, 0, 10, up], [0, 80, 10, down], [300, 0, 0, up], [-400, -400, 0, up]],
        "goals": [[0, 300], [0, -220], [300, 300], [-400, 0]],
    }
    obs, infos = env.reset(seed=0, options=head_on)
    policy = DarrmsPolicy()
    policy.reset(env.config, 0)
    policy.interaction.overridden, policy.interaction.replan_next = {"coop_0"}, {"coop_0"}  # overridden last step
    monkeypatch.setattr(SolveBudget, "exhausted", property(lambda self: True))  # and no budget this step
    controls, marked = policy._controls, []

    def spy(*args):  # the step's deferred and overridden players, before its safety checks mark anyone
        marked.append((set(policy._deferred), set(policy.interaction.overridden)))
        return controls(*args)

    policy._controls = spy
    policy.act(obs, infos)
    deferred, overridden = marked[0]
    assert "coop_0" in deferred and "coop_0" in overridden


def test_a_team_whose_every_own_info_is_unsound_brakes_without_raising():
    env = darrms_env.parallel_env()
    obs, infos = env.reset(seed=0)
    policy = DarrmsPolicy()
    policy.reset(env.config)
    actions = policy.act(obs, {a: {**info, "x": np.nan} for a, info in infos.items()})
    coop = [a for a in env.agents if not infos[a]["is_noncoop"]]
    assert sorted(actions) == coop and policy.accounting.input_faults == len(coop)


@pytest.mark.parametrize("broken", ["radius", "control", "radius of an unsound agent"])
def test_a_non_finite_radius_or_control_is_mended_never_a_nan_action(broken):
    """A NaN control brakes and keeps the agent's radius; a NaN radius (a radius strategy gone wrong) brakes and
    looks as far as allowed. Either is counted; before, a NaN radius raised mid-episode."""
    env = darrms_env.parallel_env()
    obs, infos = env.reset(seed=0)
    policy = make_policy("fixed")  # a radius that no update replaces this step
    policy.reset(env.config)
    if broken.startswith("radius"):
        policy.radius.radii["coop_1"] = float("nan")
    if broken == "control":
        controls = policy._controls
        policy._controls = lambda *args: {**controls(*args), "coop_1": np.array([np.nan, 0.0])}
    if broken.endswith("unsound agent"):
        infos = {**infos, "coop_1": {**infos["coop_1"], "x": np.nan}}
    actions = policy.act(obs, infos)
    assert np.isfinite(np.stack(list(actions.values()))).all()
    cfg = env.config
    radius = 2 * (cfg.baseline_radius - cfg.r_min) / (cfg.r_max - cfg.r_min) - 1 if broken == "control" else 1.0
    np.testing.assert_allclose(actions["coop_1"], [-1.0, 0.0, radius], atol=1e-7)  # full braking
    assert policy.accounting.input_faults == 1


@pytest.mark.parametrize("key", ["x", "theta", "goal_y"])
@pytest.mark.parametrize("name", ["darrms", "goal_seeking"])
def test_a_nan_in_an_agents_own_info_makes_it_brake_never_a_nan_action(name, key):
    policy = make_policy(name)

    def nan_own(step, obs, infos):
        if "coop_1" in infos and 20 <= step < 30:
            infos["coop_1"][key] = np.nan

    env, trace = _faulty_episode(policy, nan_own)
    cfg = env.config
    braking = [darrms_env.to_physical(trace[s]["coop_1"][None], cfg)[0, :2] for s in range(20, 30)]
    np.testing.assert_allclose(braking, [[cfg.a_min, 0.0]] * 10, atol=1e-9)
    assert policy.accounting.input_faults == 10


def test_a_raising_solve_falls_back_counted_and_the_episode_goes_on(monkeypatch):
    from policies.planning import FollowerPlanner

    def boom(self, *args, **kwargs):
        raise RuntimeError("injected")

    monkeypatch.setattr(FollowerPlanner, "solve", boom)
    policy = DarrmsPolicy()
    env, _ = _faulty_episode(policy)
    assert policy.accounting.fallbacks > 0 and policy.accounting.solves == 0
    assert env.step_count < env.config.max_steps


@pytest.mark.parametrize("name", ["darrms", "fixed", "goal_seeking"])
def test_the_team_is_independent_of_the_dicts_order(name):
    """Issue 11 item 10: shuffled observation and info dicts give the same actions, step for step."""
    rng = np.random.default_rng(0)

    def shuffle(step, obs, infos):
        order = rng.permutation(list(obs)).tolist()
        shuffled_obs, shuffled_infos = {a: obs[a] for a in order}, {a: infos[a] for a in reversed(order)}
        obs.clear(), infos.clear()
        obs.update(shuffled_obs), infos.update(shuffled_infos)

    _, plain = _faulty_episode(make_policy(name), n_coop=5, n_noncoop=2)
    _, shuffled = _faulty_episode(make_policy(name), shuffle, n_coop=5, n_noncoop=2)
    assert len(plain) == len(shuffled)
    for x, y in zip(plain, shuffled, strict=True):
        assert x.keys() == y.keys()
        for a in x:
            np.testing.assert_array_equal(x[a], y[a])


def test_agents_are_where_their_standing_plans_say_through_repairs():
    """Every agent that flew its plan last step is where the plan says now, repairs and odd steps included.

    A repair used to store the standing plans it kept as new plans from the
    current step, shifted by whole knots: at an odd number of 0.1 s steps into
    0.2 s knots each repair moved the plan half a knot (1.2 m at 12 m/s) away
    from its agent, 6 m after five repairs, and teammates' plans and safety
    checks trusted it. Dense crossings collided.
    """
    env = darrms_env.parallel_env(n_coop=8, n_noncoop=2, max_steps=260)
    policy = make_policy("darrms")
    obs, infos = env.reset(seed=2)  # a seed whose crossing overrides (repairs follow)
    policy.reset(env.config, 2)
    worst, checked, repairs = 0.0, 0, 0
    while env.agents:
        flagged = set(policy.interaction.overridden)  # overridden last step: off their plans (deferred fly theirs)
        ws = env.world_state
        for i, a in enumerate(env.world_agents):
            if a in env.agents and a not in flagged and policy.plans.plan(a) is not None:
                where = policy.plans.positions(a, policy._step, np.zeros(1))
                if where is not None:
                    worst = max(worst, float(np.linalg.norm(where[0] - ws["states"][i, :2])))
                    checked += 1
        repairs += len(flagged)
        live = env.agents
        actions = policy.act({a: obs[a] for a in live}, {a: infos[a] for a in live})
        obs, _, _, _, infos = env.step(actions)
    assert checked > 500 and repairs > 0
    assert worst < 0.1


def test_a_slacked_re_solve_among_kept_plans_calls_for_a_full_decision():
    """Kept plans that box a re-solved player into slack must not stand: the policy re-decides the set."""
    from dataclasses import replace

    from policies.darrms.policy import _slacked_around_kept
    from policies.planning import Plan

    ok = Plan(np.zeros((3, 4)), np.zeros((2, 2)), 0.2, 1.0, True)
    slacked = replace(ok, max_slack=0.5)
    warm = {0: ok}
    assert _slacked_around_kept({0: ok, 1: slacked}, warm)
    assert not _slacked_around_kept({0: ok, 1: replace(ok)}, warm)  # nothing slacked
    assert not _slacked_around_kept({0: replace(ok), 1: slacked}, warm)  # nothing kept: a full decision already


def test_a_freeing_that_did_not_help_is_not_repeated_while_the_squeeze_is_no_tighter():
    """Freeing every player of a boxed set costs a solve each; when it left the slack where it was, the
    next step's kept plans are that freeing's plans, so freeing again buys nothing until the squeeze tightens."""
    from dataclasses import replace

    from policies.planning import OrderResult, Plan

    ok = Plan(np.zeros((3, 4)), np.zeros((2, 2)), 0.2, 1.0, True)
    warm = {0: ok}

    def result(slack: float) -> OrderResult:
        return OrderResult((0, 1), {0: ok, 1: replace(ok, max_slack=slack)}, 0.0, 0)

    policy = DarrmsPolicy()
    policy.reset(darrms_env.parallel_env().config, 0)
    calls: list[float] = []

    def decide(slack: float):
        return lambda: calls.append(slack) or result(slack)

    key = (frozenset({1, 2}), (9,))
    policy._step = 10
    freed = policy._free_boxed(result(0.5), warm, key, decide(0.5))  # freeing left the slack: futile
    assert calls == [0.5] and freed.plans[1].max_slack == 0.5
    policy._step = 11
    boxed = result(0.5)
    assert policy._free_boxed(boxed, warm, key, decide(0.0)) is boxed and calls == [0.5]  # not freed again
    policy._step = 12
    assert policy._free_boxed(result(0.9), warm, key, decide(0.0)).plans[1].max_slack == 0.0  # tighter: freed
    policy._step = 13
    assert policy._free_boxed(result(0.5), warm, key, decide(0.0)).plans[1].max_slack == 0.0  # it helped: freed
    policy._step = 14
    policy._free_boxed(result(0.5), warm, (frozenset({1, 3}), (9,)), decide(0.5))  # another set: its own memory
    assert calls == [0.5, 0.0, 0.0, 0.5]
    assert set(policy._futile) == {(frozenset({1, 3}), (9,))}  # the first set's memory of step 11 is gone


@pytest.mark.skipif(not darrms_env.compiled.ENABLED, reason="numba is off: no kernel to compile")
def test_reset_compiles_the_safety_checks_rollout_kernel_outside_act():
    import subprocess
    import sys

    # A fresh process: in this one, earlier tests have compiled the kernel already.
    code = (
        "import darrms_env; from darrms_env import kernels; from policies.darrms import DarrmsPolicy;"
        "from policies.darrms import DarrmsParams; from policies.planning import PlannerConfig;"
        "p = DarrmsPolicy(DarrmsParams(planner=PlannerConfig(max_obstacles=0))); assert not kernels._hold.signatures;"
        "p.reset(darrms_env.DarrmsConfig()); print(len(kernels._hold.signatures))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout.strip().splitlines()[-1]) >= 1


def test_a_pickled_policy_plays_as_the_original():
    """Ray and process pools ship policies by pickle; the planner's buffered solver calls must survive it."""
    import pickle

    params = DarrmsParams(planner=PlannerConfig(max_obstacles=1))  # two solver shapes to build, not nine
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1)
    first = DarrmsPolicy(params)
    first.reset(env.config)
    clone = pickle.loads(pickle.dumps(first))
    layout = {"starts": [[0, 0, 10, 0], [150, 1, 10, np.pi]], "goals": [[300, 0], [-300, 1]]}  # head on
    runs = [_episode(p, env, layout, steps=150) for p in (first, clone)]
    assert len(runs[0]) == len(runs[1])
    for a, b in zip(*runs, strict=True):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert clone.accounting.solves == first.accounting.solves > 0
