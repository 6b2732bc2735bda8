"""``straight``: drive to the goal at cruise speed, ignoring everyone."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from darrms_env.control import goal_seeking_controls
from darrms_env.dynamics import ControlBounds

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class Straight:
    """The goal-seeking law at ``noncoop_speed``; the random stream is not used."""

    scripted = True

    def __init__(self, cfg: DarrmsConfig, rng: np.random.Generator) -> None:
        del rng
        self._speed = cfg.noncoop_speed
        self._bounds = ControlBounds.from_config(cfg)

    def controls(
        self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int, coop_states: np.ndarray
    ) -> np.ndarray:
        return goal_seeking_controls(states, goals, self._speed, self._bounds)
