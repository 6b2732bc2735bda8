"""Headless by default: rendering tests must run in CI without a display.

The suite runs the planner's interpreted solver: tests build planners of many
shapes and iteration caps, and compiling each to C would take seconds. The
compiled solver gives the same plans (``tests/test_solver_cache.py`` holds it
to that and turns it back on there).
"""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("DARRMS_PLANNER_JIT", "0")
