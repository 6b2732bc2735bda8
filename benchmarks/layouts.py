"""User-given encounters for ``darrms-bench run --layouts FILE``: read, checked, and hashed.

A layouts file holds one scenario per entry, played by every policy (paired):

- JSON: a list of ``{"starts": [[x, y] or [x, y, v, theta], ...], "goals": [[x, y], ...]}``;
- NPZ: arrays ``starts`` ``(S, n, 2 | 4)`` and ``goals`` ``(S, n, 2)``.

Agents are listed cooperative first, then non-cooperative, so ``n`` must be
the run's ``n_coop + n_noncoop``. Starts given as positions face their goals
at ``start_speed``. Each entry reaches the env as
``reset(options={"starts": ..., "goals": ...})``, which checks it the same way
(:func:`darrms_env.scenarios.from_options`); here every entry is checked before
any episode runs, and a bad one is named with its field. The entries' hash
(:func:`layouts_sha256`) is part of the run's identity, so ``--resume`` never
mixes two files.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from darrms_env import DarrmsConfig
from darrms_env.checks import fail, finite_array
from darrms_env.scenarios import from_options

FIELDS = ("starts", "goals")
Layout = dict[str, np.ndarray]


def load_layouts(path: str | Path, cfg: DarrmsConfig) -> list[Layout]:
    """Every entry of ``path`` (``.npz``, else JSON), checked against ``cfg``; ``ValueError`` names what is wrong."""
    path = Path(path)
    entries = _read_npz(path) if path.suffix.lower() == ".npz" else _read_json(path)
    return check_layouts(entries, cfg, str(path))


def check_layouts(entries: Sequence[Mapping[str, Any]], cfg: DarrmsConfig, source: str = "layouts") -> list[Layout]:
    """The entries as float arrays, each a valid layout of ``cfg``'s agents."""
    if isinstance(entries, (str, bytes, Mapping)) or not isinstance(entries, Sequence) or not entries:
        fail(source, _kind(entries), "a non-empty list of {'starts': ..., 'goals': ...} entries")
    return [_check_entry(entry, i, cfg, source) for i, entry in enumerate(entries)]


def layouts_sha256(layouts: Sequence[Mapping[str, np.ndarray]]) -> str:
    """A hash of the entries' values and shapes: equal for one encounter set in JSON or NPZ."""
    h = hashlib.sha256()
    for entry in layouts:
        for name in FIELDS:
            a = np.ascontiguousarray(entry[name], dtype=np.float64)
            h.update(f"{name}{a.shape}".encode())
            h.update(a.tobytes())
    return h.hexdigest()


def _check_entry(entry: Any, i: int, cfg: DarrmsConfig, source: str) -> Layout:
    where = f"{source} entry {i}"
    if not isinstance(entry, Mapping):
        fail(where, _kind(entry), "an object {'starts': [[x, y], ...], 'goals': [[x, y], ...]}")
    if set(entry) != set(FIELDS):
        fail(f"{where} keys", sorted(entry), f"exactly {list(FIELDS)}")
    for name in FIELDS:
        if _holds_bool(entry[name]):  # numpy reads [true, 5] as [1.0, 5.0]: a typo became a coordinate
            fail(f"{where} {name!r}", entry[name], "numbers, not true or false")
    starts = finite_array(f"{where} 'starts'", entry["starts"])
    goals = finite_array(f"{where} 'goals'", entry["goals"])
    n = cfg.n_agents
    counts = f"the run's n_coop + n_noncoop = {cfg.n_coop} + {cfg.n_noncoop} = {n} agents (--n-coop, --n-noncoop)"
    if starts.ndim != 2 or starts.shape[1] not in (2, 4):
        fail(f"{where} 'starts' shape", starts.shape, "(n, 2) positions or (n, 4) states (x, y, v, theta)")
    if goals.ndim != 2 or goals.shape[1] != 2:
        fail(f"{where} 'goals' shape", goals.shape, "(n, 2) positions")
    if len(starts) != n or len(goals) != n:
        fail(f"{where} agents", (len(starts), len(goals)), f"{n} starts and {n} goals: {counts}, cooperative first")
    from_options(cfg, {"starts": starts, "goals": goals}, where)  # overlapped starts, speeds
    return {"starts": starts, "goals": goals}


def _holds_bool(value: Any) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype == bool
    return isinstance(value, (list, tuple)) and any(_holds_bool(v) for v in value)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as e:
        fail("--layouts", str(path), f"a readable JSON or .npz file ({e.strerror or e})")
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        fail("--layouts", str(path), f"valid JSON (or a .npz file): {e}")


def _read_npz(path: Path) -> list[dict[str, np.ndarray]]:
    try:
        with open(path, "rb") as f:
            is_zip = f.read(4) == b"PK\x03\x04"
    except OSError as e:
        fail("--layouts", str(path), f"a readable .npz file with numeric arrays 'starts' and 'goals' ({e})")
    if not is_zip:  # numpy would read it as a pickle and say to trust it
        fail("--layouts", str(path), "an .npz file (a zip of arrays, as numpy.savez writes); this one is not a zip")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in FIELDS if k in data.files}
            files = sorted(data.files)
    except (OSError, zipfile.BadZipFile, ValueError) as e:  # ValueError: object arrays, which need pickle
        fail("--layouts", str(path), f"a readable .npz file with numeric arrays 'starts' and 'goals' ({e})")
    missing = [k for k in FIELDS if k not in arrays]
    if missing:
        fail(f"{path} arrays", files, f"arrays {list(FIELDS)} (missing {missing})")
    starts, goals = arrays["starts"], arrays["goals"]
    if starts.ndim != 3 or goals.ndim != 3 or len(starts) != len(goals) or not len(starts):
        fail(
            f"{path} shapes",
            {"starts": starts.shape, "goals": goals.shape},
            "starts (S, n, 2|4) and goals (S, n, 2), S >= 1",
        )
    return [{"starts": s, "goals": g} for s, g in zip(starts, goals, strict=True)]


def _kind(value: Any) -> str:
    return type(value).__name__


__all__ = ["FIELDS", "check_layouts", "layouts_sha256", "load_layouts"]
