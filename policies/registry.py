"""Policies by name, and the parameter sets a benchmark may override, for ``--policies`` and ``--set``."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from policies.base import TeamPolicy
from policies.baselines import GoalSeekingPolicy
from policies.darrms import DarrmsParams, DarrmsPolicy, FixedRadiusPolicy, FullAttentionPolicy
from policies.planning import PlannerConfig
from policies.radius import RadiusWeights

POLICIES: dict[str, Callable[..., TeamPolicy]] = {
    "fixed": FixedRadiusPolicy,
    "darrms": DarrmsPolicy,
    "full_attention": FullAttentionPolicy,
    "goal_seeking": GoalSeekingPolicy,
}
PARAM_SETS: dict[str, type] = {"policy": DarrmsParams, "planner": PlannerConfig, "radius": RadiusWeights}
"""The policies' parameter sets by section name (``--set planner.kappa=2``). The world's is ``darrms_env``'s."""
PARAMETRISED = frozenset({"fixed", "darrms", "full_attention"})
"""Policies built from :class:`DarrmsParams`; the others have no parameters to set."""


def darrms_params(sections: Mapping[str, Mapping[str, Any]] | None = None) -> DarrmsParams:
    """:class:`DarrmsParams` with per-section overrides; unknown sections or names raise ``ValueError``."""
    sections = dict(sections or {})
    unknown = sorted(set(sections) - set(PARAM_SETS))
    if unknown:
        raise ValueError(f"unknown parameter section(s) {unknown}; allowed: {sorted(PARAM_SETS)}")
    base = DarrmsParams()
    nested = {}
    for name, attr in (("planner", "planner"), ("radius", "radius")):
        if sections.get(name):
            nested[attr] = _replace(getattr(base, attr), sections[name])
    return _replace(base, {**dict(sections.get("policy", {})), **nested})


def _replace(obj: Any, changes: Mapping[str, Any]) -> Any:
    known = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise ValueError(f"unknown {type(obj).__name__} parameter(s) {unknown}; allowed: {sorted(known)}")
    return dataclasses.replace(obj, **changes) if changes else obj


def make_policy(name: str, sections: Mapping[str, Mapping[str, Any]] | None = None) -> TeamPolicy:
    """A fresh policy; unknown names raise ``ValueError`` listing the known ones.

    ``sections`` overrides parameter sets by section (see :data:`PARAM_SETS`);
    a policy without parameters (``goal_seeking``) ignores them, so one
    ``--set`` serves every policy of a paired run.
    """
    try:
        factory = POLICIES[name]
    except KeyError:
        raise ValueError(f"policy {name!r} is unknown; known policies: {sorted(POLICIES)}") from None
    params = darrms_params(sections)
    return factory(params) if name in PARAMETRISED else factory()
