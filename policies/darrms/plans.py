"""The team's live plans: who flies which plan since when, and what it says about the future."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from darrms_env import THETA
from policies.planning import Plan, advance_plan


class TeamPlans:
    """Each agent's current plan and the step it started at (``dt_s``: the env's step)."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self._plans: dict[str, tuple[Plan, int]] = {}
        self._read: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        """Each agent's last :meth:`positions` answer (step, times, path): every neighbour's safety check asks it."""

    def plan(self, agent: str | None) -> Plan | None:
        entry = self._plans.get(agent) if agent is not None else None
        return entry[0] if entry is not None else None

    def store(self, agent: str, plan: Plan, step: int) -> None:
        self._plans[agent] = (plan, step)
        self._read.pop(agent, None)

    def drop(self, agent: str) -> None:
        self._plans.pop(agent, None)
        self._read.pop(agent, None)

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
        """The agent's plan advanced to now (a warm start, or the standing plan a repair keeps); ``None`` without one."""
        entry = self._plans.get(agent)
        if entry is None:
            return None
        plan, start = entry
        return advance_plan(plan, (step - start) * self.dt_s)

    def remaining_s(self, agent: str, step: int) -> float:
        """Seconds of the agent's plan still ahead of it (0 without one)."""
        entry = self._plans.get(agent)
        if entry is None:
            return 0.0
        plan, start = entry
        return plan.n_knots * plan.knot_dt_s - (step - start) * self.dt_s

    def control(self, agent: str, step: int) -> np.ndarray | None:
        """This step's planned control; ``None`` without a plan or past its end."""
        entry = self._plans.get(agent)
        if entry is None:
            return None
        plan, start = entry
        k = int((step - start) * self.dt_s / plan.knot_dt_s + 1e-9)
        return plan.controls[k] if k < plan.n_knots else None  # a fallback plan is flown like any other

    def positions(self, agent: str | None, step: int, t: np.ndarray) -> np.ndarray | None:
        """An agent's planned positions ``t`` seconds from now, or ``None`` without a plan.

        Past the plan's end the agent is taken on at its last knot's speed and
        heading. A kept plan is up to ``keep_horizon_s`` from its end at a
        replan, so a check looking ``safety_horizon_s`` ahead used to find no
        plan for the rest of that period: its agent was then judged by holding
        this step's control (a turn, held for 2 s, is a circle) and by its
        teammates from a noisy reading, which set off most overrides among
        linked teammates in dense crossings.

        The answer is read-only, and asked again for the same step and the
        same ``t`` array it is the same array.
        """
        entry = self._plans.get(agent) if agent is not None else None
        if entry is None:
            return None
        last = self._read.get(agent)
        if last is not None and last[0] == step and last[1] is t:
            return last[2]
        plan, start = entry
        knots = np.arange(plan.n_knots + 1) * plan.knot_dt_s
        when = (step - start) * self.dt_s + t
        pos = plan.positions()
        out = np.column_stack([np.interp(when, knots, pos[:, 0]), np.interp(when, knots, pos[:, 1])])
        beyond = when > knots[-1]
        if beyond.any():
            v, theta = plan.states[-1, 2], plan.states[-1, THETA]
            out[beyond] += np.outer(when[beyond] - knots[-1], v * np.array([np.cos(theta), np.sin(theta)]))
        out.flags.writeable = False
        self._read[agent] = (step, t, out)
        return out

    def keeps_margin(
        self, members: list[str], pose: dict[str, np.ndarray], leaders: list, step: int, rule: KeepRule
    ) -> tuple[bool, int]:
        """Whether every member's standing plan still keeps its margin against the latest predictions.

        A plan is kept only if it still covers ``rule.horizon_s``, was not a
        fallback or slacked, the agent is within ``rule.drift_m`` of it, and it
        stays ``d_safe_m + kappa*sigma`` from each leader's prediction and
        ``d_safe_m`` from every other member's plan over their common future,
        less ``rule.tolerance_m``.
        Returns ``(kept, bytes read)``; the bytes are the plans' positions and
        the predictions compared.
        """
        paths, nbytes = [], 0
        for a in members:
            path = self._standing_path(a, pose[a], step, rule)
            if path is None:
                return False, nbytes
            paths.append(path)
            nbytes += path.nbytes
        n = min(len(p) for p in paths)
        for lead in leaders:
            m = min(n, lead.positions.shape[0])
            need = rule.d_safe_m - rule.tolerance_m + rule.kappa * lead.sigma[:m]
            nbytes += lead.positions[:m].nbytes + lead.sigma[:m].nbytes
            if any(np.any(np.linalg.norm(p[:m] - lead.positions[:m], axis=1) < need) for p in paths):
                return False, nbytes
        for i, p in enumerate(paths):
            for q in paths[i + 1 :]:
                if np.any(np.linalg.norm(p[:n] - q[:n], axis=1) < rule.d_safe_m - rule.tolerance_m):
                    return False, nbytes
        return True, nbytes

    def _standing_path(self, agent: str, pose: np.ndarray, step: int, rule: KeepRule) -> np.ndarray | None:
        """The agent's plan from now on at its knots, if it is fit to keep; else ``None``."""
        entry = self._plans.get(agent)
        if entry is None:
            return None
        plan, start = entry
        if plan.fallback or plan.max_slack > 1e-6:
            return None
        remaining_s = self.remaining_s(agent, step)
        if remaining_s < rule.horizon_s - 1e-9:
            return None
        t = np.arange(int(remaining_s / plan.knot_dt_s + 1e-9) + 1) * plan.knot_dt_s
        path = self.positions(agent, step, t)
        if path is None or float(np.linalg.norm(path[0] - pose[:2])) > rule.drift_m:
            return None
        return path


@dataclass(frozen=True)
class KeepRule:
    """When a standing plan is kept instead of re-solved at the period (event-triggered re-solves)."""

    horizon_s: float
    drift_m: float
    d_safe_m: float
    kappa: float
    tolerance_m: float
