"""Scripted team policies for darrms-env: DARRMS and its baselines.

``__version__`` is stamped on every benchmark record and is part of a run's
identity, so ``--resume`` never mixes episodes from different planner code:
it is the release plus a fingerprint of this package's source, subpackages included.
"""

import hashlib
from pathlib import Path


def _fingerprint() -> str:
    digest = hashlib.sha256()
    root = Path(__file__).parent
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


__version__ = f"0.1.0+{_fingerprint()}"
