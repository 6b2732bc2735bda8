"""A small world whose agents leave early and one by one, even under uniform random actions.

Goals lie 50 to 70 m away but count as reached within 50 m, and agents
start facing their goals at 8 m/s, which uniform random actions keep on
average (braking and acceleration bounds are symmetric). So agents get home
one after another in a few steps; whoever is left at ``max_steps`` is
truncated. Episodes end both ways: everyone home, or the time limit.
"""

from __future__ import annotations

ARRIVALS = {
    "scenario_radius": 30.0,
    "goal_tolerance": 50.0,
    "start_speed": 8.0,
    "a_min": -3.0,
    "max_steps": 16,
}
"""Config overrides of the world (3 cooperative agents and 1 scripted non-cooperative one, as by default)."""
