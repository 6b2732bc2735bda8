"""Encounter risk from the true state: what a reward or a metric may know and an agent may not.

Everything here works on true states ``(..., m, 4)`` (``x, y, v, theta``) of
``m`` living agents, with any leading axes (the core passes worlds first).
Pairwise and dense: the reward terms that need it are off by default, and a
metric runs once per recorded step.
"""

from __future__ import annotations

import numpy as np

from darrms_env.checks import fail
from darrms_env.dynamics import THETA, XY, V
from darrms_env.proximity import closest_approach


def _relative(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities of every agent relative to every other: ``[..., i, j]`` is j seen from i."""
    xy = states[..., XY]
    vel = states[..., V, None] * np.stack([np.cos(states[..., THETA]), np.sin(states[..., THETA])], axis=-1)
    return xy[..., None, :, :] - xy[..., :, None, :], vel[..., None, :, :] - vel[..., :, None, :]


def _others(m: int) -> np.ndarray:
    return ~np.eye(m, dtype=bool)


def encounter_flags(states: np.ndarray, near_m: float = 50.0, far_m: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """Which agents have a closing neighbour within ``near_m``, and which have no one within ``far_m``.

    "Closing" means the range rate is negative. These split an agent's steps
    into the two situations a risk-aware radius must tell apart.
    """
    states = np.asarray(states)
    if states.ndim < 2 or states.shape[-1] != 4:
        fail("states shape", states.shape, "(..., n, 4): x, y, v, theta of n agents")
    rel_p, rel_v = _relative(states)
    dist = np.hypot(rel_p[..., 0], rel_p[..., 1])
    others = _others(states.shape[-2])
    closing = (rel_p * rel_v).sum(axis=-1) < 0
    near_closing = (others & (dist <= near_m) & closing).any(axis=-1)
    alone = ~(others & (dist <= far_m)).any(axis=-1)
    return near_closing, alone


def unattended_threats(
    states: np.ndarray, radii: np.ndarray, r_obs: float, horizon_s: float, distance_m: float
) -> np.ndarray:
    """Per agent, how many others are on a conflict course yet sensed but outside its attention radius.

    A threat is an agent whose closest approach under constant velocities,
    within ``horizon_s``, comes nearer than ``distance_m``. Only agents inside
    the sensor range ``r_obs`` count: a larger radius could have seen them.
    """
    rel_p, rel_v = _relative(states)
    miss = closest_approach(rel_p, rel_p + horizon_s * rel_v)
    dist = np.hypot(rel_p[..., 0], rel_p[..., 1])
    limit = np.minimum(radii, r_obs)[..., None]
    outside = (dist > limit) & (dist <= r_obs) & _others(states.shape[-2])
    return (outside & (miss < distance_m)).sum(axis=-1)


def near_miss_depth(min_separation: np.ndarray, distance_m: float) -> np.ndarray:
    """How deep each agent's closest approach this step went into the near-miss zone: ``1 - d / distance_m`` of the
    centre distance ``d``, 0 outside, 1 only where centres meet (at contact ``1 - 2 body_radius / distance_m``)."""
    return np.clip(1.0 - min_separation / distance_m, 0.0, 1.0)
