"""Step 4 of Algorithm 1: interaction components, and who replans when."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from policies.darrms.perception import Neighbour, own_velocity
from policies.planning import OrderCache

Component = tuple[list[str], list[int]]
"""(cooperative members, ids of the non-cooperative agents they attend)."""


def components(agents: list[str], ids: dict[str, int], seen: dict[str, list[Neighbour]]) -> list[Component]:
    """Interaction components: (cooperative members, ids of the non-cooperative agents they attend).

    Members are joined only by cooperative attention edges, along which
    messages can travel; two agents that merely attend the same
    non-cooperative agent are separate components, each playing against it.
    """
    parent = {a: a for a in agents}
    by_id = {ids[a]: a for a in agents}

    def find(a: str) -> str:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in agents:
        for n in seen[a]:
            if not n.noncoop and n.id in by_id:
                parent[find(by_id[n.id])] = find(a)
    groups: dict[str, tuple[list[str], set[int]]] = {}
    for a in agents:
        members, leaders = groups.setdefault(find(a), ([], set()))
        members.append(a)
        leaders.update(n.id for n in seen[a] if n.noncoop)
    return [(members, sorted(leaders)) for members, leaders in groups.values()]


@dataclass(frozen=True)
class LinkRule:
    """When a perceived agent joins an agent's interaction set (hysteresis, so sets do not churn as radii breathe).

    A teammate joins only inside ``radius - join_margin_m`` and, once linked,
    stays while it is perceived: a radius that breathes by less than the
    margin neither makes nor breaks a link. Anyone whose closest approach is
    in the past (distance not shrinking) and who is farther than ``clear_m``
    (the planner's safety distance plus a margin) is not interacted with:
    straight motion cannot bring it closer, and the every-step safety check
    still watches it.
    """

    join_margin_m: float
    clear_m: float

    def links(self, pose: np.ndarray, radius_m: float, seen: list[Neighbour], was: frozenset[int]) -> list[Neighbour]:
        """The perceived agents this agent interacts with (non-cooperative ones and linked teammates).

        All of ``seen`` is judged in one vectorised pass: one at a time, the
        two-vector arithmetic was among the most called code of a 32-agent step (cProfile).
        """
        if not seen:
            return []
        rel = np.array([n.pos for n in seen]) - pose[:2]
        d2 = np.einsum("ij,ij->i", rel, rel)
        opening = np.einsum("ij,ij->i", rel, np.array([n.vel for n in seen]) - own_velocity(pose)) >= 0.0
        keep = ~((d2 > self.clear_m**2) & opening)  # not receding
        near = np.sqrt(d2) <= radius_m - self.join_margin_m
        return [n for n, k, c in zip(seen, keep, near, strict=True) if k and (n.noncoop or n.id in was or c)]


@dataclass
class InteractionState:
    """What the team remembers between replans about who interacts with whom.

    ``partners``: whom each agent interacted with at its last replan (its
    links); ``seen_noncoop``: the non-cooperative agents it perceived then;
    ``interacting``: agents in a component that plays the game;
    ``replan_next``: agents whose component replans next step (after a
    safety override, or a decision deferred by the budget); ``overridden``:
    those of them whose plan the safety check overrode, so must be solved
    again (a deferred player's standing plan may still be kept); ``orders``:
    the order of play of every live interaction set.
    """

    partners: dict[str, frozenset[int]] = field(default_factory=dict)
    seen_noncoop: dict[str, frozenset[int]] = field(default_factory=dict)
    interacting: set[str] = field(default_factory=set)
    replan_next: set[str] = field(default_factory=set)
    overridden: set[str] = field(default_factory=set)
    orders: OrderCache = field(default_factory=OrderCache)

    def news(self, agents: list[str], linked: dict[str, list[Neighbour]], seen: dict[str, list[Neighbour]]) -> set[str]:
        """Agents with news: a new link, a non-cooperative agent newly perceived, or a replan asked for."""
        out = set(self.replan_next)
        for a in agents:
            noncoop = frozenset(n.id for n in seen[a] if n.noncoop)
            if noncoop - self.seen_noncoop.get(a, frozenset()):
                out.add(a)
            if frozenset(n.id for n in linked[a] if not n.noncoop) - self.partners.get(a, frozenset()):
                out.add(a)
        return out & set(agents)

    def settle(
        self,
        triggered: set[str],
        linked: dict[str, list[Neighbour]],
        seen: dict[str, list[Neighbour]],
        keys: set,
        step: int,
    ) -> None:
        """After a replan: remember the triggered agents' links and sightings, forget dissolved interaction sets."""
        for a in triggered:
            self.partners[a] = frozenset(n.id for n in linked[a])
            self.seen_noncoop[a] = frozenset(n.id for n in seen[a] if n.noncoop)
        self.orders.retain(keys, step)
