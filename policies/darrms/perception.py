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


def perceive(obs: np.ndarray, info: dict[str, Any]) -> list[Neighbour]:
    """The agent's perceived neighbours: present slots of its observation, read from ``info["neighbor_*"]``."""
    view = decode(obs)
    ids, pos, vel = info["neighbor_ids"], info["neighbor_pos"], info["neighbor_vel"]
    return [
        Neighbour(id=int(ids[k]), pos=pos[k], vel=vel[k], noncoop=bool(view.noncoop[k]))
        for k in np.flatnonzero(view.present)
    ]


@dataclass(frozen=True)
class Roster:
    """This step's cooperative agents: name to env id and back."""

    ids: dict[str, int]
    names: dict[int, str]

    @classmethod
    def of(cls, agents: list[str], infos: dict[str, dict[str, Any]]) -> Roster:
        ids = {a: int(infos[a]["agent_id"]) for a in agents}
        return cls(ids, {i: a for a, i in ids.items()})
