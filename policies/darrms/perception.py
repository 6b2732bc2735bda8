"""Step 1 of Algorithm 1: what each agent perceives, in the world frame the env's info gives."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from darrms_env import THETA, V, decode
from darrms_env.checks import fail


@dataclass(frozen=True)
class Neighbour:
    """One perceived agent, in the world frame: the env's noisy reading of its position and velocity."""

    id: int
    pos: np.ndarray
    vel: np.ndarray
    noncoop: bool


def perceive(obs: np.ndarray, info: dict[str, Any]) -> tuple[list[Neighbour], int]:
    """The agent's perceived neighbours: present slots of its observation, read from ``info["neighbor_*"]``.

    A slot whose position or velocity is not finite is left out for the step; the count of those comes second.
    """
    view = decode(obs)
    return _neighbours(view.present, view.noncoop, info)


def perceive_team(
    agents: list[str], observations: dict[str, np.ndarray], infos: dict[str, dict[str, Any]]
) -> tuple[dict[str, list[Neighbour]], int]:
    """:func:`perceive` for every agent, decoding the team's observations in one batch (one decode per step,
    not one per agent); the second value counts the slots left out, over the team."""
    obs = [np.asarray(observations[a]) for a in agents]
    shapes = {o.shape for o in obs}
    if len(shapes) > 1:
        fail("observations", sorted(shapes), "one observation shape for the whole team")
    view = decode(np.stack(obs))
    seen, dropped = {}, 0
    for i, a in enumerate(agents):
        seen[a], d = _neighbours(view.present[i], view.noncoop[i], infos[a])
        dropped += d
    return seen, dropped


def _neighbours(present_mask: np.ndarray, noncoop: np.ndarray, info: dict[str, Any]) -> tuple[list[Neighbour], int]:
    present = np.flatnonzero(present_mask)
    if not len(present):
        return [], 0
    ids, pos, vel = info["neighbor_ids"], info["neighbor_pos"], info["neighbor_vel"]
    sound = np.isfinite(pos[present]).all(axis=1) & np.isfinite(vel[present]).all(axis=1)
    neighbours = [Neighbour(id=int(ids[k]), pos=pos[k], vel=vel[k], noncoop=bool(noncoop[k])) for k in present[sound]]
    return neighbours, int(len(present) - sound.sum())


def own_velocity(pose: np.ndarray) -> np.ndarray:
    """The agent's world-frame velocity from its pose ``(x, y, v, theta)``: what its readings of others are relative to."""
    return pose[V] * np.array([math.cos(pose[THETA]), math.sin(pose[THETA])])


@dataclass(frozen=True)
class Roster:
    """This step's cooperative agents: name to env id and back."""

    ids: dict[str, int]
    names: dict[int, str]

    @classmethod
    def of(cls, agents: list[str], infos: dict[str, dict[str, Any]]) -> Roster:
        ids = {a: int(infos[a]["agent_id"]) for a in agents}
        return cls(ids, {i: a for a, i in ids.items()})
