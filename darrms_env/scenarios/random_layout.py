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
    """Rejection-sampled starts and goals in the square of half side ``scaled_arena_half_size``
    (``arena_half_size`` grown with the team, see ``density_reference_agents``)."""

    def layout(self, cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        _check_room(cfg)
        starts_xy = _spaced_points(cfg, rng, lambda i, p: True)
        goals = _spaced_points(cfg, rng, lambda i, p: np.linalg.norm(p - starts_xy[i]) >= cfg.min_start_goal_distance)
        return facing(starts_xy, goals, cfg.start_speed), goals

    def view_extent(self, cfg: DarrmsConfig) -> float:
        return cfg.scaled_arena_half_size


def _spacing(cfg: DarrmsConfig) -> float:
    """Starts are never closer than the collision distance, whatever min_start_separation says."""
    return max(cfg.min_start_separation, cfg.collision_distance)


def _check_room(cfg: DarrmsConfig) -> None:
    """Fail at once when no sampler could place the agents, instead of after many draws."""
    n, half, sep = cfg.n_agents, cfg.scaled_arena_half_size, _spacing(cfg)
    # Discs of diameter `sep` centred in the square must fit in the square grown by sep/2.
    capacity = _DISC_PACKING_DENSITY * (2 * half + sep) ** 2 / (math.pi * (sep / 2) ** 2) if sep > 0 else math.inf
    if n > capacity:
        fail(
            "n_coop + n_noncoop",
            n,
            f"at most ~{int(capacity)} agents {sep} m apart (min_start_separation, and never under the collision "
            f"distance) in the 'random' square of {_square(cfg)}: enlarge the arena or lower the separation",
        )
    diagonal = 2 * math.sqrt(2) * half
    if cfg.min_start_goal_distance > diagonal:
        fail(
            "min_start_goal_distance",
            cfg.min_start_goal_distance,
            f"<= {diagonal:.1f} m, the diagonal of the 'random' square of {_square(cfg)}",
        )


def _square(cfg: DarrmsConfig) -> str:
    return (
        f"half side {cfg.scaled_arena_half_size:.1f} m (arena_half_size = {cfg.arena_half_size} m grown by "
        f"layout_scale {cfg.layout_scale:.3f})"
    )


def _spaced_points(
    cfg: DarrmsConfig, rng: np.random.Generator, accept: Callable[[int, np.ndarray], bool]
) -> np.ndarray:
    """Sequential rejection sampling with a hard cap on draws, so it never hangs."""
    n, half, sep = cfg.n_agents, cfg.scaled_arena_half_size, _spacing(cfg)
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
                cfg.arena_half_size,
                f"room for {n} agents {sep} m apart in the square of {_square(cfg)}; agent {i} was not placed "
                f"after {DRAWS_PER_AGENT} draws (the layout is too crowded)",
            )
    return points
