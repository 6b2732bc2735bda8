"""The anytime budget of one team decision: solves (deterministic), optionally wall-clock milliseconds.

A decision that reaches its budget returns the best order found so far and
says so (``OrderResult.capped``); the caller defers the rest to the next step.
The default unit is solves, counted in the planner's accounting, so records
stay deterministic; ``limit_ms`` is an option for real-time use and makes
records depend on the machine.
"""

from __future__ import annotations

import math
import time

from darrms_env.checks import integer, real
from policies.base import ComputeAccounting


class SolveBudget:
    """Solves (and optionally milliseconds) one team decision may still spend."""

    def __init__(self, accounting: ComputeAccounting, limit_solves: int | None = None, limit_ms: float | None = None):
        self.accounting = accounting
        self.limit_solves = math.inf if limit_solves is None else integer("limit_solves", limit_solves, 1)
        self.limit_ms = math.inf if limit_ms is None else real("limit_ms", limit_ms, 0.0)
        self._solves0 = accounting.solves
        self._t0 = time.perf_counter()

    @classmethod
    def unlimited(cls, accounting: ComputeAccounting) -> SolveBudget:
        return cls(accounting)

    @property
    def spent_solves(self) -> int:
        return self.accounting.solves - self._solves0

    @property
    def remaining_solves(self) -> float:
        """Solves still allowed (``inf`` without a solve limit; the clock is not foreseen)."""
        return max(self.limit_solves - self.spent_solves, 0)

    @property
    def exhausted(self) -> bool:
        if self.spent_solves >= self.limit_solves:
            return True
        return self.limit_ms < math.inf and (time.perf_counter() - self._t0) * 1e3 >= self.limit_ms
