"""``random``: starts and goals uniform in a square, each set spaced, each goal far from its start."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from darrms_env.checks import fail
from darrms_env.scenarios.base import DRAWS_PER_AGENT, facing

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig

# Densest packing of equal discs in the plane; beyond it no sampler can succeed.
_DISC_PACKING_DENSITY = math.pi / (2 * math.sqrt(3))


class RandomLayout:
    """Rejection-sampled starts and goals in the square of half side ``arena_half_size``."""

    def layout(self, cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        n, half, sep = cfg.n_agents, cfg.arena_half_size, cfg.min_start_separation
        _check_room(cfg)
        starts_xy = _spaced_points(n, half, sep, rng, lambda i, p: True)
        goals = _spaced_points(
            n, half, sep, rng, lambda i, p: np.linalg.norm(p - starts_xy[i]) >= cfg.min_start_goal_distance
        )
        return facing(starts_xy, goals, cfg.start_speed), goals

    def view_extent(self, cfg: DarrmsConfig) -> float:
        return cfg.arena_half_size


def _check_room(cfg: DarrmsConfig) -> None:
    """Fail at once when no sampler could place the agents, instead of after many draws."""
    n, half, sep = cfg.n_agents, cfg.arena_half_size, cfg.min_start_separation
    # Discs of diameter `sep` centred in the square must fit in the square grown by sep/2.
    capacity = _DISC_PACKING_DENSITY * (2 * half + sep) ** 2 / (math.pi * (sep / 2) ** 2) if sep > 0 else math.inf
    if n > capacity:
        fail(
            "n_coop + n_noncoop",
            n,
            f"at most ~{int(capacity)} agents min_start_separation = {sep} m apart in the 'random' square of "
            f"arena_half_size = {half} m: enlarge the arena or lower the separation",
        )
    diagonal = 2 * math.sqrt(2) * half
    if cfg.min_start_goal_distance > diagonal:
        fail(
            "min_start_goal_distance",
            cfg.min_start_goal_distance,
            f"<= {diagonal:.1f} m, the diagonal of the 'random' square of arena_half_size = {half} m",
        )


def _spaced_points(
    n: int, half: float, sep: float, rng: np.random.Generator, accept: Callable[[int, np.ndarray], bool]
) -> np.ndarray:
    """Sequential rejection sampling with a hard cap on draws, so it never hangs."""
    points = np.empty((n, 2))
    for i in range(n):
        for _ in range(DRAWS_PER_AGENT):
            p = rng.uniform(-half, half, size=2)
            if (i == 0 or np.min(np.linalg.norm(points[:i] - p, axis=1)) >= sep) and accept(i, p):
                points[i] = p
                break
        else:
            fail(
                "arena_half_size",
                half,
                f"room for {n} agents min_start_separation = {sep} m apart; agent {i} was not placed after "
                f"{DRAWS_PER_AGENT} draws (the layout is too crowded)",
            )
    return points
