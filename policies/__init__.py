"""Scripted team policies for darrms-env: DARRMS and its baselines.

``__version__`` is stamped on every benchmark record and is part of a run's
identity, so ``--resume`` never mixes episodes from different planner code:
it is the release plus a fingerprint of this package's source.
"""

import hashlib
from pathlib import Path


def _fingerprint() -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


__version__ = f"0.1.0+{_fingerprint()}"
