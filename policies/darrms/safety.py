"""The every-step safety check: a last-resort override of a plan that would come too close to anyone perceived."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, step
from policies.darrms.perception import Neighbour
from policies.planning.plan import rollout
from policies.prediction import Prediction


class SafetyCheck:
    """Checks an agent's next ``horizon_s`` against everyone it perceives.

    Its own path and attended teammates' come from their plans (messages). A
    tracked non-cooperative agent's path is its track's *filtered* prediction,
    and the limit grows by ``kappa`` times the track's estimation sigma (the
    filtered state's own uncertainty carried forward,
    :meth:`Prediction.estimation_sigma`); anyone else is extrapolated from the
    raw reading at constant velocity, with the limit grown by ``kappa`` times
    that reading's stated noise carried forward. Process noise (future
    manoeuvres) is not added: the check re-runs every step and the planner's
    band carries it.

    When the path comes within the env's collision distance plus ``margin_m``
    (plus that growth), the constant control among {brake, hold, accelerate} x
    {left, straight, right} that keeps the largest clearance takes over;
    braking alone would leave the agent in the way of a non-cooperative agent
    that drives at it.
    """

    def __init__(self, cfg: DarrmsConfig, horizon_s: float, margin_m: float, *, kappa: float, knot_dt_s: float) -> None:
        self.enabled = horizon_s != 0
        self.dt_s = cfg.dt
        self.steps = max(1, int(round(horizon_s / cfg.dt)))
        self.t = np.arange(1, self.steps + 1) * cfg.dt
        self.limit_m = cfg.collision_distance + margin_m
        self.kappa, self.knot_dt_s = kappa, knot_dt_s
        # sqrt(tr) of a raw reading's error carried t seconds: 2-D position and velocity noise.
        self.raw_sigma = np.sqrt(2 * cfg.pos_noise_std**2 + 2 * (self.t * cfg.vel_noise_std) ** 2)
        self.bounds = ControlBounds.from_config(cfg)
        self.candidates = np.array(
            [[a, w] for a in (cfg.a_min, 0.0, cfg.a_max) for w in (-cfg.omega_max, 0.0, cfg.omega_max)]
        )

    def others(
        self,
        seen: list[Neighbour],
        planned: Callable[[Neighbour], np.ndarray | None],
        tracked: Callable[[Neighbour], Prediction | None],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Everyone's expected path ``(m, steps, 2)`` at :attr:`t` and the limit's growth ``(m, steps)``, metres.

        ``planned(n)``: a teammate's planned positions at :attr:`t` (a message), or ``None``;
        ``tracked(n)``: the agent's track of ``n`` this step, or ``None``.
        """
        paths, grow = np.empty((len(seen), self.steps, 2)), np.zeros((len(seen), self.steps))
        for i, n in enumerate(seen):
            plan = planned(n)
            if plan is not None:
                paths[i] = plan
                continue
            pred = tracked(n)
            if pred is not None:
                paths[i] = pred.path(self.t, self.knot_dt_s)
                grow[i] = self.kappa * pred.estimation_sigma(self.t)
            else:
                paths[i] = n.pos + self.t[:, None] * n.vel
                grow[i] = self.kappa * self.raw_sigma
        return paths, grow

    def override(
        self,
        pose: np.ndarray,
        u: np.ndarray,
        mine: np.ndarray | None,
        others: np.ndarray,
        grow: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """``None`` if the path keeps clear of ``others`` ``(m, steps, 2)``; else the best evasive control.

        ``mine`` is the agent's planned path at ``self.t``, or ``None`` to hold ``u``;
        ``grow`` ``(m, steps)`` widens the limit per other and step (uncertainty).
        """
        grow = np.zeros(others.shape[:2]) if grow is None else grow
        if mine is None:
            mine = self.paths(pose, u[None])[0]
        if _min_gap(mine, others, grow) >= self.limit_m:
            return None
        clear = [_min_gap(p, others, grow) for p in self.paths(pose, self.candidates)]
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


def _min_gap(path: np.ndarray, others: np.ndarray, grow: np.ndarray) -> float:
    """Smallest distance, less the limit's growth, between ``path`` ``(steps, 2)`` and ``others`` ``(m, steps, 2)``."""
    return float(np.min(np.linalg.norm(others - path[None], axis=-1) - grow))
