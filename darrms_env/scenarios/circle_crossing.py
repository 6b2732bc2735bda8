"""``circle_crossing``: starts evenly on a circle, goals near the antipodes, so every path crosses."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from darrms_env.checks import fail
from darrms_env.scenarios.base import DRAWS_PER_AGENT, facing, min_pairwise

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class CircleCrossing:
    """Starts on a circle of ``scaled_scenario_radius`` (random rotation and order), goals jittered antipodes.

    The circle grows with the team (``density_reference_agents``), so its
    neighbour spacing ``2 R sin(pi / n)`` shrinks only as ``1 / sqrt(n)``.
    """

    def layout(self, cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        n, radius = cfg.n_agents, cfg.scaled_scenario_radius
        chord = 2 * radius * math.sin(math.pi / n) if n > 1 else math.inf
        spacing = max(cfg.min_start_separation, cfg.collision_distance)
        if chord < spacing:
            needed = spacing / (2 * math.sin(math.pi / n)) / cfg.layout_scale
            fail(
                "scenario_radius",
                cfg.scenario_radius,
                f"at least {needed:.1f} m to place {n} agents {spacing} m apart on the circle (min_start_separation "
                f"and collision distance; the circle is {radius:.1f} m with layout_scale {cfg.layout_scale:.3f}, "
                f"neighbour spacing now {chord:.2f} m): raise scenario_radius or lower min_start_separation",
            )
        angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n
        angles = angles[rng.permutation(n)]
        starts_xy = radius * np.column_stack([np.cos(angles), np.sin(angles)])
        goals = _jittered_goals(-starts_xy, cfg, rng)
        return facing(starts_xy, goals, cfg.start_speed), goals

    def view_extent(self, cfg: DarrmsConfig) -> float:
        return cfg.scaled_scenario_radius


def _jittered_goals(anchors: np.ndarray, cfg: DarrmsConfig, rng: np.random.Generator) -> np.ndarray:
    """Anchors moved by up to ``goal_jitter``; redrawn (bounded) until goals keep their spacing."""
    for _ in range(DRAWS_PER_AGENT):
        r = cfg.goal_jitter * np.sqrt(rng.uniform(size=len(anchors)))
        phi = rng.uniform(0, 2 * np.pi, size=len(anchors))
        goals = anchors + np.column_stack([r * np.cos(phi), r * np.sin(phi)])
        if min_pairwise(goals) >= min(cfg.min_start_separation, min_pairwise(anchors)):
            return goals
    return anchors.copy()
