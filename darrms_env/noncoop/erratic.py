"""``erratic``: drive to the goal under random speed and turn-rate perturbations."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from darrms_env.actions import OMEGA
from darrms_env.control import goal_seeking_controls
from darrms_env.dynamics import ControlBounds

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class Erratic:
    """Every ``erratic_period`` steps, fresh Gaussian offsets of cruise speed and turn rate."""

    scripted = True

    def __init__(self, cfg: DarrmsConfig, rng: np.random.Generator) -> None:
        self._cfg = cfg
        self._bounds = ControlBounds.from_config(cfg)
        self._rng = rng
        self._speed_offset = np.zeros(cfg.n_noncoop)
        self._turn_offset = np.zeros(cfg.n_noncoop)

    def controls(
        self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int, coop_states: np.ndarray
    ) -> np.ndarray:
        cfg = self._cfg
        if step % cfg.erratic_period == 0:
            # Drawn for every agent, alive or not, so the stream does not depend on who is left.
            # Speed first, then turn: the order is part of every seeded record.
            self._speed_offset = self._rng.normal(0.0, cfg.erratic_speed_std, cfg.n_noncoop)
            self._turn_offset = self._rng.normal(0.0, cfg.erratic_turn_std, cfg.n_noncoop)
        cruise = np.clip(np.full(len(states), cfg.noncoop_speed) + self._speed_offset[which], 0.0, cfg.v_max)
        u = goal_seeking_controls(states, goals, cruise, self._bounds)
        u[:, OMEGA] += self._turn_offset[which]
        return u
