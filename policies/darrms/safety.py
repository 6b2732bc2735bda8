"""The every-step safety check: a last-resort override of a plan that would come too close to anyone perceived."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, hold_controls
from policies.darrms.perception import Neighbour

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
    A tracked agent that is turning is extrapolated along its arc (its track's
    turn rate, shrunk by its noise): along the straight line, an erratic driver
    that kept turning ran into the gap the evasion had picked.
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
        self.omega_max = cfg.omega_max  # every agent of the world is a unicycle of the same bounds

    def warm_up(self) -> None:
        """Compile (or load) the env's rollout kernel now, outside any timed act(): in a fresh checkout numba
        compiled it inside the first decision, which then read 6 to 13 s of CPU (16+2, two workers)."""
        if self.enabled:
            self.paths(np.zeros(4), self.candidates[:1])

    def others(
        self,
        seen: list[Neighbour],
        planned: Callable[[Neighbour], np.ndarray | None],
        tracked: Callable[[Neighbour], tuple[np.ndarray, np.ndarray, float] | None],
    ) -> np.ndarray:
        """Everyone's expected path ``(m, steps, 2)`` at :attr:`t`, metres.

        ``planned(n)``: a teammate's planned positions at :attr:`t` (a message), or ``None``;
        ``tracked(n)``: the agent's filtered position, velocity and turn rate of ``n`` this step, or ``None``.
        """
        paths = np.empty((len(seen), self.steps, 2))
        for i, n in enumerate(seen):
            plan = planned(n)
            if plan is not None:
                paths[i] = plan
                continue
            est = tracked(n)
            pos, vel, omega = est if est is not None else (n.pos, n.vel, 0.0)
            omega = float(np.clip(omega, -self.omega_max, self.omega_max))
            paths[i] = _arc(pos, vel, omega, self.t) if omega else pos + self.t[:, None] * vel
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
        """The candidate control whose path keeps the largest urgency-credited clearance from ``others``."""
        return self.candidates[int(np.argmax(self._clearances(self.paths(pose, self.candidates), others)))]

    def joint(
        self, pose_a: np.ndarray, others_a: np.ndarray, pose_b: np.ndarray, others_b: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Two agents' evasive controls chosen together: the pair of candidates whose worst clearance, from
        each other and from everyone else (urgency-credited), is largest. ``others_*`` leave the partner out."""
        paths_a, paths_b = self.paths(pose_a, self.candidates), self.paths(pose_b, self.candidates)
        mutual = (np.linalg.norm(paths_a[:, None] - paths_b[None], axis=-1) + self.urgency).min(axis=-1)
        score = np.minimum(mutual, self._clearances(paths_a, others_a)[:, None])
        score = np.minimum(score, self._clearances(paths_b, others_b)[None, :])
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        return self.candidates[i], self.candidates[j]

    @property
    def candidate_paths_nbytes(self) -> int:
        """Bytes of one agent's candidate paths, as a pair choosing jointly exchanges them."""
        return len(self.candidates) * self.steps * 2 * 8

    def _clearances(self, paths: np.ndarray, others: np.ndarray) -> np.ndarray:
        """``(c,)`` each candidate path's smallest urgency-credited distance to ``others`` (``inf``: no one)."""
        if not len(others):
            return np.full(len(paths), np.inf)
        return np.array([_min_gap(p, others, self.urgency) for p in paths])

    def paths(self, pose: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """``(c, steps, 2)`` positions holding each of ``c`` controls, through the shared dynamics."""
        states = hold_controls(
            np.repeat(pose[None], len(controls), axis=0), controls, self.steps, self.bounds, self.dt_s
        )
        return np.ascontiguousarray(states[1:, :, :2].transpose(1, 0, 2))


def _arc(pos: np.ndarray, vel: np.ndarray, omega: float, t: np.ndarray) -> np.ndarray:
    """``(len(t), 2)`` positions of a unicycle at ``pos`` moving at ``vel`` and turning at ``omega`` (rad/s)."""
    v, theta = float(np.hypot(*vel)), float(np.arctan2(vel[1], vel[0]))
    turn = theta + omega * t
    return pos + (v / omega) * np.stack([np.sin(turn) - np.sin(theta), np.cos(theta) - np.cos(turn)], axis=1)


def _min_gap(path: np.ndarray, others: np.ndarray, credit: np.ndarray | float = 0.0) -> float:
    """Smallest distance between ``path`` ``(steps, 2)`` and any of ``others`` ``(m, steps, 2)``, each step's
    plus its ``credit`` (metres)."""
    return float(np.min(np.linalg.norm(others - path[None], axis=-1) + credit))
