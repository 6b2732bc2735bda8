"""Scripted behaviours of the non-cooperative agents.

They are part of the world, not of any team policy: ``straight`` drives to its
goal at cruise speed ignoring everyone; ``erratic`` does the same under random
speed and turn perturbations. (``external`` agents take actions instead, so
they have no driver here.)
"""

from __future__ import annotations

import numpy as np

from darrms_env.config import DarrmsConfig
from darrms_env.control import goal_seeking_controls
from darrms_env.dynamics import ControlBounds


class NoncoopDriver:
    """Controls for all scripted non-cooperative agents, from their own seeded stream."""

    def __init__(self, cfg: DarrmsConfig, rng: np.random.Generator) -> None:
        self._cfg = cfg
        self._bounds = ControlBounds.from_config(cfg)
        self._rng = rng
        self._speed_offset = np.zeros(cfg.n_noncoop)
        self._turn_offset = np.zeros(cfg.n_noncoop)

    def controls(self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int) -> np.ndarray:
        """Controls ``(len(which), 2)`` for the non-cooperative agents ``which`` (0-based among them)."""
        cfg = self._cfg
        cruise = np.full(len(states), cfg.noncoop_speed)
        if cfg.noncoop_behavior == "erratic":
            if step % cfg.erratic_period == 0:
                # Drawn for every agent, alive or not, so the stream does not depend on who is left.
                self._speed_offset = self._rng.normal(0.0, cfg.erratic_speed_std, cfg.n_noncoop)
                self._turn_offset = self._rng.normal(0.0, cfg.erratic_turn_std, cfg.n_noncoop)
            cruise = np.clip(cruise + self._speed_offset[which], 0.0, cfg.v_max)
        u = goal_seeking_controls(states, goals, cruise, self._bounds)
        if cfg.noncoop_behavior == "erratic":
            u[:, 1] += self._turn_offset[which]
        return u
