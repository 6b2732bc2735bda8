"""Scripted team policies for darrms-env: DARRMS and its baselines.

``__version__`` is the planner version stamped on every benchmark record, so
results from different planner revisions are never mixed up by ``--resume``.
"""

__version__ = "0.1.0"
