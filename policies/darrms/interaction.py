"""Step 4 of Algorithm 1: interaction components, and who replans when."""

from __future__ import annotations

from dataclasses import dataclass, field

from policies.darrms.perception import Neighbour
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


@dataclass
class InteractionState:
    """What the team remembers between replans about who interacts with whom.

    ``partners``: whom each agent attended at its last replan; ``interacting``:
    agents in a component that plays the game; ``replan_next``: agents whose
    component replans next step (after a safety override); ``orders``: the
    order of play of every live interaction set.
    """

    partners: dict[str, frozenset[int]] = field(default_factory=dict)
    interacting: set[str] = field(default_factory=set)
    replan_next: set[str] = field(default_factory=set)
    orders: OrderCache = field(default_factory=OrderCache)

    def triggered(self, agents: list[str], seen: dict[str, list[Neighbour]], tick: bool) -> set[str]:
        """Agents whose component replans now: all on the period; off it, only those with news.

        News is someone newly attended, or a safety override last step.
        """
        if tick:
            return set(agents)
        news = {a for a in agents if frozenset(n.id for n in seen[a]) - self.partners.get(a, frozenset())}
        return (news | self.replan_next) & set(agents)

    def settle(self, triggered: set[str], seen: dict[str, list[Neighbour]], keys: set) -> None:
        """After a replan: remember whom the triggered agents attend, forget dissolved interaction sets."""
        for a in triggered:
            self.partners[a] = frozenset(n.id for n in seen[a])
        self.orders.retain(keys)
