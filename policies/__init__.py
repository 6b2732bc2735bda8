"""Scripted team policies for darrms-env: DARRMS and its baselines.

``__version__`` is stamped on every benchmark record and is part of a run's
identity, so ``--resume`` never mixes episodes from different planner code:
it is the release plus a fingerprint of this package's source, subpackages included.
"""

from pathlib import Path

from darrms_env import source_fingerprint

__version__ = f"0.2.0+{source_fingerprint(Path(__file__).parent)}"
