"""The behaviour digest of the benchmark's records, for refactors that must change nothing.

``python -m tests.golden.digest RUN_DIR`` prints the digest of a run's
``records.jsonl``; ``--write`` stores the behaviour fields of every record
under ``tests/golden/`` as the new baseline. Timing fields measure the
machine, and version and hash fields name the code and config rather than
what happened, so they are left out.

The baseline was written from::

    darrms-bench run --scenarios 20 --policies fixed,darrms,full_attention,goal_seeking
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).with_name("records20.jsonl")
IDENTITY_FIELDS = ("schema_version", "planner_version", "env_version", "config_hash")
try:  # the benchmark's own list, so a new timing field is left out here too
    from benchmarks.metrics import TIMING_FIELDS
except ImportError:  # run outside the package
    TIMING_FIELDS = ("planner_cpu_ms_per_s", "decision_cpu_p99_ms", "decision_cpu_max_ms", "wall_time_s")


def behaviour(record: dict[str, Any]) -> dict[str, Any]:
    """The fields of a record that only the simulated behaviour determines."""
    return {k: v for k, v in record.items() if k not in IDENTITY_FIELDS + TIMING_FIELDS}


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
    golden = load(GOLDEN)
    print(json.dumps({"run": digest(records), "golden": digest(golden), "same": digest(records) == digest(golden)}))
    return 0 if digest(records) == digest(golden) else 1


if __name__ == "__main__":
    sys.exit(main())
