"""Seeded generators of start states and goals.

Every generator returns ``(starts, goals)``: ``starts`` is ``(n, 4)``
``(x, y, v, theta)`` with each agent facing its goal, ``goals`` is ``(n, 2)``.
Cooperative agents come first, then the non-cooperative ones. A layout that
cannot be built raises ``ValueError`` at once; nothing here loops unbounded.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from darrms_env.config import DarrmsConfig
from darrms_env.dynamics import wrap_angle

# Densest packing of equal discs in the plane; beyond it no sampler can succeed.
_DISC_PACKING_DENSITY = math.pi / (2 * math.sqrt(3))
_DRAWS_PER_AGENT = 200


def _facing(starts_xy: np.ndarray, goals: np.ndarray, speed: float) -> np.ndarray:
    heading = np.arctan2(goals[:, 1] - starts_xy[:, 1], goals[:, 0] - starts_xy[:, 0])
    speeds = np.full(len(starts_xy), speed)
    return np.column_stack([starts_xy, speeds, heading])


def _min_pairwise(points: np.ndarray) -> float:
    if len(points) < 2:
        return math.inf
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(points), 1)].min())


def circle_crossing(cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Starts evenly on a circle (random rotation), goals near the antipodes: paths cross."""
    n, radius = cfg.n_agents, cfg.scenario_radius
    chord = 2 * radius * math.sin(math.pi / n) if n > 1 else math.inf
    if chord < cfg.min_start_separation:
        raise ValueError(
            f"circle_crossing cannot place {n} agents {cfg.min_start_separation} m apart on a circle of "
            f"scenario_radius={radius} m (neighbour spacing {chord:.2f} m); raise scenario_radius to at "
            f"least {cfg.min_start_separation / (2 * math.sin(math.pi / n)):.1f} m or lower min_start_separation"
        )
    angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n
    angles = angles[rng.permutation(n)]
    starts_xy = radius * np.column_stack([np.cos(angles), np.sin(angles)])
    goals = _jittered_goals(-starts_xy, cfg, rng)
    return _facing(starts_xy, goals, cfg.start_speed), goals


def _jittered_goals(anchors: np.ndarray, cfg: DarrmsConfig, rng: np.random.Generator) -> np.ndarray:
    """Anchors moved by up to ``goal_jitter``; redrawn (bounded) until goals keep their spacing."""
    for _ in range(_DRAWS_PER_AGENT):
        r = cfg.goal_jitter * np.sqrt(rng.uniform(size=len(anchors)))
        phi = rng.uniform(0, 2 * np.pi, size=len(anchors))
        goals = anchors + np.column_stack([r * np.cos(phi), r * np.sin(phi)])
        if _min_pairwise(goals) >= min(cfg.min_start_separation, _min_pairwise(anchors)):
            return goals
    return anchors.copy()


def random_layout(cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals uniform in a square, each set spaced, each goal far from its start."""
    n, half, sep = cfg.n_agents, cfg.arena_half_size, cfg.min_start_separation
    # Discs of diameter `sep` centred in the square must fit in the square grown by sep/2.
    capacity = _DISC_PACKING_DENSITY * (2 * half + sep) ** 2 / (math.pi * (sep / 2) ** 2) if sep > 0 else math.inf
    if n > capacity:
        raise ValueError(
            f"random cannot place {n} agents min_start_separation={sep} m apart in a square of "
            f"arena_half_size={half} m (at most ~{int(capacity)} fit); enlarge the arena or lower the separation"
        )
    if cfg.min_start_goal_distance > 2 * math.sqrt(2) * half:
        raise ValueError(
            f"random cannot keep min_start_goal_distance={cfg.min_start_goal_distance} m inside a square of "
            f"arena_half_size={half} m (its diagonal is {2 * math.sqrt(2) * half:.1f} m)"
        )
    starts_xy = _spaced_points(n, half, sep, rng, lambda i, p: True)
    goals = _spaced_points(
        n, half, sep, rng, lambda i, p: np.linalg.norm(p - starts_xy[i]) >= cfg.min_start_goal_distance
    )
    return _facing(starts_xy, goals, cfg.start_speed), goals


def _spaced_points(
    n: int, half: float, sep: float, rng: np.random.Generator, accept: Callable[[int, np.ndarray], bool]
) -> np.ndarray:
    """Sequential rejection sampling with a hard cap on draws, so it never hangs."""
    points = np.empty((n, 2))
    for i in range(n):
        for _ in range(_DRAWS_PER_AGENT):
            p = rng.uniform(-half, half, size=2)
            if (i == 0 or np.min(np.linalg.norm(points[:i] - p, axis=1)) >= sep) and accept(i, p):
                points[i] = p
                break
        else:
            raise ValueError(
                f"random could not place agent {i} of {n} after {_DRAWS_PER_AGENT} draws "
                f"(arena_half_size={half} m, min_start_separation={sep} m); the layout is too crowded"
            )
    return points


def symmetric(cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The paper's Fig. 3: agents on a regular polygon's corners crossing to the opposite corner.

    With the default 3 + 1 agents it is a square, and the non-cooperative agent
    starts top-left. Deterministic: the seed does not matter.
    """
    del rng
    n = cfg.n_agents
    # Place the first non-cooperative agent (index n_coop) at 135 degrees: top-left.
    first = cfg.n_coop if cfg.n_noncoop > 0 else 0
    angles = 0.75 * np.pi + 2 * np.pi * (np.arange(n) - first) / n
    corner = cfg.scenario_radius * math.sqrt(2)  # square of half side scenario_radius
    starts_xy = corner * np.column_stack([np.cos(angles), np.sin(angles)])
    if _min_pairwise(starts_xy) < max(cfg.min_start_separation, cfg.collision_distance):
        raise ValueError(
            f"symmetric cannot place {n} agents at least {cfg.min_start_separation} m apart with "
            f"scenario_radius={cfg.scenario_radius} m; raise scenario_radius"
        )
    goals = -starts_xy
    return _facing(starts_xy, goals, cfg.start_speed), goals


GENERATORS: dict[str, Callable[[DarrmsConfig, np.random.Generator], tuple[np.ndarray, np.ndarray]]] = {
    "circle_crossing": circle_crossing,
    "random": random_layout,
    "symmetric": symmetric,
}


LAYOUT_OPTIONS = ("starts", "goals")


def generate(
    cfg: DarrmsConfig, rng: np.random.Generator, options: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals: the user's from ``options`` if it names any, else ``cfg.scenario``'s.

    Other option keys are left to wrappers (PettingZoo's own tests pass some),
    but a warning names them so a misspelt ``start`` does not go unnoticed.
    """
    options = options or {}
    unknown = sorted(set(options) - set(LAYOUT_OPTIONS))
    if unknown:
        warnings.warn(
            f"reset options {unknown} are not used by darrms_env; it reads {list(LAYOUT_OPTIONS)}", stacklevel=3
        )
    if any(k in options for k in LAYOUT_OPTIONS):
        return from_options(cfg, options)
    return GENERATORS[cfg.scenario](cfg, rng)


def from_options(cfg: DarrmsConfig, options: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """User-given layout from ``reset(options={"starts": ..., "goals": ...})``.

    ``starts`` is ``(n, 2)`` positions (agents then face their goals) or
    ``(n, 4)`` full states; ``goals`` is ``(n, 2)``; ``n`` counts every agent.
    """
    if "starts" not in options or "goals" not in options:
        raise ValueError("reset options must give both 'starts' and 'goals' (or neither)")
    n = cfg.n_agents
    try:
        starts = np.array(options["starts"], dtype=np.float64)
        goals = np.array(options["goals"], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"options['starts'] and options['goals'] must be numeric arrays of rows: {e}") from None
    if starts.ndim != 2 or starts.shape[0] != n or starts.shape[1] not in (2, 4):
        raise ValueError(f"options['starts'] has shape {starts.shape}; allowed: ({n}, 2) or ({n}, 4)")
    if goals.shape != (n, 2):
        raise ValueError(f"options['goals'] has shape {goals.shape}; allowed: ({n}, 2)")
    if not (np.isfinite(starts).all() and np.isfinite(goals).all()):
        raise ValueError("options['starts'] and options['goals'] must be finite (found NaN or inf)")
    gap = _min_pairwise(starts[:, :2])
    if gap < cfg.collision_distance:
        raise ValueError(
            f"options['starts'] puts two agents {gap:.2f} m apart; they would collide at once "
            f"(allowed: >= {cfg.collision_distance} m, twice body_radius)"
        )
    if starts.shape[1] == 2:
        return _facing(starts, goals, cfg.start_speed), goals
    if ((starts[:, 2] < 0) | (starts[:, 2] > cfg.v_max)).any():
        raise ValueError(f"options['starts'] speeds must lie in [0, v_max={cfg.v_max}] m/s")
    starts[:, 3] = wrap_angle(starts[:, 3])
    return starts, goals
