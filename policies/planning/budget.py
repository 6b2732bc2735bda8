"""The anytime budget of one team decision: solves and solver work (deterministic), optionally milliseconds.

A decision that reaches its budget returns the best order found so far and
says so (``OrderResult.capped``); the caller defers the rest to the next step.
The default units are counted by the planner, so records stay deterministic;
``limit_ms`` is an option for real-time use and makes records depend on the
machine.

A count of solves alone does not bound CPU: at 16 + 2 agents a solve against
8 obstacles took 7x the CPU of a blind one (8.1 against 1.2 ms, 3.4x the
iterations at 2.0x the cost each). So each solve is also charged its
:func:`solve_work`, which tracks a step's CPU far better (correlation 0.96
against 0.83 for the solve count over 527 deciding steps; benchmarks in the
README).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from darrms_env.checks import integer, real

if TYPE_CHECKING:
    from policies.planning.follower import FollowerPlanner

WORK_ROW_ITERATIONS = 40
"""Iterations x obstacle rows that cost about as much as one solve's fixed part (its seeds, checks and
call); fitted on the 16 + 2 steps above (step CPU = 10.4 ms + 1.98 ms per unit, R^2 0.93)."""


def solve_work(iterations: int, n_obstacles: int) -> int:
    """One solve's work in iteration-rows: its fixed part plus its obstacle rows' iterations.

    An integer, so the planner's running sum and a budget's differences of it are
    exact whatever episodes ran before (floats would round by history).
    """
    return WORK_ROW_ITERATIONS + iterations * n_obstacles


class SolveBudget:
    """Solves, solver work (and optionally milliseconds) one team decision may still spend."""

    def __init__(
        self,
        planner: FollowerPlanner,
        limit_solves: int | None = None,
        limit_ms: float | None = None,
        limit_work: float | None = None,
    ):
        self.planner = planner
        self.limit_solves = math.inf if limit_solves is None else integer("limit_solves", limit_solves, 1)
        self.limit_ms = math.inf if limit_ms is None else real("limit_ms", limit_ms, 0.0)
        self.limit_work = math.inf if limit_work is None else real("limit_work", limit_work, 1.0)
        """In units of a small solve (:data:`WORK_ROW_ITERATIONS` iteration-rows)."""
        self._solves0 = planner.accounting.solves
        self._work0 = planner.work
        self._t0 = time.perf_counter()

    @classmethod
    def unlimited(cls, planner: FollowerPlanner) -> SolveBudget:
        return cls(planner)

    @property
    def spent_solves(self) -> int:
        return self.planner.accounting.solves - self._solves0

    @property
    def spent_work(self) -> float:
        """Work spent, in units of a small solve."""
        return (self.planner.work - self._work0) / WORK_ROW_ITERATIONS

    @property
    def remaining_solves(self) -> float:
        """Solves still allowed; the work's share at this decision's mean work per solve so far
        (a small solve's before its first), so no other episode's history enters
        (``inf`` without limits; the clock is not foreseen)."""
        left = max(self.limit_solves - self.spent_solves, 0)
        if self.limit_work < math.inf:
            per_solve = self.spent_work / self.spent_solves if self.spent_solves else 1.0
            left = min(left, max(self.limit_work - self.spent_work, 0.0) / per_solve)
        return left

    @property
    def exhausted(self) -> bool:
        if self.spent_solves >= self.limit_solves or self.spent_work >= self.limit_work:
            return True
        return self.limit_ms < math.inf and (time.perf_counter() - self._t0) * 1e3 >= self.limit_ms
