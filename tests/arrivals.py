"""A small world whose agents leave early and one by one, for tests that must get past departures.

Goals lie about 60 m away but count as reached within 50 m, so even uniform
random actions bring agents home at different steps well before
``max_steps``; whoever is left is truncated at ``max_steps``.
"""

from __future__ import annotations

ARRIVALS = {"scenario_radius": 30.0, "goal_tolerance": 50.0, "max_steps": 200}
"""Config overrides of the world (3 cooperative agents and 1 scripted non-cooperative one, as by default)."""
