"""The Stackelberg planner: plans and trajectories, the follower NLP, its backends and the order of play.

- :mod:`~policies.planning.plan`: :class:`Plan`, :class:`Trajectory` (the one
  obstacle type from the prediction to the NLP), the one rollout, shifting.
- :mod:`~policies.planning.nlp`: the NLP's layout, symbols, cost and
  constraints (the safety row written once), compiled per shape.
- :mod:`~policies.planning.backends`: per-backend options, warm starts, status.
- :mod:`~policies.planning.solver_cache`: the solvers compiled to C once per machine.
- :mod:`~policies.planning.follower`: :class:`FollowerPlanner`, the run-time solve.
- :mod:`~policies.planning.ordering`: the order of play (exhaustive, Branch-and-Play).
"""

from policies.planning import solver_cache
from policies.planning.backends import BACKENDS, DUAL_WARM_START
from policies.planning.budget import SolveBudget
from policies.planning.config import PlannerConfig
from policies.planning.follower import FollowerPlanner
from policies.planning.nlp import compiled_problem, safety_margin
from policies.planning.ordering import (
    BLIND_STARTS,
    BOUNDS,
    DEFAULT_NODE_CAP,
    MAX_EXHAUSTIVE,
    FollowerSpec,
    OrderCache,
    OrderResult,
    branch_and_bound_order,
    choose_order,
    exhaustive_order,
    incremental_order,
    repair_order,
)
from policies.planning.plan import (
    Plan,
    Trajectory,
    advance_plan,
    replay,
    rollout,
    rollout_goal_seeking,
    shift_plan,
)

__all__ = [
    "BACKENDS",
    "BLIND_STARTS",
    "BOUNDS",
    "DEFAULT_NODE_CAP",
    "MAX_EXHAUSTIVE",
    "DUAL_WARM_START",
    "FollowerPlanner",
    "FollowerSpec",
    "OrderCache",
    "OrderResult",
    "Plan",
    "PlannerConfig",
    "SolveBudget",
    "Trajectory",
    "advance_plan",
    "branch_and_bound_order",
    "choose_order",
    "compiled_problem",
    "exhaustive_order",
    "incremental_order",
    "repair_order",
    "replay",
    "rollout",
    "rollout_goal_seeking",
    "safety_margin",
    "shift_plan",
    "solver_cache",
]
