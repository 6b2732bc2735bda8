"""User layouts, ``reset(options={"starts": ..., "goals": ...})``, and the choice between them and a scenario."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from darrms_env.checks import fail, finite_array
from darrms_env.dynamics import THETA, XY, V, wrap_angle
from darrms_env.scenarios.base import Scenario, check_extent, facing, min_pairwise

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig

LAYOUT_OPTIONS = ("starts", "goals")


def reset_layout(
    scenario: Scenario, cfg: DarrmsConfig, rng: np.random.Generator, options: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals: the user's from ``options`` if it names any, else ``scenario``'s.

    Other option keys are left to wrappers (PettingZoo's own tests pass some),
    but a warning names them so a misspelt ``start`` does not go unnoticed.
    """
    if options is not None and not isinstance(options, Mapping):
        fail("options", options, "a dict such as {'starts': ..., 'goals': ...}, or None")
    options = options or {}
    unknown = sorted(set(options) - set(LAYOUT_OPTIONS))
    if unknown:
        warnings.warn(
            f"reset options {unknown} are not used by darrms_env; it reads {list(LAYOUT_OPTIONS)}", stacklevel=3
        )
    if any(k in options for k in LAYOUT_OPTIONS):
        return from_options(cfg, options)
    where = f"scenario {cfg.scenario!r}"
    layout = scenario.layout(cfg, rng)
    if not (isinstance(layout, tuple) and len(layout) == 2):
        fail(f"{where} layout()", layout, "a tuple (starts (n, 4), goals (n, 2))")
    starts, goals = layout
    # A registered scenario gets a user layout's checks (NaN, shapes, extent, overlap, speeds), named
    # after it; its own arrays are kept, so the built-in ones' episodes are unchanged to the bit.
    finite_array(f"{where} 'starts'", starts, (cfg.n_agents, 4))
    from_options(cfg, {"starts": starts, "goals": goals}, where)
    return starts, goals


def from_options(cfg: DarrmsConfig, options: dict[str, Any], where: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """User-given layout from ``reset(options={"starts": ..., "goals": ...})``.

    ``starts`` is ``(n, 2)`` positions (agents then face their goals) or
    ``(n, 4)`` full states; ``goals`` is ``(n, 2)``; ``n`` counts every agent.
    Messages name ``options['starts']``, or ``<where> 'starts'`` when the
    layout comes from elsewhere (an entry of a layouts file).
    """
    if "starts" not in options or "goals" not in options:
        fail("reset options", sorted(options), "both 'starts' and 'goals', or neither")

    def name(key: str) -> str:
        return f"options[{key!r}]" if where is None else f"{where} {key!r}"

    n = cfg.n_agents
    starts = finite_array(name("starts"), options["starts"]).copy()  # copied: the heading is wrapped in place
    if starts.ndim != 2 or starts.shape[0] != n or starts.shape[1] not in (2, 4):
        fail(f"{name('starts')} shape", starts.shape, f"({n}, 2) or ({n}, 4)")
    goals = finite_array(name("goals"), options["goals"], (n, 2))
    check_extent(name("starts"), starts[:, XY])
    check_extent(name("goals"), goals)
    gap = min_pairwise(starts[:, XY])
    if gap < cfg.collision_distance:
        fail(
            name("starts"),
            starts[:, XY].tolist(),
            f"agents at least collision_distance = {cfg.collision_distance} m apart (twice body_radius); "
            f"two are {gap:.2f} m apart and would collide at once",
        )
    if starts.shape[1] == 2:
        return facing(starts, goals, cfg.start_speed), goals
    if ((starts[:, V] < 0) | (starts[:, V] > cfg.v_max)).any():
        fail(f"{name('starts')} speeds", starts[:, V].tolist(), f"speeds in [0, v_max = {cfg.v_max}] m/s")
    starts[:, THETA] = wrap_angle(starts[:, THETA])
    return starts, goals
