"""``pursuit``: chase the nearest living cooperative agent at cruise speed; a hostile driver."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from darrms_env.control import goal_seeking_controls
from darrms_env.dynamics import XY, ControlBounds

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class Pursuit:
    """The goal-seeking law at ``noncoop_speed``, aimed at the nearest living cooperative agent's position.

    The target is re-chosen every step, so a pursuer switches to whoever is
    nearest now. With no cooperative agent left it drives to its own goal.
    The random stream is not used.
    """

    scripted = True

    def __init__(self, cfg: DarrmsConfig, rng: np.random.Generator) -> None:
        del rng
        self._speed = cfg.noncoop_speed
        self._bounds = ControlBounds.from_config(cfg)

    def controls(
        self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int, coop_states: np.ndarray
    ) -> np.ndarray:
        targets = goals
        if len(coop_states):
            gaps = np.linalg.norm(states[:, None, XY] - coop_states[None, :, XY], axis=-1)
            targets = coop_states[np.argmin(gaps, axis=1)][:, XY]
        return goal_seeking_controls(states, targets, np.full(len(states), self._speed), self._bounds)
