"""``pursuit``: chase the nearest living cooperative agent at cruise speed; a hostile driver."""

from __future__ import annotations

import numpy as np

from darrms_env.dynamics import XY
from darrms_env.noncoop.straight import Straight


class Pursuit(Straight):
    """``straight``'s law at ``noncoop_speed``, aimed at the nearest living cooperative agent's position.

    The target is re-chosen every step, so a pursuer switches to whoever is
    nearest now. With no cooperative agent left it drives to its own goal.
    The random stream is not used.
    """

    def controls(
        self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int, coop_states: np.ndarray
    ) -> np.ndarray:
        targets = goals
        if len(coop_states):
            gaps = np.linalg.norm(states[:, None, XY] - coop_states[None, :, XY], axis=-1)
            targets = coop_states[np.argmin(gaps, axis=1)][:, XY]
        return super().controls(which, states, targets, step, coop_states)
