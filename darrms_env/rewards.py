"""The reward: every term of the per-agent, per-step reward, in one place.

Per agent and step, with the weights of :class:`~darrms_env.DarrmsConfig`::

    w_progress * progress_m + goal_bonus * reached - collision_penalty * collided
    - time_penalty - attention_cost * (r_att / r_max) ** 2
    - attended_cost * slots_filled
    - threat_penalty * unattended_threats - near_miss_penalty * near_miss_depth

The terms are summed in that order: the order is part of every seeded record.
The last three are off by default (weight 0, not even computed). They exist
because with the first five alone a learner's radius only shrinks: the
attention cost is dense and immediate while seeing pays only through rare
collisions. ``threat_penalty`` charges, every step, each sensed agent on a
conflict course (from the true state, :mod:`darrms_env.risk`) that lies
outside ``r_att``, so attending pays exactly when it matters; ``attended_cost``
prices what perception really processed instead of the radius.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from darrms_env import risk

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class BaseWeights(NamedTuple):
    """The weights of the five default terms (a tuple, so the compiled step takes them)."""

    w_progress: float
    goal_bonus: float
    collision_penalty: float
    time_penalty: float
    attention_cost: float
    r_max: float

    @classmethod
    def from_config(cls, cfg: DarrmsConfig) -> BaseWeights:
        return cls(
            cfg.w_progress, cfg.goal_bonus, cfg.collision_penalty, cfg.time_penalty, cfg.attention_cost, cfg.r_max
        )


def base_reward(progress_m: Any, reached: Any, collided: Any, radius_m: Any, w: BaseWeights) -> Any:
    """The five default terms, for numpy arrays or (compiled, :mod:`darrms_env.kernels`) one agent's scalars."""
    shared = w.w_progress * progress_m + w.goal_bonus * reached - w.collision_penalty * collided - w.time_penalty
    return shared - w.attention_cost * (radius_m / w.r_max) ** 2


def rewards(
    cfg: DarrmsConfig,
    base: np.ndarray,
    radius_m: np.ndarray,
    states: np.ndarray,
    min_separation: np.ndarray,
    num_attended: np.ndarray,
) -> np.ndarray:
    """Rewards of ``(G, m)`` living agents (worlds first): :func:`base_reward` plus the optional terms.

    ``states`` ``(G, m, 4)`` are the true states after the step. Rows of
    scripted agents are computed alike and dropped by the caller.
    """
    out = base
    if cfg.attended_cost > 0:
        out = out - cfg.attended_cost * num_attended
    if cfg.threat_penalty > 0:
        threats = risk.unattended_threats(states, radius_m, cfg.r_obs, cfg.threat_horizon_s, cfg.threat_distance_m)
        out = out - cfg.threat_penalty * threats
    if cfg.near_miss_penalty > 0:
        out = out - cfg.near_miss_penalty * risk.near_miss_depth(min_separation, cfg.near_miss_distance_m)
    return out
