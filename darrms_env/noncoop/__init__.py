"""Non-cooperative behaviours: a protocol (:class:`NoncoopBehavior`) and a registry, one per file.

The config's ``noncoop_behavior`` choices, the CLI and the messages read
:func:`noncoop_behavior_names`, so a behaviour registered with
:func:`register_noncoop_behavior` is valid everywhere at once::

    class Parked:
        scripted = True
        def __init__(self, cfg, rng): pass
        def controls(self, which, states, goals, step, coop_states): return np.zeros((len(which), 2))

    darrms_env.register_noncoop_behavior("parked", Parked)
    env = darrms_env.parallel_env(noncoop_behavior="parked")
"""

from __future__ import annotations

from darrms_env.noncoop.base import NoncoopBehavior
from darrms_env.noncoop.erratic import Erratic
from darrms_env.noncoop.external import External
from darrms_env.noncoop.pursuit import Pursuit
from darrms_env.noncoop.straight import Straight
from darrms_env.registry import Registry

_REGISTRY: Registry[type[NoncoopBehavior]] = Registry(
    "noncoop_behavior", "non-cooperative behaviour class", ("scripted", "controls")
)


def register_noncoop_behavior(
    name: str, behavior: type[NoncoopBehavior], *, replace: bool = False
) -> type[NoncoopBehavior]:
    """Make ``behavior`` available as ``DarrmsConfig(noncoop_behavior=name)``; returns it."""
    return _REGISTRY.register(name, behavior, replace=replace)


def unregister_noncoop_behavior(name: str) -> type[NoncoopBehavior]:
    """Remove a registered behaviour (tests use it to leave the registry as they found it)."""
    return _REGISTRY.unregister(name)


def get_noncoop_behavior(name: str) -> type[NoncoopBehavior]:
    """The behaviour class registered as ``name``; an unknown name fails listing every registered one."""
    return _REGISTRY.get(name)


def noncoop_behavior_names(scripted_only: bool = False) -> tuple[str, ...]:
    """Every registered behaviour; ``scripted_only`` leaves out those whose agents take actions."""
    return tuple(name for name, b in _REGISTRY.items() if b.scripted or not scripted_only)


register_noncoop_behavior("straight", Straight)
register_noncoop_behavior("erratic", Erratic)
register_noncoop_behavior("pursuit", Pursuit)
register_noncoop_behavior("external", External)  # type: ignore[arg-type]  # never built: not scripted

__all__ = [
    "NoncoopBehavior",
    "get_noncoop_behavior",
    "noncoop_behavior_names",
    "register_noncoop_behavior",
    "unregister_noncoop_behavior",
]
