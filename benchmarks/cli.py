"""``darrms-bench``: the project's command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence


def _parse_counts(text: str) -> tuple[int, ...]:
    try:
        counts = tuple(int(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--agents {text!r}: expected comma-separated integers, e.g. 4,16") from None
    if not counts or any(n < 1 or n > 256 for n in counts):
        raise argparse.ArgumentTypeError(f"--agents {text!r}: each count must lie in [1, 256]")
    return counts


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="darrms-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    tp = sub.add_parser("throughput", help="env-steps/s for several agent counts, against mpe2 when installed")
    tp.add_argument("--agents", type=_parse_counts, default=(4, 16, 64, 256), help="agent counts (default 4,16,64,256)")
    tp.add_argument("--rounds", type=_positive_int, default=5, help="interleaved measurement rounds (median taken)")
    tp.add_argument("--seconds", type=_positive_float, default=0.5, help="seconds per env per round")
    tp.add_argument("--seed", type=int, default=0)
    tp.add_argument("--planner", action="store_true", help="also measure planner latency (solves, order of play)")
    docs = sub.add_parser("docs", help="print the generated README tables, or rewrite them in a file")
    docs.add_argument("--write", metavar="FILE", help="rewrite the generated blocks of FILE (e.g. README.md)")
    return parser


def _docs(args: argparse.Namespace) -> int:
    from pathlib import Path

    from benchmarks import docs

    if args.write:
        changed = docs.write(Path(args.write))
        print(f"{args.write}: {'updated' if changed else 'already current'}")
    else:
        for name, text in docs.blocks().items():
            print(f"## {name}\n\n{text}\n")
    return 0


def _throughput(args: argparse.Namespace) -> int:
    from benchmarks.throughput import format_table, run_throughput

    result = run_throughput(args.agents, rounds=args.rounds, seconds_per_round=args.seconds, seed=args.seed)
    print(format_table(result))
    if args.planner:
        from benchmarks.planner_latency import format_table as planner_table
        from benchmarks.planner_latency import run_planner_latency

        result["planner"] = run_planner_latency(repeats=max(5, args.rounds * 4), seed=args.seed)
        print()
        print(planner_table(result["planner"]))
    print(json.dumps(result))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"throughput": _throughput, "docs": _docs}
    return handlers[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
