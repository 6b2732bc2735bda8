"""Step 1 of Algorithm 1: what each agent perceives, in the world frame the env's info gives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from darrms_env import decode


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
    ids, pos, vel = info["neighbor_ids"], info["neighbor_pos"], info["neighbor_vel"]
    present = np.flatnonzero(view.present)
    sound = np.isfinite(pos[present]).all(axis=1) & np.isfinite(vel[present]).all(axis=1)
    neighbours = [
        Neighbour(id=int(ids[k]), pos=pos[k], vel=vel[k], noncoop=bool(view.noncoop[k])) for k in present[sound]
    ]
    return neighbours, int(len(present) - sound.sum())


@dataclass(frozen=True)
class Roster:
    """This step's cooperative agents: name to env id and back."""

    ids: dict[str, int]
    names: dict[int, str]

    @classmethod
    def of(cls, agents: list[str], infos: dict[str, dict[str, Any]]) -> Roster:
        ids = {a: int(infos[a]["agent_id"]) for a in agents}
        return cls(ids, {i: a for a, i in ids.items()})
