"""Policies by name, for the benchmark's ``--policies`` option."""

from __future__ import annotations

from collections.abc import Callable

from policies.base import TeamPolicy
from policies.baselines import GoalSeekingPolicy
from policies.darrms import DarrmsPolicy, FixedRadiusPolicy, FullAttentionPolicy

POLICIES: dict[str, Callable[[], TeamPolicy]] = {
    "fixed": FixedRadiusPolicy,
    "darrms": DarrmsPolicy,
    "full_attention": FullAttentionPolicy,
    "goal_seeking": GoalSeekingPolicy,
}


def make_policy(name: str) -> TeamPolicy:
    """A fresh policy; unknown names raise ``ValueError`` listing the known ones."""
    try:
        factory = POLICIES[name]
    except KeyError:
        raise ValueError(f"policy {name!r} is unknown; known policies: {sorted(POLICIES)}") from None
    return factory()
