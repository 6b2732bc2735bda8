"""Policies by name, and the parameter sets a benchmark may override, for ``--policies`` and ``--set``.

Adding a policy is one row of :data:`POLICIES`: a name and a factory that
takes the team's :class:`DarrmsParams` (built from the run's ``--set``
sections) and returns a fresh :class:`~policies.base.TeamPolicy`. A name
``learned:PATH`` is a :class:`~policies.learned.LearnedPolicy` loading the
weights file at ``PATH``; it takes no ``--set`` section.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from darrms_env import checks
from policies.base import TeamPolicy
from policies.baselines import GoalSeekingPolicy
from policies.darrms import DarrmsParams, DarrmsPolicy, FixedRadiusPolicy, FullAttentionPolicy
from policies.learned import LearnedPolicy, learned_path
from policies.planning import PlannerConfig
from policies.radius import RadiusWeights

if TYPE_CHECKING:
    from darrms_env import DarrmsConfig

POLICIES: dict[str, Callable[[DarrmsParams], TeamPolicy]] = {
    "fixed": FixedRadiusPolicy,
    "darrms": DarrmsPolicy,
    "full_attention": FullAttentionPolicy,
    "goal_seeking": lambda params: GoalSeekingPolicy(),  # no parameters: a --set of a paired run leaves it alone
}
PARAM_SETS: dict[str, type] = {"policy": DarrmsParams, "planner": PlannerConfig, "radius": RadiusWeights}
"""The policies' parameter sets by section name (``--set planner.kappa=2``). The world's is ``darrms_env``'s.

``policy`` is :class:`DarrmsParams` itself; every other section is the
:class:`DarrmsParams` field of the same name."""

Sections = Mapping[str, Mapping[str, Any]]


def section_values(params: DarrmsParams | None = None) -> dict[str, Any]:
    """Each section's parameter set as ``params`` (default: the defaults) holds it."""
    params = params if params is not None else DarrmsParams()
    return {name: params if name == "policy" else getattr(params, name) for name in PARAM_SETS}


def darrms_params(sections: Sections | None = None) -> DarrmsParams:
    """:class:`DarrmsParams` with per-section overrides; unknown sections or names raise ``ValueError``."""
    sections = dict(sections or {})
    checks.known_names("parameter section(s)", sections, PARAM_SETS)
    current = section_values()
    nested = {name: _replace(current[name], sections[name]) for name in sections if name != "policy"}
    return _replace(current["policy"], {**dict(sections.get("policy", {})), **nested})


def non_default(sections: Sections | None) -> dict[str, dict[str, Any]]:
    """``sections``, checked as :func:`darrms_params` checks them, without the values their sets hold by default.

    Setting a default changes no episode, so it must not change a run's
    identity: ``--resume`` refused ``--set planner.kappa=1.0`` (the default)
    as a different run.
    """
    darrms_params(sections)
    defaults = section_values()
    policy = (sections or {}).get("policy", {})
    out = {}
    for name, values in (sections or {}).items():
        if name in policy:  # a section replaces the policy section's object of its name: dropping it would not
            out[name] = dict(values)
            continue
        kept = {k: v for k, v in values.items() if not _equal(getattr(defaults[name], k), v)}
        if kept:
            out[name] = kept
    return out


def _equal(a: Any, b: Any) -> bool:
    """Whether ``b`` is the default ``a``: ``1`` is ``1.0``, but ``True`` is not ``1``."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return a == b
    try:
        return type(a) is type(b) and bool(a == b)
    except Exception:  # noqa: BLE001 - an array-like value: never taken for the default
        return False


def _replace(obj: Any, changes: Mapping[str, Any]) -> Any:
    checks.known_names(f"{type(obj).__name__} parameter(s)", changes, [f.name for f in dataclasses.fields(obj)])
    return dataclasses.replace(obj, **changes) if changes else obj


def make_policy(name: str, sections: Sections | None = None) -> TeamPolicy:
    """A fresh policy; unknown names raise ``ValueError`` listing the known ones.

    ``sections`` overrides parameter sets by section (see :data:`PARAM_SETS`);
    a policy without parameters (``goal_seeking``, ``learned:PATH``) ignores
    them, so one ``--set`` serves every policy of a paired run.
    """
    if not isinstance(name, str):
        checks.fail_type("policy", name, f"a policy name: one of {sorted(POLICIES)} or learned:PATH")
    path = learned_path(name)
    if path is not None:
        darrms_params(sections)  # a bad section is refused for every policy alike
        return LearnedPolicy.from_file(path, name)
    if name not in POLICIES:
        checks.fail("policy", name, f"one of the known policies {sorted(POLICIES)} or learned:PATH")
    return POLICIES[name](darrms_params(sections))


def check_in_world(name: str, sections: Sections | None, cfg: DarrmsConfig) -> None:
    """Refuse now what a registry policy's ``reset`` would refuse in this world (a policy's optional ``check``)."""
    check = getattr(make_policy(name, sections), "check", None)
    if check is not None:
        check(cfg)
