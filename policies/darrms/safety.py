"""The every-step safety check: a last-resort override of a plan that would come too close to anyone perceived."""

from __future__ import annotations

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, step
from policies.planning.plan import rollout


class SafetyCheck:
    """Checks an agent's next ``horizon_s`` against everyone it perceives.

    Its own path and attended teammates' come from their plans (messages),
    others' from constant velocity. When the path comes within the env's
    collision distance plus ``margin_m``, the constant control among {brake,
    hold, accelerate} x {left, straight, right} that keeps the largest
    clearance takes over; braking alone would leave the agent in the way of a
    non-cooperative agent that drives at it.
    """

    def __init__(self, cfg: DarrmsConfig, horizon_s: float, margin_m: float) -> None:
        self.enabled = horizon_s != 0
        self.dt_s = cfg.dt
        self.steps = max(1, int(round(horizon_s / cfg.dt)))
        self.t = np.arange(1, self.steps + 1) * cfg.dt
        self.limit_m = cfg.collision_distance + margin_m
        self.bounds = ControlBounds.from_config(cfg)
        self.candidates = np.array(
            [[a, w] for a in (cfg.a_min, 0.0, cfg.a_max) for w in (-cfg.omega_max, 0.0, cfg.omega_max)]
        )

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
        clear = [_min_gap(p, others) for p in self.paths(pose, self.candidates)]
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


def _min_gap(path: np.ndarray, others: np.ndarray) -> float:
    """Smallest distance between ``path`` ``(steps, 2)`` and any of ``others`` ``(m, steps, 2)``."""
    return float(np.min(np.linalg.norm(others - path[None], axis=-1)))
