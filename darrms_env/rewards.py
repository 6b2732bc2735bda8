"""The reward: every term of the per-agent, per-step reward, in one place.

Per agent and step, with the weights of :class:`~darrms_env.DarrmsConfig`::

    w_progress * progress_m + goal_bonus * reached - collision_penalty * collided
    - time_penalty - attention_cost * (r_att / r_max) ** 2

The terms are summed in that order: the order is part of every seeded record.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


def rewards(
    cfg: DarrmsConfig,
    progress_m: np.ndarray,
    reached: np.ndarray,
    collided: np.ndarray,
    radius_m: np.ndarray,
) -> np.ndarray:
    """Rewards of agents given their progress, arrival, collision and attention radius, elementwise.

    Any shape (the core passes ``(G, m)``: worlds by living agents); rows of
    scripted agents are computed alike and dropped by the caller.
    """
    shared = (
        cfg.w_progress * progress_m + cfg.goal_bonus * reached - cfg.collision_penalty * collided - cfg.time_penalty
    )
    return shared - cfg.attention_cost * (radius_m / cfg.r_max) ** 2
