"""The scenario protocol, and the helpers every layout shares.

A scenario lays out one episode: ``(starts, goals)``, ``starts`` ``(n, 4)``
``(x, y, v, theta)`` with each agent facing its goal, ``goals`` ``(n, 2)``;
cooperative agents first, then the non-cooperative ones. A layout that cannot
be built fails at once through :mod:`darrms_env.checks`, naming the parameter
to change; nothing loops unbounded.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

import numpy as np

from darrms_env.checks import fail
from darrms_env.dynamics import X, Y

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig

# A cap on rejection-sampling draws, so an over-crowded layout fails instead of hanging.
DRAWS_PER_AGENT = 200
WORLD_EXTENT_M = 1.0e6
"""Half side (m) of the square every start and goal must lie in, checked at reset.

Far larger than any layout the config allows (about 1.1e5 m at most), yet small
enough that distances, squared distances and rewards stay finite: coordinates of
1e154 or 1e300 would square to inf and give NaN rewards and observations outside
the observation space.
"""


class Scenario(Protocol):
    """What the env and the renderer need of a scenario; neither ever branches on its name."""

    def layout(self, cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Seeded starts ``(n, 4)`` and goals ``(n, 2)`` for ``cfg.n_agents`` agents."""
        ...

    def view_extent(self, cfg: DarrmsConfig) -> float:
        """Half side (m) of the square the layout fills: the renderer's first view."""
        ...


def facing(starts_xy: np.ndarray, goals: np.ndarray, speed: float) -> np.ndarray:
    """Full start states at ``speed``, each heading straight at its goal."""
    heading = np.arctan2(goals[:, Y] - starts_xy[:, Y], goals[:, X] - starts_xy[:, X])
    speeds = np.full(len(starts_xy), speed)
    return np.column_stack([starts_xy, speeds, heading])


def check_extent(name: str, points: np.ndarray) -> None:
    """Refuse positions outside the world's extent (:data:`WORLD_EXTENT_M`), naming where they came from."""
    if points.size and float(np.max(np.abs(points))) > WORLD_EXTENT_M:
        fail(name, points.tolist(), f"coordinates within the world extent [-{WORLD_EXTENT_M:g}, {WORLD_EXTENT_M:g}] m")


def min_pairwise(points: np.ndarray) -> float:
    """Smallest distance between any two of ``points`` (``inf`` for fewer than two)."""
    if len(points) < 2:
        return math.inf
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(points), 1)].min())
