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
    rows: np.ndarray,
    radius_m: np.ndarray,
) -> np.ndarray:
    """Rewards of the acting agents.

    ``progress_m``, ``reached`` and ``collided`` are indexed by the living
    agents' rows; ``rows`` picks the acting agents among them, whose chosen
    attention radii are ``radius_m``.
    """
    shared = (
        cfg.w_progress * progress_m + cfg.goal_bonus * reached - cfg.collision_penalty * collided - cfg.time_penalty
    )
    return shared[rows] - cfg.attention_cost * (radius_m / cfg.r_max) ** 2
