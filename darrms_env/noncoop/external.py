"""``external``: the non-cooperative agents take actions, like the cooperative ones, from a learner."""

from __future__ import annotations

import numpy as np


class External:
    """Not scripted: the env gives these agents action spaces and never builds this class."""

    scripted = False

    def controls(
        self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int, coop_states: np.ndarray
    ) -> np.ndarray:
        raise RuntimeError("'external' non-cooperative agents take actions; they have no scripted controls")
