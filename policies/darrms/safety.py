"""The every-step safety check: a last-resort override of a plan that would come too close to anyone perceived."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, step
from policies.darrms.perception import Neighbour
from policies.planning.plan import rollout

URGENCY_M_S = 2.0
"""Metres of clearance credited per second ahead when choosing an evasive control."""


class SafetyCheck:
    """Checks an agent's next ``horizon_s`` against everyone it perceives.

    Its own path and attended teammates' come from their plans (messages).
    Everyone else is extrapolated at constant velocity: a tracked
    non-cooperative agent from its track's *filtered* position and velocity
    (read from the filter's state, so the every-step check makes no
    prediction and costs no bytes beyond the track's), not the raw noisy
    reading; a teammate without a live plan, which no track filters, from its
    reading.

    The limit is *not* widened by the track's uncertainty. Measured at 5 m and
    5 m/s sensor noise (100 scenarios): widening it by the planner's kappa times
    the track's estimation sigma (15.8 m at 2 s for a new track) set off
    overrides against agents 30 m away; teammates overriding one another's plans
    at once then collided in 4 episodes, and in none of those 4 without the
    widening. The planner's band (``d_safe + kappa * sigma``) carries the
    uncertainty; this check is the last resort.

    When the path comes within the env's collision distance plus ``margin_m``,
    the constant control among {brake, hold, accelerate} x {left, straight,
    right} that keeps the largest clearance takes over; braking alone would
    leave the agent in the way of a non-cooperative agent that drives at it.
    """

    def __init__(self, cfg: DarrmsConfig, horizon_s: float, margin_m: float) -> None:
        self.enabled = horizon_s != 0
        self.dt_s = cfg.dt
        self.steps = max(1, int(round(horizon_s / cfg.dt)))
        self.t = np.arange(1, self.steps + 1) * cfg.dt
        self.limit_m = cfg.collision_distance + margin_m
        # An evasive control is chosen by its clearance with later steps credited URGENCY_M_S per second:
        # a brush 1.5 s ahead leaves replans to deal with it, one in 0.3 s does not. Scored flat, a crowd's
        # far brushes outweighed the neighbour closing now.
        self.urgency = URGENCY_M_S * self.t
        self.bounds = ControlBounds.from_config(cfg)
        self.candidates = np.array(
            [[a, w] for a in (cfg.a_min, 0.0, cfg.a_max) for w in (-cfg.omega_max, 0.0, cfg.omega_max)]
        )

    def others(
        self,
        seen: list[Neighbour],
        planned: Callable[[Neighbour], np.ndarray | None],
        tracked: Callable[[Neighbour], tuple[np.ndarray, np.ndarray] | None],
    ) -> np.ndarray:
        """Everyone's expected path ``(m, steps, 2)`` at :attr:`t`, metres.

        ``planned(n)``: a teammate's planned positions at :attr:`t` (a message), or ``None``;
        ``tracked(n)``: the agent's filtered position and velocity of ``n`` this step, or ``None``.
        """
        paths = np.empty((len(seen), self.steps, 2))
        for i, n in enumerate(seen):
            plan = planned(n)
            if plan is not None:
                paths[i] = plan
                continue
            est = tracked(n)
            pos, vel = est if est is not None else (n.pos, n.vel)
            paths[i] = pos + self.t[:, None] * vel
        return paths

    def override(
        self, pose: np.ndarray, u: np.ndarray, mine: np.ndarray | None, others: np.ndarray
    ) -> np.ndarray | None:
        """``None`` if the path keeps clear of ``others`` ``(m, steps, 2)``; else the best evasive control.

        ``mine`` is the agent's planned path at ``self.t``, or ``None`` to hold ``u``.
        """
        if mine is None:
            mine = self.paths(pose, u[None])[0]
        if _min_gap(mine, others) >= self.limit_m:
            return None
        return self.evasive(pose, others)

    def evasive(self, pose: np.ndarray, others: np.ndarray) -> np.ndarray:
        """The candidate control whose path keeps the largest (urgency-credited) clearance from ``others``."""
        clear = [_min_gap(p, others, self.urgency) for p in self.paths(pose, self.candidates)]
        return self.candidates[int(np.argmax(clear))]

    def paths(self, pose: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """``(c, steps, 2)`` positions holding each of ``c`` controls, through the shared dynamics."""
        states, _ = rollout(
            np.repeat(pose[None], len(controls), axis=0),
            lambda _k, _s: controls,
            self.steps,
            lambda s, u: (u, step(s, u, self.bounds, self.dt_s)),
        )
        return np.ascontiguousarray(states[1:, :, :2].transpose(1, 0, 2))


def _min_gap(path: np.ndarray, others: np.ndarray, credit: np.ndarray | float = 0.0) -> float:
    """Smallest distance between ``path`` ``(steps, 2)`` and any of ``others`` ``(m, steps, 2)``, each step's
    plus its ``credit`` (metres)."""
    return float(np.min(np.linalg.norm(others - path[None], axis=-1) + credit))
