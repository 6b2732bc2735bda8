"""Episode records on disk: one JSON line per finished episode, and resume.

``records.jsonl`` is append-only. The runner's main process writes each record
as one line, then flushes and fsyncs, so a killed run loses no finished
episode. A kill can still tear the line being written; :func:`load_records`
drops such a last line (it has no newline, or does not parse) and
:func:`rewrite_records` puts the file back without it. A damaged line anywhere
else is not a torn write, so it is an error rather than silently dropped.

``run.json`` is the run's manifest. Its ``identity`` block (schema and planner
versions, the task set's hash, the configs) must match on ``--resume``, so
records of two different runs are never mixed.

One writer at a time: :class:`RunLock` holds an exclusive ``flock`` on
``run.lock`` in the directory for the whole run, so a second run or a
``--resume`` of a run still going is refused instead of appending duplicate
records. The kernel drops the lock when its process dies, so a killed run
never leaves a lock that blocks its resume.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

RECORDS_FILE = "records.jsonl"
MANIFEST_FILE = "run.json"
LOCK_FILE = "run.lock"
TIMED_OUT = "timed_out"
"""Record flag of an episode stopped by the episode timeout; normal records do not carry it."""


class RunDirError(ValueError):
    """The output directory cannot be used as asked (exists, mismatches, or is damaged)."""


def to_json_value(value: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays unwrapped, NaN and inf made ``None``."""
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [to_json_value(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


def dumps_line(record: Mapping[str, Any]) -> str:
    """One record as one JSON line; refuses NaN/inf so nothing non-standard reaches disk."""
    return json.dumps(to_json_value(record), allow_nan=False, separators=(",", ":")) + "\n"


def record_key(record: Mapping[str, Any]) -> tuple[str, int, int, str]:
    """What identifies an episode: (policy, scenario_index, seed, config_hash)."""
    return (str(record["policy"]), int(record["scenario_index"]), int(record["seed"]), str(record["config_hash"]))


def by_policy(
    records: Sequence[Mapping[str, Any]], policies: Sequence[str] | None = None
) -> dict[str, list[Mapping[str, Any]]]:
    """Records grouped by policy, in the order of ``policies`` (default: first appearance); others dropped."""
    order = list(policies) if policies is not None else list(dict.fromkeys(r["policy"] for r in records))
    groups: dict[str, list[Mapping[str, Any]]] = {p: [] for p in order}
    for r in records:
        if r["policy"] in groups:
            groups[r["policy"]].append(r)
    return groups


def config_hash(config: Mapping[str, Any]) -> str:
    """A short stable hash of a full config dict (sorted-key JSON, SHA-256)."""
    text = json.dumps(to_json_value(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_records(path: Path) -> tuple[list[dict[str, Any]], list[str], bool]:
    """Records, their raw lines (newline included), and whether a torn last line was dropped."""
    if not path.exists():
        return [], [], False
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RunDirError(f"{path} cannot be read ({e.strerror or e})") from None
    # Split on "\n" only: records are ASCII JSON, and any other line break would be data.
    *complete, tail = data.split(b"\n")
    lines = [line + b"\n" for line in complete] + ([tail] if tail else [])
    records: list[dict[str, Any]] = []
    kept: list[str] = []
    torn = False
    for n, raw in enumerate(lines):
        last = n == len(lines) - 1
        if not raw.strip():
            if last:
                torn = True
                continue
            raise RunDirError(f"{path}: line {n + 1} is empty; the records file is damaged")
        rec, line = _parse_line(raw) if raw.endswith(b"\n") or not last else (None, "")
        if not isinstance(rec, dict):
            if last:
                torn = True  # a write cut short by a kill: that episode simply runs again
                continue
            raise RunDirError(f"{path}: line {n + 1} is not a JSON record; the records file is damaged")
        records.append(rec)
        kept.append(line)
    return records, kept, torn


def _parse_line(raw: bytes) -> tuple[Any, str]:
    """A line's JSON value and text, or ``(None, "")`` when it is not UTF-8 JSON."""
    try:
        line = raw.decode("utf-8")
        return json.loads(line), line
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None, ""


def rewrite_records(path: Path, lines: Iterable[str]) -> None:
    """Replace the records file atomically with ``lines`` (used to drop a torn last line)."""
    atomic_write(path, "".join(lines))


@contextlib.contextmanager
def atomic_file(path: Path, newline: str | None = None) -> Any:
    """``with atomic_file(path) as f:`` writes a text file that replaces ``path`` only once it is whole.

    Temp file, fsync, rename: a full disk or a file-size limit leaves ``path`` as it was, never truncated, and no temp file behind.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)  # mkstemp's 0600 is for secrets
        with open(fd, "w", newline=newline, encoding="utf-8") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_file`)."""
    with atomic_file(path) as f:
        f.write(text)


class RecordWriter:
    """Appends records durably: one ``write`` + flush + fsync per record."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "a")  # noqa: SIM115 - closed in close()/__exit__

    def append(self, record: Mapping[str, Any]) -> None:
        self._file.write(dumps_line(record))
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]], empty_header: str) -> None:
    """``rows`` as CSV, written atomically (``None`` as an empty cell); a header of ``empty_header`` alone if none."""
    with atomic_file(path, newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else [empty_header])
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if v is None else v for k, v in row.items()})


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write a JSON document atomically, without NaN."""
    atomic_write(path, json.dumps(to_json_value(data), indent=2, allow_nan=False) + "\n")


def read_manifest(out_dir: Path) -> dict[str, Any] | None:
    """``run.json``, checked to be an object with an ``identity`` object; ``None`` when absent."""
    path = out_dir / MANIFEST_FILE
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        raise RunDirError(f"{path} cannot be read ({e.strerror or e}); cannot check what this run was") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunDirError(f"{path} is not valid JSON ({e}); cannot check what this run was") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("identity"), dict):
        raise RunDirError(
            f"{path} is damaged: expected a JSON object with an 'identity' object, got {_short(manifest)}; "
            "cannot check what this run was"
        )
    return manifest


def check_manifest(
    stored: Mapping[str, Any] | None, identity: Mapping[str, Any], out_dir: Path, args: Mapping[str, Any] | None = None
) -> None:
    """Raise :class:`RunDirError` unless the stored run's identity equals this one's.

    The message names what differs the way a user set it: the options
    (``args``, the manifest's arguments: a seed, a policy list) and the
    world's fields (a ``dt`` inside the configs). Only where neither
    differs (a new planner version) does it show the identity's own fields.
    """
    if stored is None:
        raise RunDirError(
            f"{out_dir / MANIFEST_FILE} is missing, so the records in {out_dir} cannot be matched to this run; "
            "start a new run with a new --out"
        )
    old = stored["identity"]
    differing = sorted(k for k in set(old) | set(identity) if old.get(k) != to_json_value(identity.get(k)))
    if differing:
        old_args, new_args = stored.get("args") or {}, to_json_value(args or {})
        options = (
            _differences(old_args, new_args, skip=frozenset({"argv"})) if isinstance(old_args, dict) and args else {}
        )
        fields = _differences(
            _config_fields(old.get("configs")), _config_fields(to_json_value(identity.get("configs")))
        )
        code = _differences(old.get("user_code_sha256") or {}, to_json_value(identity.get("user_code_sha256") or {}))
        named = {
            **{f"option {k}": d for k, d in options.items()},
            **{f"config {k}": d for k, d in fields.items()},
            **{f"the source of policy {k} (sha256)": d for k, d in code.items()},
        }
        shown = named or {k: (old.get(k, _ABSENT), identity.get(k, _ABSENT)) for k in differing}
        details = "; ".join(f"{k}: {_was(a, 'stored')}, {_was(b, 'now')}" for k, (a, b) in shown.items())
        raise RunDirError(
            f"--resume: {out_dir} holds a different run ({details}); rerun with the original options or use a new --out"
        )


def _differences(
    old: Mapping[str, Any], new: Mapping[str, Any], skip: frozenset[str] = frozenset()
) -> dict[str, tuple]:
    keys = sorted(k for k in set(old) | set(new) if k not in skip and old.get(k) != new.get(k))
    return {k: (old.get(k, _ABSENT), new.get(k, _ABSENT)) for k in keys}


_ABSENT = object()
"""A field one side does not have: shown as "not stored" or "now not set", not as a JSON null no one wrote."""


def _config_fields(configs: Any) -> dict[str, Any]:
    """Each field of a run's configs (one per distinct setting, keyed by hash): its value, or its values if they vary."""
    if not isinstance(configs, Mapping):
        return {}
    values: dict[str, list[Any]] = {}
    for cfg in configs.values():
        for k, v in cfg.items() if isinstance(cfg, Mapping) else ():
            if v not in values.setdefault(k, []):
                values[k].append(v)
    return {k: v[0] if len(v) == 1 else v for k, v in values.items()}


def _was(value: Any, when: str) -> str:
    if value is _ABSENT:
        return "not stored" if when == "stored" else "now not set"
    return f"{when} {_short(value)}"


def _short(value: Any, limit: int = 80) -> str:
    text = json.dumps(to_json_value(value), sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class RunLock:
    """An exclusive lock on a run directory, held while one run writes into it (see the module doc).

    Where ``fcntl`` is missing (Windows) the lock is a no-op.
    """

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / LOCK_FILE
        self._file: Any = None

    def __enter__(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return self
        self._file = open(self.path, "a+")  # noqa: SIM115 - closed in __exit__
        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = f" (pid {self._file.read().strip()})"
            self._file.close()
            self._file = None
            raise RunDirError(
                f"{self.path.parent} is in use by another darrms-bench run{holder}; wait for it to "
                "finish, then --resume, or use another --out"
            ) from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"{os.getpid()}\n")
        self._file.flush()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()  # closing the descriptor releases the flock
            self._file = None
