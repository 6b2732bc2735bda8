"""The follower planner (policies.planning): shared dynamics, safety, fallbacks, counters and warm starts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.cases import advance
from darrms_env.config import DarrmsConfig
from darrms_env.dynamics import ControlBounds, casadi_step_function, step, wrap_angle
from policies.base import ComputeAccounting
from policies.planning import (
    BACKENDS,
    FollowerPlanner,
    Plan,
    PlannerConfig,
    Trajectory,
    advance_plan,
    replay,
    rollout_goal_seeking,
    safety_margin,
    shift_plan,
)

ENV = DarrmsConfig()
BOUNDS = ControlBounds.from_config(ENV)
N = 20
DT = 0.25


@pytest.fixture(scope="module")
def planner() -> FollowerPlanner:
    return FollowerPlanner(ENV, PlannerConfig())


def fresh(**changes) -> FollowerPlanner:
    return FollowerPlanner(ENV, PlannerConfig(**changes))


def head_on(speed: float = 10.0, start_x: float = 60.0, sigma: float = 0.0) -> list[Trajectory]:
    """An obstacle on the follower's path, driving straight at it."""
    t = DT * np.arange(N + 1)
    pos = np.stack([start_x - speed * t, np.zeros(N + 1)], axis=1)
    return [Trajectory(pos, np.full(N + 1, sigma))]


# --------------------------------------------------------------------------
# one model, two languages
# --------------------------------------------------------------------------
finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    x=finite,
    y=finite,
    v=st.floats(0.0, ENV.v_max),
    th=st.floats(-10.0, 10.0),
    a=st.floats(-20.0, 20.0),
    w=st.floats(-5.0, 5.0),
    dt=st.sampled_from([0.1, 0.25]),
)
def test_casadi_saturated_step_equals_numpy_step(x, y, v, th, a, w, dt):
    f = casadi_step_function(BOUNDS, dt, saturated=True)
    got = np.asarray(f(np.array([x, y, v, th]), np.array([a, w]))).ravel()
    want = step(np.array([[x, y, v, th]]), np.array([[a, w]]), BOUNDS, dt)[0]
    np.testing.assert_allclose(got[:3], want[:3], rtol=0, atol=1e-9)
    assert abs(float(wrap_angle(got[3] - want[3]))) < 1e-9


def test_planner_dynamics_rows_equal_numpy_model_within_bounds(planner):
    rng = np.random.default_rng(3)
    for _ in range(20):
        x0 = np.array([*rng.uniform(-100, 100, 2), rng.uniform(0, ENV.v_max), rng.uniform(-np.pi, np.pi)])
        controls = np.stack([rng.uniform(ENV.a_min, ENV.a_max, N), rng.uniform(-1, 1, N) * ENV.omega_max], axis=1)
        states = np.empty((N + 1, 4))
        states[0] = x0
        for k in range(N):
            # Within bounds means the env would not saturate: keep v inside [0, v_max].
            v = states[k, 2]
            controls[k, 0] = np.clip(controls[k, 0], -v / DT, (ENV.v_max - v) / DT)
            states[k + 1] = step(states[k : k + 1], controls[k : k + 1], BOUNDS, DT)[0]
        # The env wraps heading; the planner keeps it continuous.
        states[:, 3] = np.unwrap(states[:, 3])
        assert planner.dynamics_residual(states, controls) < 1e-9


def test_planned_trajectory_replays_through_env_model(planner):
    plan = planner.solve(np.array([0.0, 0.0, 8.0, 0.3]), np.array([120.0, 40.0]), head_on())
    assert plan.success
    np.testing.assert_allclose(replay(plan.states[0], plan.controls, BOUNDS, DT), plan.states, atol=1e-5)


# --------------------------------------------------------------------------
# behaviour
# --------------------------------------------------------------------------
def test_no_obstacles_heads_to_goal(planner):
    x0, goal = np.array([0.0, 0.0, 5.0, 0.0]), np.array([0.0, 150.0])
    plan = planner.solve(x0, goal)
    assert plan.success and not plan.fallback
    d0 = np.linalg.norm(goal - x0[:2])
    d_end = np.linalg.norm(goal - plan.positions()[-1])
    assert d0 - d_end > 0.6 * ENV.v_max * N * DT  # most of the top-speed distance
    assert math.isinf(plan.min_clearance_m)
    # Interior-point solvers relax bounds by ~1e-8; controls are clipped exactly.
    assert np.all(plan.states[:, 2] >= -1e-6) and np.all(plan.states[:, 2] <= ENV.v_max + 1e-6)
    assert np.all(np.abs(plan.controls[:, 1]) <= ENV.omega_max)
    assert np.all((plan.controls[:, 0] >= ENV.a_min) & (plan.controls[:, 0] <= ENV.a_max))


def test_plan_beats_goal_seeking_rollout_cost(planner):
    x0, goal = np.array([0.0, 0.0, 5.0, 2.0]), np.array([100.0, -50.0])
    plan = planner.solve(x0, goal)
    states, controls = rollout_goal_seeking(x0, goal, BOUNDS, DT, N)
    gamma = Plan(states, controls, DT, math.nan, success=False)
    # Offer the rollout as the only warm plan: the solve can only improve on it.
    assert planner.solve(x0, goal, warm=gamma).cost <= plan.cost + 1e-6 * abs(plan.cost)
    assert plan.cost <= planner.cost(planner.problem(x0, goal), states, controls) + 1e-9


@pytest.mark.parametrize("sigma", [0.0, 2.0])
def test_head_on_keeps_clearance_and_progresses(planner, sigma):
    x0, goal = np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0])
    obs = head_on(sigma=sigma)
    plan = planner.solve(x0, goal, obs)
    assert plan.success and not plan.fallback
    required = planner.cfg.d_safe_m + planner.cfg.kappa * sigma
    assert plan.min_clearance_m >= required - 1e-3
    assert plan.min_margin_m >= -1e-3
    assert plan.max_slack < 1e-4
    # Exact distances, recomputed here rather than trusted from the plan.
    d = np.linalg.norm(plan.positions()[1:] - obs[0].positions[1:], axis=1)
    assert d.min() >= required - 1e-3
    assert np.linalg.norm(goal - plan.positions()[-1]) < np.linalg.norm(goal - x0[:2]) - 20.0


def test_no_obstacles_is_the_blind_problem(planner):
    x0, goal = np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0])
    free = planner.solve(x0, goal)
    empty = planner.solve(x0, goal, [])
    assert empty.cost == pytest.approx(free.cost, rel=1e-6)


def test_safety_row_is_metres_of_clearance():
    """The one safety row: (d^2 - r^2) / (2 r) has unit slope at the boundary d = r."""
    r = 6.0
    scale = 0.5 / r
    assert safety_margin(r**2, r**2, scale) == 0.0
    eps = 1e-6
    slope = (safety_margin((r + eps) ** 2, r**2, scale) - safety_margin((r - eps) ** 2, r**2, scale)) / (2 * eps)
    assert slope == pytest.approx(1.0, rel=1e-6)


def test_all_backends_agree_and_stay_silent(capfd):
    x0, goal = np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0])
    costs = {}
    for backend in BACKENDS:
        p = fresh(backend=backend)
        plan = p.solve(x0, goal, head_on())
        assert plan.success, (backend, plan.status)
        assert plan.min_clearance_m >= p.cfg.d_safe_m - 1e-3
        costs[backend] = plan.cost
        failed = fresh(backend=backend, max_iter=1).solve(x0, goal, head_on(start_x=30.0))
        assert failed.fallback and failed.status.startswith("solver failed")
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    ref = costs["ipopt"]
    for backend, cost in costs.items():
        assert cost == pytest.approx(ref, rel=1e-4), backend


# --------------------------------------------------------------------------
# failure paths
# --------------------------------------------------------------------------
def test_iteration_cap_gives_counted_fallback():
    p = fresh(max_iter=1)
    obs = head_on(start_x=30.0)
    plan = p.solve(np.array([0.0, 0.0, 10.0, 0.0]), np.array([150.0, 0.0]), obs)
    assert plan.fallback and not plan.success
    assert p.accounting.fallbacks == 1 and p.accounting.solves == 1
    # Brakes at a_min through the shared model and turns away from the obstacle while it is near.
    assert plan.controls[0, 0] == BOUNDS.a_min and plan.controls[0, 1] != 0.0
    np.testing.assert_allclose(replay(plan.states[0], plan.controls, BOUNDS, DT), plan.states, atol=1e-12)


def test_the_fallback_goal_seeks_when_no_obstacle_is_near():
    """Issue 11 item 9: with the obstacles clear, a failed solve still heads for the goal."""
    p = fresh(max_iter=1)
    far = Trajectory(np.tile([0.0, 500.0], (p.n_knots + 1, 1)), np.zeros(p.n_knots + 1))
    plan = p.fallback(np.array([0.0, 0.0, 5.0, 0.5]), np.array([150.0, 0.0]), [far])
    assert plan.fallback and p.accounting.fallbacks == 1
    assert plan.controls[0, 0] > 0 and plan.controls[0, 1] < 0  # speeds up and turns toward the goal
    assert plan.states[-1, 0] > 40.0
    assert np.isfinite(plan.cost)


def test_solver_exception_gives_counted_fallback(monkeypatch):
    p = fresh()

    class Boom:
        def __call__(self, **kwargs):
            raise RuntimeError("injected")

        def stats(self):
            return {}

    monkeypatch.setattr(p.shape(1).problem, "run_solver", Boom())
    plan = p.solve(np.array([0.0, 0.0, 10.0, 0.0]), np.array([150.0, 0.0]), head_on())
    assert plan.fallback and "injected" in plan.status
    assert p.accounting.fallbacks == 1


@settings(max_examples=50, deadline=None)
@given(
    x0=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4),
    where=st.integers(0, 3),
    bad=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_any_non_finite_x0_raises_naming_it(planner, x0, where, bad):
    x0[where] = bad  # at least one non-finite component, without filtering most draws away
    with pytest.raises(ValueError, match=r"(?s)'x0'.*allowed: finite"):
        planner.solve(np.array(x0), np.array([10.0, 0.0]))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"x0": np.array([0.0, np.nan, 1.0, 0.0])}, "x0"),
        ({"x0": np.zeros(3)}, "x0"),
        ({"goal_xy": np.array([np.inf, 0.0])}, "goal_xy"),
        ({"goal_xy": np.zeros((2, 1))}, "goal_xy"),
    ],
)
def test_bad_vectors_raise_naming_parameter(planner, kwargs, name):
    args = {"x0": np.zeros(4), "goal_xy": np.ones(2)} | kwargs
    with pytest.raises(ValueError, match=name):
        planner.solve(args["x0"], args["goal_xy"])


def test_bad_obstacles_raise(planner):
    traj = Trajectory.certain(np.zeros((N + 1, 2)))
    with pytest.raises(ValueError, match=f"at most max_obstacles = {planner.cfg.max_obstacles}"):
        planner.solve(np.zeros(4), np.ones(2), [traj] * (planner.cfg.max_obstacles + 1))
    with pytest.raises(ValueError, match="'obstacle knots' = 20"):
        planner.solve(np.zeros(4), np.ones(2), [Trajectory.certain(np.zeros((N, 2)))])
    with pytest.raises(TypeError, match="'obstacles'"):
        planner.solve(np.zeros(4), np.ones(2), [(np.zeros((N + 1, 2)), None)])
    with pytest.raises(ValueError, match="'trajectory positions'"):
        Trajectory.certain(np.full((N + 1, 2), np.nan))
    with pytest.raises(ValueError, match="'trajectory sigma'"):
        Trajectory(np.zeros((N + 1, 2)), -np.ones(N + 1))
    bad_warm = Plan(np.zeros((N, 4)), np.zeros((N - 1, 2)), DT, 0.0, True)
    with pytest.raises(ValueError, match="warm"):
        planner.solve(np.zeros(4), np.ones(2), warm=bad_warm)


@pytest.mark.parametrize(
    ("field", "value"),
    [("backend", "snopt"), ("n_knots", 1), ("knot_dt_s", -0.1), ("max_obstacles", 2.5), ("slack_weight", math.nan)],
)
def test_bad_config_raises(field, value):
    with pytest.raises(ValueError, match=field):
        PlannerConfig(**{field: value})


# --------------------------------------------------------------------------
# counters and warm starts
# --------------------------------------------------------------------------
def test_bytes_are_the_vectors_really_exchanged():
    p = fresh()
    assert p.accounting.planner_bytes == 0
    p.solve(np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0]))
    lay = p.shape(0).layout
    # p and primal guess in, primal solution out (float64); fatrop ignores multipliers, so none are kept.
    assert p.accounting.planner_bytes == 8 * (lay.n_p + 2 * lay.n_w)
    ipopt = fresh(backend="ipopt")
    ipopt.solve(np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0]))
    # IPOPT warm-starts from multipliers: both vectors come back and are counted.
    assert ipopt.accounting.planner_bytes == 8 * (lay.n_p + 2 * lay.n_w + lay.n_w + lay.n_g)
    first = p.accounting.planner_bytes
    plan = p.solve(np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0]), head_on())
    assert p.accounting.planner_bytes > first
    p.solve(plan.states[4], np.array([150.0, 0.0]), advance(head_on(), 4), warm=shift_plan(plan, 4))
    assert p.accounting.solves == 3
    assert p.accounting.solver_iterations > 0
    assert p.accounting.as_dict()["solves"] == 3


def test_planner_counts_into_the_accounting_it_is_given():
    shared = ComputeAccounting()
    p = FollowerPlanner(ENV, PlannerConfig(), accounting=shared)
    p.solve(np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0]), head_on())
    assert shared.solves == 1 and shared.planner_bytes > 0 and shared is p.accounting


def test_solver_is_built_once_per_shape():
    a, b = fresh(w_goal=2.0), fresh(d_safe_m=8.0, max_obstacles=2)
    # Weights, distances, bounds and the slot limit are parameters, not structure.
    assert a.shape(1).problem is b.shape(1).problem
    assert a.shape(1).problem is not a.shape(2).problem
    assert fresh(n_knots=10).shape(1).problem is not a.shape(1).problem


def test_warm_start_needs_fewer_iterations_than_cold(planner):
    rng = np.random.default_rng(11)
    cold_iters = warm_iters = 0
    for _ in range(6):
        x0 = np.array([0.0, 0.0, rng.uniform(4, 10), rng.normal(0, 0.3)])
        goal = np.array([150.0, rng.normal(0, 20)])
        obs = head_on(speed=rng.uniform(6, 10), start_x=rng.uniform(50, 80))
        plan = planner.solve(x0, goal, obs)
        x1 = plan.states[4] + np.array([0.2, -0.1, 0.05, 0.01])
        later = advance(obs, 4)
        cold = planner.solve(x1, goal, later)
        warm = planner.solve(x1, goal, later, warm=shift_plan(plan, 4))
        assert cold.success and warm.success
        # Not always the same local optimum: a warm plan keeps its side of the obstacle.
        assert warm.cost == pytest.approx(cold.cost, rel=0.05)
        assert warm.min_margin_m >= -1e-3
        cold_iters += cold.iterations
        warm_iters += warm.iterations
    assert warm_iters < cold_iters


def test_shift_plan_moves_knots_and_coasts_at_the_tail():
    planner = fresh(backend="ipopt")  # a backend that keeps multipliers, so they are shifted too
    plan = planner.solve(np.array([0.0, 0.0, 8.0, 0.0]), np.array([150.0, 0.0]), head_on())
    moved = shift_plan(plan, 4)
    np.testing.assert_array_equal(moved.states[: N + 1 - 4], plan.states[4:])
    np.testing.assert_array_equal(moved.controls[: N - 4], plan.controls[4:])
    np.testing.assert_array_equal(moved.controls[N - 4 :], 0.0)
    assert planner.dynamics_residual(moved.states, moved.controls) < 1e-6
    assert moved.lam_x is not None and moved.lam_x.shape == plan.lam_x.shape
    with pytest.raises(ValueError, match="steps"):
        shift_plan(plan, -1)


def test_advance_plan_is_exact_between_knots():
    """A plan advanced by part of a knot puts knot k where the model has the agent then, not half a knot off."""
    plan = fresh().solve(np.array([0.0, 0.0, 10.0, 0.3]), np.array([150.0, 40.0]), head_on())
    whole = advance_plan(plan, 2 * DT)
    np.testing.assert_array_equal(whole.states, shift_plan(plan, 2).states)
    part = advance_plan(plan, 2.4 * DT)
    fine = replay(plan.states[0], np.repeat(plan.controls, 10, axis=0), BOUNDS, DT / 10)  # ten substeps a knot
    for k in range(N - 2):  # knots whose time lies inside the plan
        np.testing.assert_allclose(part.states[k, :2], fine[24 + 10 * k, :2], atol=1e-3)
    assert part.controls.shape == plan.controls.shape
    assert advance_plan(plan, 0.0) is not None and np.array_equal(advance_plan(plan, 0.0).states, plan.states)


def test_goal_seeking_rollout_respects_bounds_and_model():
    states, controls = rollout_goal_seeking(np.array([0.0, 0.0, 0.0, 3.0]), np.array([50.0, 50.0]), BOUNDS, 0.1, 100)
    assert np.all((states[:, 2] >= 0) & (states[:, 2] <= ENV.v_max))
    assert np.all(np.abs(controls[:, 1]) <= ENV.omega_max)
    assert np.linalg.norm(states[-1, :2] - [50.0, 50.0]) < 0.5 * np.linalg.norm([50.0, 50.0])
    env_states = np.empty_like(states)
    env_states[0] = states[0]
    for k in range(100):
        env_states[k + 1] = step(env_states[k : k + 1], controls[k : k + 1], BOUNDS, 0.1)[0]
    np.testing.assert_allclose(env_states[:, :3], states[:, :3], atol=1e-9)


def test_the_closed_form_cost_floor_never_exceeds_a_solved_cost(planner):
    """The floor gates re-decisions without blind solves, so it must stay below every plan's true cost."""
    rng = np.random.default_rng(5)
    ratios = []
    for _ in range(12):
        x0 = np.array([*rng.uniform(-50, 50, 2), rng.uniform(0, ENV.v_max), rng.uniform(-np.pi, np.pi)])
        goal = x0[:2] + rng.uniform(-150, 150, 2)
        floor = planner.cost_floor(x0, goal)
        for obstacles in ([], head_on(start_x=x0[0] + 40.0)):
            plan = planner.solve(x0, goal, obstacles)
            assert floor <= plan.cost * (1 + 1e-9)
            ratios.append(floor / plan.cost)
    assert np.mean(ratios) > 0.5  # tight enough to decide something


def test_reuse_needs_the_changed_obstacles_strictly_clear(planner):
    acct = planner.accounting = ComputeAccounting()
    x0, goal = np.array([0.0, 0.0, 10.0, 0.0]), np.array([150.0, 0.0])
    plan = planner.solve(x0, goal)
    far = Trajectory(np.tile([0.0, 80.0], (N + 1, 1)), np.zeros(N + 1))
    near = head_on()[0]
    reused = planner.reuse(plan, [far], [far])
    assert reused is not None and reused.cost == plan.cost and reused.min_clearance_m > 70.0
    assert planner.reuse(plan, [far, near], [near]) is None
    assert acct.plan_checks == 2 and acct.nodes_reused == 1 and acct.check_bytes > 0


def test_a_second_start_is_skipped_only_when_no_obstacle_binds(planner):
    acct = planner.accounting = ComputeAccounting()
    x0, goal = np.array([0.0, 0.0, 10.0, 0.0]), np.array([150.0, 0.0])
    far = Trajectory(np.tile([0.0, 80.0], (N + 1, 1)), np.zeros(N + 1))
    planner.solve(x0, goal, [far], n_starts=2)
    assert (acct.solves, acct.starts_skipped) == (1, 1)
    plan = planner.solve(x0, goal, head_on(), n_starts=2)  # the leader sits on the straight path: pick a side
    assert (acct.solves, acct.starts_skipped) == (3, 1)
    assert plan.min_margin_m > -1e-6


@pytest.mark.parametrize("n_knots", [20, 9, 7])
def test_keeps_clear_is_exact_and_reads_only_the_runs_that_come_near(n_knots):
    """The box broad phase gives the knot-by-knot answer on every pair, and a far pair costs its boxes only."""
    from policies.planning.plan import keeps_clear

    rng = np.random.default_rng(3)

    def walk(start):
        steps = rng.normal(0.0, 2.0, (n_knots + 1, 2)).cumsum(axis=0)
        return Trajectory(start + steps, rng.uniform(0.0, 3.0, n_knots + 1))

    path = Trajectory.certain(walk(np.zeros(2)).positions)
    for first in (0, 1):
        for _ in range(200):
            others = [walk(rng.uniform(-40.0, 40.0, 2)) for _ in range(3)]
            brute = all(
                np.all(np.linalg.norm(path.positions - t.positions, axis=1)[first:] > 6.0 + 1.0 * t.sigma[first:])
                for t in others
            )
            assert keeps_clear(path, others, 6.0, 1.0, first)[0] == brute
    far = Trajectory(path.positions + 500.0, np.ones(n_knots + 1))
    boxes = path.boxes[:, :4].nbytes
    assert keeps_clear(path, [far], 6.0, 1.0) == (True, boxes + far.nbytes)  # far's boxes built from one read
    assert keeps_clear(path, [far], 6.0, 1.0) == (True, boxes + far.boxes.nbytes)  # then its boxes are enough
    near = Trajectory(path.positions, np.zeros(n_knots + 1))
    assert keeps_clear(path, [near], 6.0, 1.0) == (False, boxes + near.nbytes + path.positions.nbytes)


@pytest.mark.parametrize("n_knots", [20, 9])
def test_nearest_picks_what_reading_everything_picks_and_reads_less(n_knots):
    """The game tree's obstacle ranking, run by run from the nearest bound, selects exactly the candidates a
    full read selects (ties to the lower index), and far candidates cost their boxes only."""
    from policies.planning.plan import nearest

    rng = np.random.default_rng(5)

    def walk(start, spread=2.0):
        steps = rng.normal(0.0, spread, (n_knots + 1, 2)).cumsum(axis=0)
        return Trajectory(start + steps, rng.uniform(0.0, 2.0, n_knots + 1) * (rng.random() < 0.5))

    for _ in range(300):
        ref = Trajectory.certain(walk(np.zeros(2)).positions)
        others = [walk(rng.uniform(-60.0, 60.0, 2)) for _ in range(int(rng.integers(2, 16)))]
        others.append(Trajectory(others[0].positions, others[0].sigma))  # an exact tie
        assert all(t.boxes.size for t in others[::2])  # some boxed before, some read whole
        count, kappa = int(rng.integers(1, len(others) + 1)), float(rng.choice([0.0, 1.0]))
        gaps = [float((np.linalg.norm(t.positions - ref.positions, axis=1) - kappa * t.sigma).min()) for t in others]
        want = sorted(np.argsort(gaps, kind="stable")[:count].tolist())
        assert nearest(ref, others, kappa, count)[0] == want
    ref = Trajectory.certain(walk(np.zeros(2)).positions)
    close = [Trajectory(ref.positions + d, np.zeros(n_knots + 1)) for d in (1.0, 2.0)]
    far = [Trajectory(ref.positions + 400.0 + d, np.zeros(n_knots + 1)) for d in (1.0, 2.0, 3.0)]
    assert all(t.boxes.size for t in (ref, *close, *far))
    picked, nbytes = nearest(ref, [*far[:2], *close, far[2]], 1.0, 2)
    assert picked == [2, 3]
    knots = ref.positions.shape[0]
    # every box, the close pair's knots (position and sigma) and the reference's knots once; no far knot
    assert nbytes == 5 * far[0].boxes.nbytes + 2 * knots * 24 + ref.boxes[:, :4].nbytes + knots * 16
