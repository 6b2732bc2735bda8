"""``symmetric``: the paper's Fig. 3, agents on a regular polygon crossing to the opposite corner.

With 4 agents the polygon is the paper's square (corners at half side
``scenario_radius``). Other counts stay on that square's circumscribed circle,
grown with the team (``density_reference_agents``): every agent starts as far
from the centre as every other and heads through it to its antipode, so all
of them meet there at once, the property that makes the paper's layout a
stress test. (Spacing agents along the square's sides instead would put side
midpoints nearer the centre, and the meeting would break up.)
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from darrms_env.checks import fail
from darrms_env.scenarios.base import facing, min_pairwise

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class Symmetric:
    """With the default 3 + 1 agents a square, the non-cooperative agent top-left; the seed does not matter."""

    def layout(self, cfg: DarrmsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        del rng
        n = cfg.n_agents
        # Place the first non-cooperative agent (index n_coop) at 135 degrees: top-left.
        first = cfg.n_coop if cfg.n_noncoop > 0 else 0
        angles = 0.75 * np.pi + 2 * np.pi * (np.arange(n) - first) / n
        corner = cfg.scaled_scenario_radius * math.sqrt(2)  # square of half side scenario_radius
        starts_xy = corner * np.column_stack([np.cos(angles), np.sin(angles)])
        spacing = max(cfg.min_start_separation, cfg.collision_distance)
        if min_pairwise(starts_xy) < spacing:
            fail(
                "scenario_radius",
                cfg.scenario_radius,
                f"a radius that keeps {n} agents at least {spacing} m apart on the 'symmetric' polygon: "
                "raise scenario_radius",
            )
        goals = -starts_xy
        return facing(starts_xy, goals, cfg.start_speed), goals

    def view_extent(self, cfg: DarrmsConfig) -> float:
        return cfg.scaled_scenario_radius
