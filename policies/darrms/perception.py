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
) -> tuple[dict[str, list[Neighbour]], int, set[str]]:
    """:func:`perceive` for every agent, decoding the team's observations in one batch (one decode per step,
    not one per agent); the second value counts the slots left out, over the team, the third names the
    agents whose every slot is taken (they may not see everyone within their radius)."""
    obs = [np.asarray(observations[a]) for a in agents]
    shapes = {o.shape for o in obs}
    if len(shapes) > 1:
        fail("observations", sorted(shapes), "one observation shape for the whole team")
    view = decode(np.stack(obs))
    seen, dropped = {}, 0
    for i, a in enumerate(agents):
        seen[a], d = _neighbours(view.present[i], view.noncoop[i], infos[a])
        dropped += d
    full = set(np.array(agents)[view.present.all(axis=1)].tolist()) if view.present.shape[-1] else set()
    return seen, dropped, full


def _neighbours(present_mask: np.ndarray, noncoop: np.ndarray, info: dict[str, Any]) -> tuple[list[Neighbour], int]:
    present = np.flatnonzero(present_mask)
    if not len(present):
        return [], 0
    ids, pos, vel = info["neighbor_ids"], info["neighbor_pos"], info["neighbor_vel"]
    sound = np.isfinite(pos[present]).all(axis=1) & np.isfinite(vel[present]).all(axis=1)
    neighbours = [Neighbour(id=int(ids[k]), pos=pos[k], vel=vel[k], noncoop=bool(noncoop[k])) for k in present[sound]]
    return neighbours, int(len(present) - sound.sum())


TOLD_BYTES = 5 * 8
"""A message about an agent beyond the slots: its id, position and velocity, as float64."""
SCANNED_BYTES = 2 * 8
"""A position compared against the reach: a teammate's sent pose, or a reading in a teammate's view."""


def beyond_slots(
    seen: dict[str, list[Neighbour]],
    full: set[str],
    pose: dict[str, np.ndarray],
    reach_m: dict[str, float],
    roster: Roster,
) -> tuple[dict[str, list[Neighbour]], int]:
    """What the team tells each agent with full slots about the agents within its ``reach_m`` those slots left out.

    Slots are filled nearest first, so an agent whose K slots are all taken may not see everyone
    within its radius: in a 32-agent crowd a teammate coming head-on at twice ``v_max`` was within
    an agent's radius from 65 m but stayed hidden behind sixteen nearer ones until 33 m, 1.6 s
    before contact. Teammates are told by their own message (the pose every teammate sends); a
    non-cooperative agent by the reading of a teammate the agent perceives. The second value is
    the bytes handled: every position compared against the reach, and every message taken in.
    """
    out, nbytes = dict(seen), 0
    names = list(pose)
    ids = [roster.ids[b] for b in names]
    xy = np.array([pose[b][:2] for b in names]).reshape(-1, 2)  # the team's positions, once per step
    for a in full:
        here, reach = pose[a][:2], reach_m[a]
        known = {n.id for n in seen[a]} | {roster.ids[a]}
        near = np.flatnonzero(np.hypot(*(xy - here).T) <= reach)
        extra = [
            Neighbour(ids[k], xy[k].copy(), own_velocity(pose[names[k]]), False) for k in near if ids[k] not in known
        ]
        nbytes += SCANNED_BYTES * (len(pose) - 1)
        known.update(n.id for n in extra)
        for mate in seen[a]:  # a non-cooperative id names no teammate, so has no view here
            for n in seen.get(roster.names.get(mate.id), ()):
                if n.noncoop:
                    nbytes += SCANNED_BYTES
                    if n.id not in known and float(np.hypot(*(n.pos - here))) <= reach:
                        known.add(n.id)
                        extra.append(n)
        if extra:
            out[a] = seen[a] + extra
            nbytes += TOLD_BYTES * len(extra)
    return out, nbytes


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
