"""Order of play: exhaustive search, Branch-and-Play, node cap, cache and validation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from benchmarks.cases import crossing_case, one_period_later
from darrms_env.config import DarrmsConfig
from policies.base import ComputeAccounting
from policies.planning import (
    FollowerPlanner,
    FollowerSpec,
    OrderCache,
    PlannerConfig,
    SolveBudget,
    Trajectory,
    branch_and_bound_order,
    choose_order,
    exhaustive_order,
    incremental_order,
    repair_order,
)

N = 20
# Plans are solved to tol 1e-6 and every shared node is solved identically in both
# searches, so equal orders give equal totals (gaps seen: <= 5e-11). 1e-3 leaves room
# for a blind bound broken by a local optimum, which the searches have not met yet.
REL_TOL = 1e-3


@pytest.fixture(scope="module")
def planner() -> FollowerPlanner:
    p = FollowerPlanner(DarrmsConfig(), PlannerConfig())
    p.warm_up()
    return p


def counted(planner: FollowerPlanner, search, *args, **kwargs):
    """A search's result and the solves it took, read from the planner's one counter."""
    planner.accounting = ComputeAccounting()
    return search(planner, *args, **kwargs), planner.accounting.solves


def cases(n_followers: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    return [crossing_case(rng, n_followers) for _ in range(count)]


@pytest.mark.slow
@pytest.mark.parametrize(("n_followers", "seed"), [(3, 101), (4, 202)])
def test_branch_and_bound_matches_exhaustive_with_fewer_solves(planner, n_followers, seed):
    solves = {"exhaustive": [], "blind": [], "sibling": []}
    spread, sibling_gap = [], []
    for followers, leader in cases(n_followers, 20, seed):
        ex, ex_solves = counted(planner, exhaustive_order, followers, leader)
        bb, bb_solves = counted(planner, branch_and_bound_order, followers, leader)  # bound="blind"
        sib, sib_solves = counted(planner, branch_and_bound_order, followers, leader, bound="sibling")
        assert bb.total_cost <= ex.total_cost * (1 + REL_TOL)
        for result, n_solves in ((bb, bb_solves), (sib, sib_solves)):
            assert result.total_cost >= ex.total_cost * (1 - 1e-9)  # exhaustive is the optimum of this tree
            assert not result.capped
            assert n_solves <= ex_solves  # every node B&B solves is a node of the exhaustive tree
        if bb.order == ex.order:
            for j, plan in ex.plans.items():
                np.testing.assert_array_equal(bb.plans[j].states, plan.states)
        solves["exhaustive"].append(ex_solves)
        solves["blind"].append(bb_solves)
        solves["sibling"].append(sib_solves)
        sibling_gap.append(sib.total_cost / ex.total_cost - 1)
        costs = np.array(list(ex.order_costs.values()))
        spread.append(costs.max() / costs.min() - 1)
    mean = {k: np.mean(v) for k, v in solves.items()}
    assert mean["blind"] < mean["exhaustive"]
    assert mean["sibling"] < mean["blind"]
    # The sibling bound is a heuristic under local optima: close, not exact.
    assert max(sibling_gap) < 0.02
    # The crossings really interact: the order matters in most cases.
    assert np.mean(np.array(spread) > 1e-3) >= 0.5


def test_exhaustive_counts_every_node_once(planner):
    ((followers, leader),) = cases(3, 1, 5)
    ex, solves = counted(planner, exhaustive_order, followers, leader)
    # 3 blind nodes (2 starts each) + 6 + 6 deeper nodes, shared prefixes solved once;
    # a deeper node whose parent's plan already clears the new obstacle is not solved,
    # nor a blind node's second start when its first plan clears the leader.
    acct = planner.accounting
    assert solves + acct.nodes_reused + acct.starts_skipped == 3 * 2 + 6 + 6
    assert planner.accounting.plan_checks >= planner.accounting.nodes_reused
    assert ex.nodes_expanded == 1 + 3 + 6
    assert len(ex.order_costs) == 6
    assert sorted(ex.order) == [0, 1, 2] and set(ex.plans) == {0, 1, 2}
    assert ex.total_cost == pytest.approx(sum(p.cost for p in ex.plans.values()))


def test_plans_avoid_leader_and_earlier_followers(planner):
    ((followers, leader),) = cases(3, 1, 7)
    result = exhaustive_order(planner, followers, leader)
    cfg = planner.cfg
    earlier = []
    for j in result.order:
        pos = result.plans[j].positions()
        d_leader = np.linalg.norm(pos[1:] - leader.positions[1:], axis=1)
        assert np.all(d_leader >= cfg.d_safe_m + cfg.kappa * leader.sigma[1:] - 1e-3)
        for other in earlier:
            assert np.linalg.norm(pos[1:] - other[1:], axis=1).min() >= cfg.d_safe_m - 1e-3
        earlier.append(pos)


@pytest.mark.parametrize("cap", [0, 1, 3])
def test_node_cap_is_honoured(planner, cap):
    ((followers, leader),) = cases(4, 1, 11)
    full = exhaustive_order(planner, followers, leader)
    result = branch_and_bound_order(planner, followers, leader, node_cap=cap)
    assert result.nodes_expanded <= cap
    assert result.capped
    assert sorted(result.order) == [0, 1, 2, 3] and set(result.plans) == {0, 1, 2, 3}
    assert result.total_cost >= full.total_cost * (1 - 1e-9)
    assert result.total_cost == pytest.approx(sum(p.cost for p in result.plans.values()))


def test_choose_order_dispatches_and_keeps_order_while_set_unchanged(planner):
    ((followers, leader),) = cases(4, 1, 13)
    assert choose_order(planner, followers[:2], leader).method == "exhaustive"
    cache = OrderCache()
    first = choose_order(planner, followers, leader, cache=cache)
    assert first.method == "branch_and_bound"
    # Same interaction set, listed in another order: the order (by id) is kept, F solves.
    shuffled = [followers[i] for i in (2, 0, 3, 1)]
    again, solves = counted(planner, choose_order, shuffled, leader, cache=cache)
    assert again.method == "cached" and cache.hits == 1
    assert solves == 4
    assert again.order_ids(shuffled) == first.order_ids(followers)
    # A member left: the order minus that member is kept, F solves, no search.
    smaller, solves = counted(planner, choose_order, followers[:3], leader, cache=cache)
    assert smaller.method == "kept" and solves == 3
    assert smaller.order_ids(followers[:3]) == tuple(i for i in first.order_ids(followers) if i != 3)
    # A set sharing no one with any cached one is searched afresh.
    assert choose_order(planner, [followers[3]], leader, cache=OrderCache()).method == "exhaustive"


def test_join_is_an_insertion_into_the_incumbent_within_two_solves_per_follower(planner):
    solves, gaps = [], []
    for followers, leader in cases(4, 8, 29):
        cache = OrderCache()
        first = choose_order(planner, followers[:2], leader, cache=cache)
        later, warm, lead = one_period_later(followers, first.plans, leader)
        result, n = counted(planner, choose_order, later[:3], lead, warm=warm, cache=cache, min_gain=0.05)
        assert result.method in ("incremental", "incremental_search")
        kept = [i for i in result.order_ids(later[:3]) if i != 2]
        assert result.method == "incremental_search" or kept == list(first.order_ids(followers[:2]))
        best = exhaustive_order(planner, later[:3], lead, warm=warm)
        gaps.append(result.total_cost / best.total_cost - 1.0)
        solves.append(n)
    assert np.mean(solves) <= 2 * 3 + 1  # the bar of DESIGN §7 (measured 6.2 on 20 cases in the benchmark)
    assert max(gaps) <= 0.05 + REL_TOL  # a search runs whenever the bound says it could gain more


def test_incremental_search_runs_when_its_bound_can_win(planner):
    ((followers, leader),) = cases(3, 1, 31)
    best = exhaustive_order(planner, followers, leader)
    worst = max(best.order_costs, key=best.order_costs.get)
    forced = incremental_order(planner, followers, worst, leader, min_gain=0.0)
    assert forced.total_cost <= best.total_cost * (1 + REL_TOL)
    if best.order_costs[worst] > best.total_cost * (1 + REL_TOL):
        assert forced.method == "incremental_search" and forced.order != worst
    kept = incremental_order(planner, followers, worst, leader, search=False)
    assert kept.method == "kept" and kept.order == worst


def test_budget_caps_a_search_and_leaves_it_unsettled(planner):
    ((followers, leader),) = cases(4, 1, 37)
    planner.accounting = ComputeAccounting()
    cache = OrderCache()
    budget = SolveBudget(planner, limit_solves=6)
    result = choose_order(planner, followers, leader, cache=cache, budget=budget)
    assert result.capped and planner.accounting.decision_overruns == 1
    assert sorted(result.order) == [0, 1, 2, 3]
    assert cache.get(followers) is None and not cache.settled(frozenset(f.id for f in followers))
    again = choose_order(planner, followers, leader, cache=cache)  # the search goes on from the best order found
    assert again.method.startswith("incremental") and not again.capped
    assert cache.get(followers) is not None
    with pytest.raises(ValueError, match="limit_solves"):
        SolveBudget(planner, limit_solves=0)


def test_a_search_cut_twice_in_a_row_settles_on_its_best_order(planner):
    """Anytime, but not forever: a continuation starts again from the blind nodes with the same budget, so
    one cut again would be cut at every step. The second cut settles the best order found; the set's next
    decision flies it (cached) instead of searching again."""
    ((followers, leader),) = cases(5, 1, 37)
    planner.accounting = ComputeAccounting()
    cache = OrderCache()
    ids = frozenset(f.id for f in followers)
    first = choose_order(planner, followers, leader, cache=cache, budget=SolveBudget(planner, 14))
    assert first.capped and cache.cut(followers) and not cache.settled(ids)
    second = choose_order(planner, followers, leader, cache=cache, budget=SolveBudget(planner, 14))
    assert second.capped and second.method.startswith("incremental")
    assert cache.settled(ids) and not cache.cut(followers) and cache.get(followers) == second.order
    third = choose_order(planner, followers, leader, cache=cache, budget=SolveBudget(planner, 14))
    assert third.method == "cached" and third.order == second.order and not third.capped
    assert planner.accounting.decision_overruns == 2


def test_a_budget_charges_each_solve_its_obstacle_rows(planner):
    """A solve count does not bound CPU (a solve against 8 obstacles costs ~7 blind ones): the work does."""
    from policies.planning.budget import WORK_ROW_ITERATIONS, solve_work

    assert solve_work(0, 8) == WORK_ROW_ITERATIONS and solve_work(12, 3) == WORK_ROW_ITERATIONS + 36
    ((followers, leader),) = cases(4, 1, 37)
    planner.accounting = ComputeAccounting()
    work0 = planner.work
    budget = SolveBudget(planner, limit_work=3.0)
    result = choose_order(planner, followers, leader, budget=budget)  # the blind nodes are solved before any check
    assert result.capped and budget.exhausted and planner.accounting.decision_overruns == 1
    assert budget.spent_work == (planner.work - work0) / WORK_ROW_ITERATIONS
    assert budget.spent_work > budget.spent_solves  # every solve against an obstacle costs more than a small one
    assert budget.remaining_solves == 0
    fresh = SolveBudget(planner, limit_work=10.0)
    assert fresh.remaining_solves == 10.0 and not fresh.exhausted  # a small solve each, before the first
    with pytest.raises(ValueError, match="limit_work"):
        SolveBudget(planner, limit_work=0.5)


def test_a_spent_budget_defers_players_to_their_standing_plans(planner):
    """Anytime at the player level: once the budget is spent, a player whose plan failed its check against
    moved plans flies that plan one more step (deferred, counted) instead of being solved beyond the budget."""
    ((followers, leader),) = cases(3, 1, 41)
    cache = OrderCache()
    first = choose_order(planner, followers, leader, cache=cache)
    blocker = first.plans[first.order[0]]
    crossing = {j: blocker for j in first.order}  # every standing plan drives through the first one: none clears
    planner.accounting = ComputeAccounting()
    spent = SolveBudget(planner, limit_solves=1)
    result = choose_order(
        planner, followers, leader, cache=cache, standing=crossing, keep_tolerance_m=0.5, budget=spent
    )
    # the first player's plan is the blocker itself and clears the leader; the second is solved (the budget's
    # one solve); the third, whose plan still drives through the first's, is deferred to it
    assert result.method == "cached" and planner.accounting.solves == 1
    assert result.deferred == first.order[2:] and result.plans[first.order[2]] is blocker
    assert planner.accounting.decision_overruns == 1
    planner.accounting = ComputeAccounting()  # without a budget, every failing player is solved
    full = choose_order(planner, followers, leader, cache=cache, standing=crossing, keep_tolerance_m=0.5)
    assert full.deferred == () and planner.accounting.solves == 2 and planner.accounting.decision_overruns == 0


def test_repair_solves_from_the_first_replaced_player_on(planner):
    ((followers, leader),) = cases(3, 1, 41)
    first = exhaustive_order(planner, followers, leader)
    standing = {j: first.plans[j] for j in first.order[:2]}  # the last player lost its plan
    result, n = counted(planner, repair_order, followers, first.order, standing, leader)
    assert n == 1 and result.order == first.order
    assert all(result.plans[j] is standing[j] for j in standing)


def test_repair_keeps_later_players_whose_plans_still_clear(planner):
    """An overridden first player is re-solved; a later one keeps its plan if the new plan leaves it clear."""
    ((followers, leader),) = cases(3, 1, 41)
    first = exhaustive_order(planner, followers, leader)
    standing = {j: first.plans[j] for j in first.order[1:]}  # the first player lost its plan
    planner.accounting = ComputeAccounting()
    result = repair_order(planner, followers, first.order, standing, leader, keep_tolerance_m=0.5)
    acct = planner.accounting
    assert acct.plan_checks == 2 and acct.check_bytes > 0
    assert acct.solves == 1 + (2 - acct.plans_kept)
    kept = [j for j in first.order[1:] if result.plans[j] is standing[j]]
    assert len(kept) == acct.plans_kept
    for i, j in enumerate(result.order):  # every kept plan clears everyone before it, as the check said
        if result.plans[j] in kept:
            for k in result.order[:i]:
                gap = np.linalg.norm(result.plans[j].positions() - result.plans[k].positions(), axis=1)
                assert gap.min() >= planner.cfg.d_safe_m - 0.5
    # a standing plan driven through by the new first plan is not kept
    blocker = result.plans[first.order[0]]
    crossing = {j: blocker for j in first.order[1:]}
    planner.accounting = ComputeAccounting()
    repair_order(planner, followers, first.order, crossing, leader, keep_tolerance_m=0.5)
    assert planner.accounting.plans_kept == 0 and planner.accounting.solves == 3


def test_a_settled_set_re_decided_keeps_every_plan_that_still_clears(planner, monkeypatch):
    """Event-triggered per player: re-deciding a settled set with its standing plans costs no solve while they clear."""
    ((followers, leader),) = cases(3, 1, 41)
    cache = OrderCache()
    first = choose_order(planner, followers, leader, cache=cache)
    planner.accounting = ComputeAccounting()
    costed = []
    cost = planner.cost
    monkeypatch.setattr(planner, "cost", lambda *args: costed.append(1) or cost(*args))
    again = choose_order(planner, followers, leader, cache=cache, standing=first.plans, keep_tolerance_m=0.5)
    assert again.method == "cached" and planner.accounting.solves == 0
    assert planner.accounting.plans_kept == 3 and all(again.plans[j] is first.plans[j] for j in first.order)
    assert not costed  # a repaired order is flown uncosted: costing reads every obstacle of every kept plan
    assert again.total_cost == pytest.approx(first.total_cost, rel=1e-6)  # kept plans costed afresh, same problem
    assert again.total_cost and len(costed) == 3  # once asked, each kept plan is costed once
    monkeypatch.undo()
    # one player leaves: the others keep their plans, no solve
    planner.accounting = ComputeAccounting()
    fewer = choose_order(planner, followers[:2], leader, cache=cache, standing=first.plans, keep_tolerance_m=0.5)
    assert fewer.method == "kept" and planner.accounting.solves == 0


def test_a_search_the_budget_cannot_bound_is_not_deferred(planner):
    """A re-decision whose blind bound alone would overrun the budget keeps its order, settled, not deferred."""
    ((followers, leader),) = cases(4, 1, 37)
    planner.accounting = ComputeAccounting()
    budget = SolveBudget(planner, limit_solves=6)
    result = incremental_order(planner, followers, (3, 2, 1, 0), leader, budget=budget)
    assert result.method == "incremental_unsearched" and not result.capped
    assert planner.accounting.solves == 4  # the order's own plans; no blind node
    assert SolveBudget(planner).remaining_solves == float("inf")


def test_order_memory_outlives_a_dissolved_set(planner):
    ((followers, leader),) = cases(2, 1, 43)
    cache = OrderCache(memory=3)
    first = choose_order(planner, followers, leader, cache=cache)
    key = frozenset(f.id for f in followers)
    cache.retain({(key, None)}, now=0)
    cache.retain(set(), now=3)
    assert cache.get(followers) == first.order
    cache.retain(set(), now=4)
    assert cache.get(followers) is None


def test_without_leader_and_degenerate_sizes(planner):
    ((followers, _),) = cases(3, 1, 17)
    ex = exhaustive_order(planner, followers, None)
    bb = branch_and_bound_order(planner, followers, None)
    assert bb.total_cost <= ex.total_cost * (1 + REL_TOL)
    empty, solves = counted(planner, choose_order, [], None)
    assert empty.order == () and solves == 0
    one, solves = counted(planner, choose_order, followers[:1], None)
    assert one.order == (0,) and solves == 1


def test_warm_plans_by_index_are_used(planner):
    ((followers, leader),) = cases(3, 1, 19)
    first = exhaustive_order(planner, followers, leader)
    iters = planner.accounting.solver_iterations
    again = exhaustive_order(planner, followers, leader, warm=first.plans)  # keyed by index, as returned
    assert again.total_cost <= first.total_cost * (1 + REL_TOL)
    assert planner.accounting.solver_iterations > iters
    with pytest.raises(ValueError, match="warm"):
        exhaustive_order(planner, followers, leader, warm={7: first.plans[0]})


def test_bad_inputs_raise(planner):
    ((followers, leader),) = cases(2, 1, 23)
    with pytest.raises(ValueError, match="x0"):
        FollowerSpec(9, np.array([0.0, np.nan, 1.0, 0.0]), np.zeros(2))
    with pytest.raises(ValueError, match="goal"):
        FollowerSpec(9, np.zeros(4), np.zeros(3))
    with pytest.raises(ValueError, match="'follower ids'.*distinct ids"):
        exhaustive_order(planner, [followers[0], followers[0]], leader)
    with pytest.raises(ValueError, match="'leader knots'"):
        exhaustive_order(planner, followers, Trajectory(np.zeros((N, 2)), np.zeros(N)))
    with pytest.raises(ValueError, match="sigma"):
        Trajectory(np.zeros((N + 1, 2)), -np.ones(N + 1))
    with pytest.raises(ValueError, match="node_cap"):
        branch_and_bound_order(planner, followers, leader, node_cap=-1)
    with pytest.raises(ValueError, match="bound"):
        branch_and_bound_order(planner, followers, leader, bound="tight")
    with pytest.raises(ValueError, match="exhaustive_max"):
        choose_order(planner, followers, leader, exhaustive_max=-2)


def test_more_players_than_slots_keeps_the_nearest(planner):
    small = FollowerPlanner(DarrmsConfig(), PlannerConfig(max_obstacles=2))
    ((followers, leader),) = cases(4, 1, 29)
    result = branch_and_bound_order(small, followers, leader)
    assert sorted(result.order) == [0, 1, 2, 3]
    assert all(np.isfinite(p.cost) for p in result.plans.values())


def test_a_far_leader_gives_its_slot_to_a_near_teammate(planner):
    """Leaders and earlier followers compete for the slots by how close they come to the player's blind path."""
    one = FollowerPlanner(DarrmsConfig(), PlannerConfig(max_obstacles=1))
    x0, goal = np.array([0.0, 0.0, 10.0, 0.0]), np.array([100.0, 0.0])
    far = Trajectory.certain(np.column_stack([np.linspace(0, 40, N + 1), np.full(N + 1, 300.0)]))
    mate = FollowerSpec(id=1, x0=np.array([40.0, -40.0, 10.0, np.pi / 2]), goal=np.array([40.0, 60.0]))
    me = FollowerSpec(id=2, x0=x0, goal=goal)
    result = incremental_order(one, [mate, me], (0, 1), far, search=False)
    gap = np.linalg.norm(result.plans[1].positions() - result.plans[0].positions(), axis=1)
    assert gap.min() >= one.cfg.d_safe_m - 1e-3  # it avoided its teammate, not the leader 300 m away


def test_order_costs_cover_all_permutations(planner):
    ((followers, leader),) = cases(3, 1, 31)
    ex = exhaustive_order(planner, followers, leader)
    assert set(ex.order_costs) == set(itertools.permutations(range(3)))
    assert ex.total_cost == min(ex.order_costs.values())


def test_a_node_whose_new_obstacle_stays_clear_reuses_its_parent_plan(planner):
    """Lazy constraints: an earlier player far from j adds an inactive row, so j's plan stands, unsolved."""
    ((followers, leader),) = cases(2, 1, 11)
    far = FollowerSpec(id=99, x0=np.array([900.0, 900.0, 0.0, 0.0]), goal=np.array([950.0, 900.0]))
    specs = [*followers, far]
    planner.accounting = ComputeAccounting()
    result = repair_order(planner, specs, (2, 0, 1), {}, leader)  # `far` plays first, then the pair
    alone = exhaustive_order(planner, followers, leader)
    assert planner.accounting.nodes_reused == 0  # a replayed order has no parents to reuse
    planner.accounting = ComputeAccounting()
    ex = exhaustive_order(planner, specs, leader)
    assert planner.accounting.nodes_reused > 0
    # Every order with `far` anywhere costs what the pair's order costs without it, plus far's own plan.
    far_cost = ex.plans[2].cost
    for order, cost in ex.order_costs.items():
        pair = tuple(j for j in order if j != 2)
        assert cost == pytest.approx(
            alone.order_costs[pair] + far_cost, rel=1e-6
        )  # one more row shifts IPOPT's last digits
    assert result.total_cost == pytest.approx(ex.order_costs[(2, 0, 1)], rel=1e-4)


@pytest.mark.parametrize("seed", [3, 4])
def test_reused_nodes_solve_their_own_node(planner, seed):
    """A reused plan meets its node's constraints (every obstacle of the node, not just its parent's) at its
    parent's cost, and the tree reuses only where that holds."""
    from policies.planning.ordering import _GameTree

    reused = 0
    for followers, leader in cases(4, 4, seed):
        planner.accounting = ComputeAccounting()
        tree = _GameTree(planner, followers, leader, None)
        for order in itertools.permutations(range(4)):
            tree.cost(order)
        for (prefix, j), plan in tree.memo.items():
            if not prefix:
                continue
            parent = tree.memo[(prefix[:-1], j)]
            if not np.array_equal(plan.states, parent.states):
                continue
            reused += 1
            assert plan.cost == parent.cost and plan.max_slack <= 1e-6
            rows = planner.problem(followers[j].x0, followers[j].goal, list(tree.against[(prefix, j)].values()))
            assert rows.obstacles.margins(plan.states).min() > 0.0
        assert planner.accounting.nodes_reused <= planner.accounting.plan_checks
    assert reused > 0
