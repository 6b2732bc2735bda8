"""The team's live plans: who flies which plan since when, and what it says about the future."""

from __future__ import annotations

import math

import numpy as np

from darrms_env import THETA
from policies.planning import Plan, shift_plan


class TeamPlans:
    """Each agent's current plan and the step it started at (``dt_s``: the env's step)."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self._plans: dict[str, tuple[Plan, int]] = {}

    def plan(self, agent: str | None) -> Plan | None:
        entry = self._plans.get(agent) if agent is not None else None
        return entry[0] if entry is not None else None

    def store(self, agent: str, plan: Plan, step: int) -> None:
        self._plans[agent] = (plan, step)

    def drop(self, agent: str) -> None:
        self._plans.pop(agent, None)

    def start_state(self, agent: str, pose: np.ndarray) -> np.ndarray:
        """The pose with its heading unwrapped near the previous plan's, so warm starts stay close."""
        entry = self._plans.get(agent)
        if entry is None:
            return pose
        ref = entry[0].states[0, THETA]
        out = pose.copy()
        out[THETA] = ref + math.remainder(pose[THETA] - ref, 2 * math.pi)
        return out

    def warm(self, agent: str, step: int) -> Plan | None:
        """The agent's plan shifted to now, as a warm start; ``None`` without one."""
        entry = self._plans.get(agent)
        if entry is None:
            return None
        plan, start = entry
        return shift_plan(plan, int(round((step - start) * self.dt_s / plan.knot_dt_s)))

    def control(self, agent: str, step: int) -> np.ndarray | None:
        """This step's planned control; ``None`` without a plan or past its end."""
        entry = self._plans.get(agent)
        if entry is None:
            return None
        plan, start = entry
        k = int((step - start) * self.dt_s / plan.knot_dt_s + 1e-9)
        return plan.controls[k] if k < plan.n_knots else None  # a fallback plan is flown like any other

    def positions(self, agent: str | None, step: int, t: np.ndarray) -> np.ndarray | None:
        """An agent's planned positions ``t`` seconds from now, or ``None`` without a live plan."""
        entry = self._plans.get(agent) if agent is not None else None
        if entry is None:
            return None
        plan, start = entry
        knots = np.arange(plan.n_knots + 1) * plan.knot_dt_s
        when = (step - start) * self.dt_s + t
        if when[-1] > knots[-1]:
            return None
        pos = plan.positions()
        return np.column_stack([np.interp(when, knots, pos[:, 0]), np.interp(when, knots, pos[:, 1])])
