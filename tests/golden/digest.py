"""The behaviour digest of the benchmark's records, for refactors that must change nothing.

``python -m tests.golden.digest RUN_DIR`` prints the digest of a run's
``records.jsonl``; ``--write`` stores the behaviour fields of every record
under ``tests/golden/`` as the new baseline. Timing fields measure the
machine, and version and hash fields name the code and config rather than
what happened, so they are left out.

Counts, flags and steps must be equal; floats agree to :data:`REL_TOL`. The
same seed gives the same bits on one machine, but not across CPUs: libm and
numpy choose their math routines (sin and cos among them) by the CPU's
features, so a step's pose can differ in its last bit, and distances and returns by about 1e-14
(seen between two x86_64 machines: 23 of 80 golden records, every count, flag
and step equal). The sha256 digest is printed too: it is exact on the
machine that wrote the baseline.

The baseline was written from::

    darrms-bench run --scenarios 20 --policies fixed,darrms,full_attention,goal_seeking
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).with_name("records20.jsonl")
REL_TOL = 1e-9
"""How far two floats of a record may differ, relatively: the last bits that CPUs round apart, with room to spare."""
IDENTITY_FIELDS = ("schema_version", "planner_version", "env_version", "config_hash")
try:  # the benchmark's own list, so a new timing field is left out here too
    from benchmarks.metrics import TIMING_FIELDS
except ImportError:  # run outside the package
    TIMING_FIELDS = ("planner_cpu_ms_per_s", "decision_cpu_p99_ms", "decision_cpu_max_ms", "wall_time_s")


def behaviour(record: dict[str, Any]) -> dict[str, Any]:
    """The fields of a record that only the simulated behaviour determines."""
    return {k: v for k, v in record.items() if k not in IDENTITY_FIELDS + TIMING_FIELDS}


def differences(got: dict[str, Any], want: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """The fields of two behaviour records that differ: floats beyond :data:`REL_TOL`, anything else at all."""
    return {k: (got.get(k), want.get(k)) for k in sorted(set(got) | set(want)) if not _same(got.get(k), want.get(k))}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return not differences(a, b)
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=REL_TOL)
    return type(a) is type(b) and a == b


def canonical_lines(records: list[dict[str, Any]]) -> list[str]:
    """One sorted-key JSON line per record, ordered by scenario then policy."""
    rows = sorted((behaviour(r) for r in records), key=lambda r: (r["scenario_index"], r["policy"]))
    return [json.dumps(r, sort_keys=True, allow_nan=False) for r in rows]


def digest(records: list[dict[str, Any]]) -> str:
    return hashlib.sha256("\n".join(canonical_lines(records)).encode()).hexdigest()


def load(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--write", action="store_true", help="store this run as the golden baseline")
    args = ap.parse_args(argv)
    records = load(args.run_dir / "records.jsonl")
    if args.write:
        GOLDEN.write_text("\n".join(canonical_lines(records)) + "\n")
    golden = {(r["scenario_index"], r["policy"]): r for r in load(GOLDEN)}
    run = {(r["scenario_index"], r["policy"]): behaviour(r) for r in records}
    changed = {key: differences(run.get(key, {}), golden.get(key, {})) for key in sorted(set(run) | set(golden))}
    changed = {f"{s} {p}": d for (s, p), d in changed.items() if d}
    out = {"run": digest(records), "golden": digest(list(golden.values())), "same": not changed}
    print(json.dumps({**out, "bit_for_bit": out["run"] == out["golden"], "changed": changed}))
    return 0 if not changed else 1


if __name__ == "__main__":
    sys.exit(main())
