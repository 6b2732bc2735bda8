"""TEMPORARY shim until registry.py imports PlannerConfig from policies.planning (removed before the end)."""

from policies.planning import PlannerConfig

__all__ = ["PlannerConfig"]
