"""A package's source fingerprint, so records and ``--resume`` can tell one version of the code from another."""

from __future__ import annotations

import hashlib
from pathlib import Path


def source_fingerprint(package_dir: str | Path) -> str:
    """First 12 hex digits of the SHA-256 of every ``*.py`` below ``package_dir`` (paths and contents)."""
    digest = hashlib.sha256()
    root = Path(package_dir)
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]
