"""Scenarios: a small protocol (:class:`Scenario`) and a registry, one layout per file.

The config's ``scenario`` choices, the CLI and the messages read
:func:`scenario_names`, so a layout registered with :func:`register_scenario`
is valid everywhere at once::

    class Line:
        def layout(self, cfg, rng): ...        # starts (n, 4), goals (n, 2)
        def view_extent(self, cfg): return 200.0

    darrms_env.register_scenario("line", Line())
    env = darrms_env.parallel_env(scenario="line")

User layouts from ``reset(options={"starts": ..., "goals": ...})`` bypass the
scenario (:func:`from_options`).
"""

from __future__ import annotations

from darrms_env.registry import Registry
from darrms_env.scenarios.base import Scenario
from darrms_env.scenarios.circle_crossing import CircleCrossing
from darrms_env.scenarios.random_layout import RandomLayout
from darrms_env.scenarios.symmetric import Symmetric
from darrms_env.scenarios.user import LAYOUT_OPTIONS, from_options, reset_layout

_REGISTRY: Registry[Scenario] = Registry("scenario", "scenario", ("layout", "view_extent"))


def register_scenario(name: str, scenario: Scenario, *, replace: bool = False) -> Scenario:
    """Make ``scenario`` available as ``DarrmsConfig(scenario=name)``; returns it."""
    return _REGISTRY.register(name, scenario, replace=replace)


def unregister_scenario(name: str) -> Scenario:
    """Remove a registered scenario (tests use it to leave the registry as they found it)."""
    return _REGISTRY.unregister(name)


def get_scenario(name: str) -> Scenario:
    """The scenario registered as ``name``; an unknown name fails listing every registered one."""
    return _REGISTRY.get(name)


def scenario_names() -> tuple[str, ...]:
    """Every registered scenario, in registration order."""
    return _REGISTRY.names()


register_scenario("circle_crossing", CircleCrossing())
register_scenario("random", RandomLayout())
register_scenario("symmetric", Symmetric())

__all__ = [
    "LAYOUT_OPTIONS",
    "Scenario",
    "from_options",
    "get_scenario",
    "register_scenario",
    "reset_layout",
    "scenario_names",
    "unregister_scenario",
]
