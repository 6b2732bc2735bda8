"""Order of play for the followers of the Stackelberg game (DESIGN.md §4, step 6).

The non-cooperative agent is the leader, player 0: its predicted trajectory
(with per-knot sigma) is fixed, or absent. Followers then plan one at a time,
each against every earlier player: the leader and the planned position
trajectories of the followers before it (sigma 0). An order is scored by the
sum of the followers' plan costs.

The search tree's nodes are prefixes of an order. A node ``(prefix, j)`` is
follower ``j``'s plan against ``prefix``; it is solved once and memoised, so a
prefix shared by many orders costs one solve and the planner's ``accounting.solves`` counts honestly.
Each node is warm-started from ``j``'s plan at the parent prefix (the same
problem minus the last obstacle), from ``j``'s blind plan and from the
caller's warm plan (``FollowerSpec.warm``, else ``warm[j]`` keyed by index
into ``followers`` like ``OrderResult.plans``, so a shifted previous result
can be passed straight back), whichever the planner finds cheapest. Those candidates
depend on the node only, so exhaustive search and branch and bound solve
every shared node identically and can be compared exactly.

Branch and bound follows Branch-and-Play (Hu et al. 2024, "Who Plays
First?"): the lower bound of a prefix is its players' costs plus the unplaced
players' "blind" costs (planned against the leader only). Adding obstacles
can only raise an exact optimum, so this is a valid bound at exact
optimality. With a local NLP solver it holds to solver tolerance (costs agree
to ~1e-6 relative) unless the blind solve lands in a worse local optimum than
a later, more constrained one. Two measures keep that rare: blind nodes are
solved from the two cheapest starts (one start left 31 of 720 nodes below
their blind cost, two left none), and the bound uses the cheapest cost seen
for a follower at any node, which repairs it whenever the search meets such
a case.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from darrms_env.checks import choice, fail, fail_type, finite_array, integer
from policies.planning.budget import SolveBudget
from policies.planning.follower import FollowerPlanner
from policies.planning.plan import Plan, Trajectory, nearest, rollout_goal_seeking

BOUNDS = ("blind", "sibling")
BLIND_STARTS = 2
"""Starts per blind solve: the bound needs good blind optima (one start left 31 of 720 nodes below their blind cost)."""
MAX_EXHAUSTIVE = 6
"""Most followers an exhaustive search takes (720 orders): scored nodes the tree reuses cost no solve, so no
budget stopped 8 players' 40,320 orders (18 s for one decision), and 9 or 10 were a hang."""
DEFAULT_NODE_CAP = 64
"""Expansions allowed per branch-and-bound decision (a 5-follower tree has 206 internal nodes).

Ample for 4 followers; at 5 the cap binds (measured: capped on 6 of 6 random
crossings, best-so-far within 3 % of exhaustive) and ``capped`` says so."""


@dataclass
class FollowerSpec:
    """One follower in the interaction set: its id, state ``(x, y, v, theta)``, goal and optional warm plan."""

    id: int
    x0: np.ndarray
    goal: np.ndarray
    warm: Plan | None = None

    def __post_init__(self) -> None:
        self.x0 = finite_array(f"follower {self.id} x0", self.x0, (4,))
        self.goal = finite_array(f"follower {self.id} goal", self.goal, (2,))


@dataclass
class OrderResult:
    """The chosen order of play and what it took.

    ``order`` holds indices into the ``followers`` sequence, first player
    first; ``plans`` maps those indices to their plans along that order.
    ``nodes_expanded`` is the search-tree nodes whose children were
    generated, and ``capped`` says the node cap stopped the search before it
    proved the order optimal. The solves it took are in the planner's
    :class:`~policies.base.ComputeAccounting`, the one counter.
    """

    order: tuple[int, ...]
    plans: dict[int, Plan]
    cost: float | Callable[[], float] = field(repr=False)
    """The order's total cost, or how to cost it on first use (see :attr:`total_cost`)."""
    nodes_expanded: int
    capped: bool = False
    method: str = ""
    order_costs: dict[tuple[int, ...], float] = field(default_factory=dict)
    """Every order's total cost (exhaustive search only)."""
    deferred: tuple[int, ...] = ()
    """Players flying their standing plan one more step because the budget was spent before their
    solve (:meth:`_GameTree.result`): the caller re-decides them next step."""

    @property
    def total_cost(self) -> float:
        """Sum of the plan costs along the order. Evaluated when first asked: a policy flying a repaired
        order never asks, and costing its kept plans reads every earlier player's trajectory again."""
        if callable(self.cost):
            self.cost = float(self.cost())
        return self.cost

    @property
    def fallbacks(self) -> int:
        """Plans of the chosen order that are fallbacks."""
        return sum(p.fallback for p in self.plans.values())

    def order_ids(self, followers: Sequence[FollowerSpec]) -> tuple[int, ...]:
        return tuple(followers[i].id for i in self.order)


@dataclass
class OrderCache:
    """The order of every live interaction set, the incumbent of its next decision.

    Keys are the follower ids plus a caller's ``context`` (the leaders' ids).
    An entry is ``settled`` once a search finished; one cut by its budget
    stays unsettled and the next decision continues from it, and one cut
    twice in a row settles on the best order found (:func:`choose_order`). :meth:`incumbent`
    finds the entry a changed set grew from (most shared ids), so a set that
    gains or loses a player keeps its order; :meth:`retain` drops sets
    dissolved for longer than ``memory`` (in the caller's time unit), so a
    set that dissolves and forms again within it replays its order.
    """

    orders: dict[tuple[frozenset[int], object], tuple[tuple[int, ...], bool]] = field(default_factory=dict)
    hits: int = 0
    memory: int = 0
    last_live: dict[tuple[frozenset[int], object], int] = field(default_factory=dict)

    def get(self, followers: Sequence[FollowerSpec], context: object = None) -> tuple[int, ...] | None:
        """The cached, settled order as indices into ``followers``, or ``None``."""
        entry = self.orders.get((frozenset(_ids(followers)), context))
        if entry is None or not entry[1]:
            return None
        return _as_indices(followers, entry[0])

    def incumbent(
        self, followers: Sequence[FollowerSpec], context: object = None
    ) -> tuple[tuple[int, ...], bool] | None:
        """The order of the entry sharing most ids with ``followers`` (same context first), restricted to them.

        Returns ``(order as indices, search)``: ``search`` is false only when
        the set merely lost members of a settled order under the same leaders.
        """
        ids = frozenset(_ids(followers))
        best, best_rank = None, None
        for (key_ids, key_context), (order_ids, settled) in self.orders.items():
            shared = len(ids & key_ids)
            rank = (shared, key_context == context, -len(key_ids), sorted(order_ids))
            if shared and (best_rank is None or rank > best_rank):
                best, best_rank = (order_ids, settled, key_context == context), rank
        if best is None:
            return None
        order_ids, settled, same_context = best
        kept = tuple(i for i in order_ids if i in ids)
        return _as_indices(followers, kept), not (settled and same_context and len(kept) == len(ids))

    def put(
        self, followers: Sequence[FollowerSpec], order: tuple[int, ...], context: object = None, settled: bool = True
    ) -> None:
        self.orders[(frozenset(_ids(followers)), context)] = (tuple(followers[i].id for i in order), settled)

    def cut(self, followers: Sequence[FollowerSpec], context: object = None) -> bool:
        """Whether this very set's last search was cut by its budget (an unsettled entry of the same ids and context)."""
        entry = self.orders.get((frozenset(_ids(followers)), context))
        return entry is not None and not entry[1]

    def settled(self, ids: frozenset[int], context: object = None) -> bool:
        """Whether the set ``ids`` under ``context`` has an order whose search finished."""
        return self.orders.get((ids, context), ((), False))[1]

    def retain(self, keys: set[tuple[frozenset[int], object]], now: int = 0) -> None:
        """Mark ``keys`` live at ``now``; forget every entry not live since ``now - memory``."""
        self.last_live.update(dict.fromkeys(keys, now))
        self.last_live = {k: t for k, t in self.last_live.items() if now - t <= self.memory and k in self.orders}
        self.orders = {k: v for k, v in self.orders.items() if k in self.last_live or k in keys}


def _as_indices(followers: Sequence[FollowerSpec], order_ids: tuple[int, ...]) -> tuple[int, ...]:
    where = {f.id: i for i, f in enumerate(followers)}
    return tuple(where[fid] for fid in order_ids)


# --------------------------------------------------------------------------
# the memoised game tree
# --------------------------------------------------------------------------
class _GameTree:
    """Plans of ``(prefix, follower)`` nodes, each solved at most once."""

    def __init__(
        self,
        planner: FollowerPlanner,
        followers: Sequence[FollowerSpec],
        leader: Leaders,
        warm: Mapping[int, Plan] | None,
        parents: str = "solve",
    ) -> None:
        self.leaders = _leaders(planner, followers, leader)
        # A node starts from j's plans at the parent prefix and at the root: in a fresh
        # search solved on demand ("solve"), so every search solves a node identically;
        # in an incremental decision only if already solved ("memo"); replaying one known
        # order uses the caller's warm plans alone ("none").
        self.parents = parents
        self.planner = planner
        self.followers = list(followers)
        self.warm = _warm_by_index(followers, warm)
        self.memo: dict[tuple[tuple[int, ...], int], Plan] = {}
        self.against: dict[tuple[tuple[int, ...], int], dict[object, Trajectory]] = {}
        """The obstacles each solved node's plan was solved against, by key (:meth:`_obstacle_items`)."""
        self.floor: dict[int, float] = {}
        self.kept_cost: dict[tuple[tuple[int, ...], int], float | None] = {}
        """Standing plans kept in a node, costed in today's problem once asked (``None`` until then)."""

    def plan(self, prefix: tuple[int, ...], j: int) -> Plan:
        """Follower ``j``'s plan against the leader and the followers in ``prefix``, in that order."""
        key = (prefix, j)
        if key not in self.memo:
            obstacles = self._obstacle_items(prefix, j)
            starts = self._candidates(prefix, j)  # a fresh search solves the parent and the root here
            plan = self._reuse(prefix, j, obstacles)
            if plan is None:
                f = self.followers[j]
                plan = self.planner.solve(
                    f.x0, f.goal, list(obstacles.values()), starts or None, n_starts=self._starts(prefix, j)
                )
            self.memo[key], self.against[key] = plan, obstacles
            self.floor[j] = min(self.floor.get(j, math.inf), plan.cost)
        return self.memo[key]

    def _reuse(self, prefix: tuple[int, ...], j: int, obstacles: dict[object, Trajectory]) -> Plan | None:
        """``j``'s plan at the parent prefix or at the root, when it also solves this node (lazy constraints).

        A node's problem is its parent's plus one obstacle (or, with more
        players than slots, a different pick of them). A plan solved without
        slack that keeps strictly clear of every obstacle the two problems do
        not share meets this node's conditions with those rows inactive: it is
        a solution here too, at the same cost, so no solve is made. In a dense
        set most later players never come near most earlier ones. Each check
        is counted (``plan_checks``, ``check_bytes``; ``nodes_reused``).
        """
        if not prefix:
            return None  # a blind node carries the search's bound: it needs its own solve, not any KKT point
        for q in dict.fromkeys((prefix[:-1], ())):
            plan, had = self.memo.get((q, j)), self.against.get((q, j))
            if plan is None or had is None or plan.fallback or plan.max_slack > 1e-6:
                continue
            differ = [t for k, t in obstacles.items() if k not in had] + [
                t for k, t in had.items() if k not in obstacles
            ]
            reused = self.planner.reuse(plan, list(obstacles.values()), differ)
            if reused is not None:
                return reused
        return None

    def _candidates(self, prefix: tuple[int, ...], j: int) -> list[Plan]:
        parents = [prefix[:-1], ()] if prefix[:-1] else [()]
        out = []
        if prefix and self.parents != "none":
            out = [self.plan(q, j) if self.parents == "solve" else self.memo.get((q, j)) for q in parents]
        return [p for p in (*out, self.warm[j]) if p is not None]

    def _starts(self, prefix: tuple[int, ...], j: int) -> int:
        """Blind nodes carry a fresh search's bound: two starts, unless a lone follower.

        An incremental decision gates its search by ``min_gain``, far above
        the bound errors a second start guards against, so one start does."""
        if prefix or len(self.followers) == 1 or self.parents != "solve":
            return 1
        return BLIND_STARTS

    def cost(self, order: tuple[int, ...]) -> float:
        """Sum of plan costs along a (partial) order."""
        return sum(self.node_cost(order[:i], order[i]) for i in range(len(order)))

    def node_cost(self, prefix: tuple[int, ...], j: int) -> float:
        key = (prefix, j)
        if key in self.kept_cost:
            cost = self.kept_cost[key]
            if cost is None:
                cost = self.kept_cost[key] = self._kept_cost(prefix, j)
            return cost
        return self.plan(prefix, j).cost

    def keep(self, prefix: tuple[int, ...], j: int, plan: Plan) -> None:
        """Place ``j``'s standing plan at this node (no solve); it is costed when a cost is first asked of it.

        A settled set's repair flies its kept plans without asking what the
        order costs; costing each would rank and read every earlier
        player's trajectory at every node of a dense set."""
        self.memo[(prefix, j)] = plan
        self.kept_cost[(prefix, j)] = None

    def _kept_cost(self, prefix: tuple[int, ...], j: int) -> float:
        """A kept plan's cost in this node's problem (its own cost is from when it was solved)."""
        f, plan = self.followers[j], self.memo[(prefix, j)]
        inst = self.planner.problem(f.x0, f.goal, list(self._obstacle_items(prefix, j).values()))
        states = plan.states.copy()
        states[0] = f.x0
        return self.planner.cost(inst, states, inst.shape.clip_controls(plan.controls))

    def lower_bound(self, prefix: tuple[int, ...]) -> float:
        """Placed players' costs plus the unplaced players' cheapest costs seen (blind ones at first)."""
        rest = [j for j in range(len(self.followers)) if j not in prefix]
        return self.cost(prefix) + sum(self.floor.get(j, self.plan((), j).cost) for j in rest)

    def result(
        self,
        order: tuple[int, ...],
        nodes: int,
        capped: bool,
        method: str,
        budget: SolveBudget | None = None,
        standing: Mapping[int, Plan] | None = None,
    ) -> OrderResult:
        """The plans along ``order``, solving the nodes not solved yet.

        Anytime at the player level: once ``budget`` is spent, a player whose
        node still needs a solve and who has a ``standing`` plan flies that plan
        one more step instead (``deferred``; ``capped`` still means a cut search). Its
        plan failed a check against plans that changed, not a safety check, and
        the next step solves it first. Without this, a 16-player set whose
        leaders moved re-solved every failing player in one step, whatever the
        budget.
        """
        plans, deferred = {}, []
        for i, j in enumerate(order):
            key = (order[:i], j)
            if standing and j in standing and key not in self.memo and budget is not None and budget.exhausted:
                self.keep(order[:i], j, standing[j])
                deferred.append(j)
            plans[j] = self.plan(order[:i], j)
        return OrderResult(
            order=order,
            plans=plans,
            cost=lambda: self.cost(order),
            nodes_expanded=nodes,
            capped=capped,
            method=method,
            deferred=tuple(deferred),
        )

    def _obstacle_items(self, prefix: tuple[int, ...], j: int) -> dict[object, Trajectory]:
        """The earlier players ``j`` avoids, keyed by who they are: all of them, or the ``max_obstacles``
        that come closest. Leader ``i`` is ``("leader", i)``; a follower is its own node ``(prefix, id)``.

        Leaders and earlier followers compete for the slots alike, by how far
        inside its band (``d_safe_m + kappa*sigma``) each comes to ``j``'s
        own blind path: a leader across the arena must not take the slot of a
        teammate about to cross ``j``'s path (teammates' plans that no solve
        had weighed against each other set off most safety overrides in dense
        crossings). The ranking (:func:`~policies.planning.plan.nearest`, counted
        in ``check_bytes``) reads the runs of knots its boxes cannot rule out,
        not every candidate whole: on 2 crossings of 32+2 that cut the check
        bytes by a fifth, and the pick is the same.
        """
        items: dict[object, Trajectory] = {("leader", i): lead for i, lead in enumerate(self.leaders)}
        for i in range(len(prefix)):
            items[(prefix[:i], prefix[i])] = self.plan(prefix[:i], prefix[i]).trajectory()
        cfg = self.planner.cfg
        if len(items) > cfg.max_obstacles:
            keys, trajs = list(items), list(items.values())
            picked, nbytes = nearest(self._reference(j), trajs, cfg.kappa, cfg.max_obstacles)
            self.planner.accounting.check_bytes += nbytes
            items = {keys[i]: trajs[i] for i in picked}
        return items

    def _reference(self, j: int) -> Trajectory:
        """``j``'s path without the others, to rank obstacles by: its blind plan if solved, else its warm
        plan, else goal seeking (never a solve of its own: in a 16-player set that was 7 extra solves)."""
        plan = self.memo.get(((), j)) or self.warm[j]
        if plan is not None:
            return plan.trajectory()
        f, planner = self.followers[j], self.planner
        path = rollout_goal_seeking(f.x0, f.goal, planner.bounds, planner.cfg.knot_dt_s, planner.n_knots)[0]
        return Trajectory.certain(path[:, :2])


# --------------------------------------------------------------------------
# searches
# --------------------------------------------------------------------------
def exhaustive_order(
    planner: FollowerPlanner,
    followers: Sequence[FollowerSpec],
    leader: Leaders = None,
    warm: Mapping[int, Plan] | None = None,
    budget: SolveBudget | None = None,
) -> OrderResult:
    """The best order over all permutations, with shared prefixes solved once.

    A tree of F followers has ``sum_{d=1..F} F!/(F-d)!`` nodes (3: 15, 4: 64); the F root
    (blind) nodes take ``BLIND_STARTS`` starts each, so 3 followers cost 18 solves, 4 cost 68.
    Ties keep the lexicographically first order. A ``budget`` that runs out stops the
    enumeration (``capped``), keeping the best order scored so far.
    """
    tree = _GameTree(planner, followers, leader, warm)
    n = len(tree.followers)
    if n == 0:
        return tree.result((), 0, False, "exhaustive")
    costs: dict[tuple[int, ...], float] = {}
    capped = False
    for order in itertools.permutations(range(n)):
        if costs and budget is not None and budget.exhausted:
            capped = True
            break
        costs[order] = tree.cost(order)
    best = min(costs, key=lambda order: (costs[order], order))
    internal = sum(math.perm(n, d) for d in range(n))  # prefixes of length 0..F-1
    result = tree.result(best, internal, capped, "exhaustive")
    result.order_costs = costs
    return result


def branch_and_bound_order(
    planner: FollowerPlanner,
    followers: Sequence[FollowerSpec],
    leader: Leaders = None,
    node_cap: int = DEFAULT_NODE_CAP,
    warm: Mapping[int, Plan] | None = None,
    bound: str = "blind",
    budget: SolveBudget | None = None,
) -> OrderResult:
    """Branch-and-Play: depth-first, best child first, pruned by the blind-cost bound.

    The root's children are the blind plans. The first incumbent is the order
    of blind costs, cheapest first (on 40 random crossing cases it led to
    fewer solves than largest first: 37.7 against 41.0 for four followers).
    Children are visited best first by their bound and pruned against the
    incumbent.

    ``bound="blind"`` (default) is Branch-and-Play's bound: placed costs plus
    the unplaced players' blind costs. ``bound="sibling"`` also uses, once a
    node's children are solved, every unplaced player's plan against that
    node's prefix (any completion places it after the prefix, facing the same
    obstacles and more). It is far tighter (four followers: 37.7 solves
    against 57.5, exhaustive 68) but leans on monotonicity at every depth,
    which a local solver breaks more often than at the root: on 20 random
    four-follower crossings, 19 of 960 deep nodes came out cheaper than their
    parent (by up to 8.6 %), and one decision missed the optimum by 0.55 %.
    The blind bound, with its two-start blind solves, matched exhaustive
    search on every case measured; so it is the default.

    At most ``node_cap`` nodes are expanded (the root counts as one), and none
    once ``budget`` is spent; a capped search returns the best order found,
    with ``capped=True``. ``node_cap=0`` returns the greedy order unchanged.
    """
    node_cap = integer("node_cap", node_cap, 0)
    choice("bound", bound, BOUNDS)
    tree = _GameTree(planner, followers, leader, warm)
    n = len(tree.followers)
    if n == 0:
        return tree.result((), 0, False, "branch_and_bound")
    blind = [tree.plan((), j).cost for j in range(n)]
    greedy = tuple(sorted(range(n), key=lambda j: (blind[j], j)))
    search = _BranchAndBound(tree, node_cap, greedy, tree.cost(greedy), bound == "sibling", budget)
    if n > 1:
        search.visit(())
    return tree.result(search.best_order, search.expanded, search.capped, "branch_and_bound")


class _BranchAndBound:
    def __init__(
        self,
        tree: _GameTree,
        node_cap: int,
        order: tuple[int, ...],
        cost: float,
        sibling_bound: bool,
        budget: SolveBudget | None = None,
    ) -> None:
        self.tree = tree
        self.sibling_bound = sibling_bound
        self.node_cap = node_cap
        self.budget = budget
        self.best_order, self.best_cost = order, cost
        self.expanded = 0
        self.capped = False

    def visit(self, prefix: tuple[int, ...]) -> None:
        if self.expanded >= self.node_cap or (self.budget is not None and self.budget.exhausted):
            self.capped = True
            return
        self.expanded += 1
        tree, n = self.tree, len(self.tree.followers)
        rest = [j for j in range(n) if j not in prefix]
        for j in rest:  # solve every child first: siblings warm-start the next level
            tree.plan(prefix, j)
        # Every completion of a child places each other sibling after `prefix`, so it
        # costs at least that sibling's plan against `prefix` (same obstacles and more).
        sibling_bound = tree.cost(prefix) + sum(tree.plan(prefix, j).cost for j in rest)
        children = sorted((tree.lower_bound((*prefix, j)), j) for j in rest)
        for blind_bound, j in children:
            child = (*prefix, j)
            if len(child) == n:
                if blind_bound < self.best_cost:  # a leaf's bound is its exact cost
                    self.best_order, self.best_cost = child, blind_bound
                continue
            bound = max(blind_bound, sibling_bound) if self.sibling_bound else blind_bound
            if bound >= self.best_cost:
                if bound == blind_bound:
                    break  # children are sorted by their blind bound: the rest cannot do better
                continue
            self.visit(child)
            if self.capped:
                return


def incremental_order(
    planner: FollowerPlanner,
    followers: Sequence[FollowerSpec],
    incumbent: Sequence[int],
    leader: Leaders = None,
    warm: Mapping[int, Plan] | None = None,
    search: bool = True,
    min_gain: float = 0.0,
    node_cap: int = DEFAULT_NODE_CAP,
    budget: SolveBudget | None = None,
    standing: Mapping[int, Plan] | None = None,
    keep_tolerance_m: float | None = None,
) -> OrderResult:
    """Re-decide a changed set from its previous order (the incumbent), searching only where a bound allows.

    With ``standing`` plans and a ``keep_tolerance_m``, the incumbent's
    players keep their plans where those still clear everyone before them
    (as in :func:`repair_order`), so a player joining at the end costs its own
    solves, not one per player.

    ``incumbent`` lists the followers (indices) that kept their place, in their
    previous order; every other follower is inserted into it one at a time
    (:func:`_insert`). With ``search``, a full branch and bound, seeded with
    that order, runs only if its root bound (the sum of blind costs) beats
    the order's cost by more than ``min_gain`` (a fraction of it). Nodes
    start from the caller's ``warm`` plans (the previous plans shifted) and
    from already solved parents, never from extra solves, and blind nodes
    from one start. A member that left
    simply drops out of the order (``search=False``): fewer obstacles.
    """
    tree = _GameTree(planner, followers, leader, warm, parents="memo")
    n = len(tree.followers)
    order = tuple(integer("incumbent", i, 0, n - 1) for i in incumbent)
    if len(set(order)) != len(order):
        fail("incumbent", order, "distinct follower indices")
    budget = budget if budget is not None else SolveBudget.unlimited(planner)
    if standing:
        _keep_standing(tree, order, standing, keep_tolerance_m, check_all=True)
    for new in (j for j in range(n) if j not in order):
        order = _insert(tree, order, new, min_gain, budget)
    cost, capped, expanded, method = tree.cost(order), False, 0, "incremental" if search else "kept"
    if search and sum(planner.cost_floor(f.x0, f.goal) for f in tree.followers) >= cost * (1.0 - min_gain):
        search = False  # not even the closed-form floor leaves a reorder room to gain: no blind solves
    blind_unsolved = sum(((), j) not in tree.memo for j in range(n))
    if search and n > 1 and blind_unsolved > budget.remaining_solves:
        # The bound alone would overrun the budget: deferring would only re-solve the order
        # next step and arrive here again (a 16-player set, every step). The order stands.
        search, method = False, "incremental_unsearched"
    if search and n > 1:
        capped = budget.exhausted
        root = 0.0 if capped else sum(tree.node_cost((), j) for j in range(n))
        if not capped and root < cost * (1.0 - min_gain):
            bnb = _BranchAndBound(tree, node_cap, order, cost, False, budget)
            bnb.visit(())
            order, capped, expanded, method = bnb.best_order, bnb.capped, bnb.expanded, "incremental_search"
    return tree.result(order, expanded, capped, method, budget, standing)


def _insert(tree: _GameTree, order: tuple[int, ...], new: int, min_gain: float, budget: SolveBudget) -> tuple[int, ...]:
    """``order`` with ``new`` inserted where it costs least; the end first, other places only if a bound allows.

    Inserting ``new`` at place ``k`` keeps the players before it and adds an
    obstacle to every player after it, so (at exact optima) it costs at least
    the old order's cost plus ``new``'s cost against ``order[:k]``; one solve
    tells whether place ``k`` can beat the best so far by ``min_gain``.
    """
    best = (*order, new)
    best_cost = tree.cost(best)
    old = tree.cost(order)  # the players of `order` along it: already solved by the line above
    f = tree.followers[new]
    if old + tree.planner.cost_floor(f.x0, f.goal) >= best_cost * (1.0 - min_gain):
        return best  # the closed-form floor already says so: no blind solve
    if old + tree.plan((), new).cost >= best_cost * (1.0 - min_gain):
        return best  # no place can win: `new` costs at least its blind cost anywhere
    for k in reversed(range(len(order))):  # the longest shared prefix first: fewest new solves
        if budget.exhausted:
            break
        if old + tree.plan(order[:k], new).cost >= best_cost * (1.0 - min_gain):
            continue
        cand = (*order[:k], new, *order[k:])
        cand_cost = tree.cost(cand)
        if cand_cost < best_cost:
            best, best_cost = cand, cand_cost
    return best


def repair_order(
    planner: FollowerPlanner,
    followers: Sequence[FollowerSpec],
    order: Sequence[int],
    standing: Mapping[int, Plan],
    leader: Leaders = None,
    warm: Mapping[int, Plan] | None = None,
    keep_tolerance_m: float | None = None,
    check_all: bool = False,
) -> OrderResult:
    """Re-solve along ``order`` from the first follower without a ``standing`` plan on.

    The players before it keep their standing plans (shifted to now); it is
    solved again. With ``keep_tolerance_m``, a later player keeps its
    standing plan too while that plan still clears every earlier player's
    (new or kept) plan and the leaders by ``d_safe_m + kappa*sigma`` less the
    tolerance: one overridden player then costs one solve plus those of the
    players its new plan crosses, not a solve for every player after it (16
    in a 16-player set). ``check_all`` checks the players before it too (the
    leaders' predictions moved since the plans were made). The checks are
    counted (``plan_checks``, ``check_bytes``, ``plans_kept``). Without a
    tolerance, every later player is solved again.
    """
    tree = _GameTree(planner, followers, leader, warm, parents="none")
    order = tuple(order)
    indices = all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in order)
    if not indices or sorted(order) != list(range(len(tree.followers))):  # one left out was never planned
        fail("order", list(order), f"a permutation of the followers' indices 0..{len(tree.followers) - 1}")
    _keep_standing(tree, order, standing, keep_tolerance_m, check_all)
    return tree.result(order, 0, False, "repaired")


def _keep_standing(
    tree: _GameTree, order: tuple[int, ...], standing: Mapping[int, Plan], tolerance_m: float | None, check_all: bool
) -> None:
    """Put the standing plans that may stay along ``order`` into the tree (see :func:`repair_order`)."""
    acct = tree.planner.accounting
    changed = False
    earlier = list(tree.leaders)  # the leaders, then the plans along `order` as far as checks have needed them
    for i, j in enumerate(order):
        plan = standing.get(j)
        if plan is None:
            changed = True
            continue
        if changed or (check_all and tolerance_m is not None):
            if tolerance_m is None:
                continue
            for k in range(len(earlier) - len(tree.leaders), i):
                earlier.append(tree.plan(order[:k], order[k]).trajectory())
            acct.plan_checks += 1
            if not _clears(tree.planner, plan, earlier, tolerance_m):
                changed = True
                continue
            acct.plans_kept += 1
        tree.keep(order[:i], j, plan)


def _clears(planner: FollowerPlanner, plan: Plan, earlier: Sequence[Trajectory], tolerance_m: float) -> bool:
    """Whether a solved, unslacked plan keeps ``d_safe_m + kappa*sigma - tolerance_m`` from each trajectory."""
    if plan.fallback or plan.max_slack > 1e-6:
        return False
    return planner.keeps_clear(plan, earlier, -tolerance_m)


def choose_order(
    planner: FollowerPlanner,
    followers: Sequence[FollowerSpec],
    leader: Leaders = None,
    warm: Mapping[int, Plan] | None = None,
    exhaustive_max: int = 3,
    node_cap: int = DEFAULT_NODE_CAP,
    cache: OrderCache | None = None,
    context: object = None,
    budget: SolveBudget | None = None,
    min_gain: float = 0.0,
    standing: Mapping[int, Plan] | None = None,
    keep_tolerance_m: float | None = None,
) -> OrderResult:
    """The order of a decision: the cached one, an incremental re-decision, or a fresh search.

    With a ``cache``: an interaction set seen before, with its search
    finished, keeps its order (F solves, method ``"cached"``; with
    ``standing`` plans and a ``keep_tolerance_m``, only the players whose
    plans no longer clear everyone before them are solved); a set that
    grew from, shrank from, or changed leaders against a cached one is
    re-decided from that order (:func:`incremental_order`). Otherwise, and
    without a cache: exhaustive search up to ``exhaustive_max`` followers,
    branch and bound beyond. A decision cut by ``budget`` is ``capped``,
    cached unsettled (the next decision continues it) and counted in the
    accounting's ``decision_overruns``; a continuation cut again is cached
    settled. A continuation restarts from the blind nodes of a new step with
    the same budget, so it gets no further than the cut search: in a 6+2
    ``symmetric`` ring the same search was cut at five steps running (100
    solves) while the agents met at the centre.
    """
    exhaustive_max = integer("exhaustive_max", exhaustive_max, 0, MAX_EXHAUSTIVE)
    if budget is not None and not isinstance(budget, SolveBudget):
        fail_type("budget", budget, "a SolveBudget (policies.planning.budget) or None")
    acct = planner.accounting
    cached = cache.get(followers, context) if cache is not None else None
    continuing = cache is not None and cache.cut(followers, context)
    incumbent = cache.incumbent(followers, context) if cache is not None and cached is None else None
    if cached is not None:
        assert cache is not None
        cache.hits += 1
        tree = _GameTree(planner, followers, leader, warm, parents="none")
        if standing:
            _keep_standing(tree, cached, standing, keep_tolerance_m, check_all=True)
        result = tree.result(cached, 0, False, "cached", budget, standing)
        acct.decision_overruns += bool(result.deferred)
        return result
    if incumbent is not None:
        order, search = incumbent
        result = incremental_order(
            planner, followers, order, leader, warm, search, min_gain, node_cap, budget, standing, keep_tolerance_m
        )
    else:
        acct.order_searches += 1
        if len(followers) <= exhaustive_max:
            result = exhaustive_order(planner, followers, leader, warm, budget)
        else:
            result = branch_and_bound_order(planner, followers, leader, node_cap, warm, budget=budget)
    acct.order_searches += result.method == "incremental_search"
    acct.decision_overruns += (result.capped and budget is not None and budget.exhausted) or bool(result.deferred)
    if cache is not None:
        # A search cut twice in a row stops: each step it starts again from the blind nodes
        # with the same budget, so it gets no further than the last one (the best order stands).
        cache.put(followers, result.order, context, settled=not result.capped or continuing)
    return result


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------
def _ids(followers: Sequence[FollowerSpec]) -> list[int]:
    return [f.id for f in followers]


Leaders = Trajectory | Sequence[Trajectory] | None
"""One leader, several (every non-cooperative agent the followers attend), or none."""


def _leaders(planner: FollowerPlanner, followers: Sequence[FollowerSpec], leader: Leaders) -> list[Trajectory]:
    """Validate the inputs; the leaders as a list, fixed obstacles ahead of every follower."""
    if not isinstance(planner, FollowerPlanner):
        fail_type("planner", planner, "a FollowerPlanner")
    for f in followers:
        if not isinstance(f, FollowerSpec):
            fail_type("followers", f, "FollowerSpec objects")
    ids = _ids(followers)
    if len(set(ids)) != len(ids):
        fail("follower ids", ids, "distinct ids")
    leaders = [] if leader is None else [leader] if isinstance(leader, Trajectory) else list(leader)
    for lead in leaders:
        if not isinstance(lead, Trajectory):
            fail_type("leader", lead, "a Trajectory")
        if lead.positions.shape[0] != planner.n_knots + 1:
            fail("leader knots", lead.positions.shape[0], f"the planner's n_knots + 1 = {planner.n_knots + 1}")
    if len(leaders) > planner.cfg.max_obstacles:
        fail("leaders", f"{len(leaders)} leaders", f"at most the planner's max_obstacles = {planner.cfg.max_obstacles}")
    return leaders


def _warm_by_index(followers: Sequence[FollowerSpec], warm: Mapping[int, Plan] | None) -> dict[int, Plan | None]:
    """Each follower's caller warm plan: its spec's, else ``warm[index]`` (the keys of ``OrderResult.plans``)."""
    warm = warm or {}
    for key, plan in warm.items():
        integer("warm key", key, 0, len(followers) - 1)
        if not isinstance(plan, Plan):
            fail_type(f"warm[{key}]", plan, "a Plan")
    return {i: f.warm if f.warm is not None else warm.get(i) for i, f in enumerate(followers)}
