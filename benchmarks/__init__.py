"""Benchmarks and the darrms-bench CLI.

``benchmarks.evaluate_learned(path, ...)`` (from :mod:`benchmarks.evaluate`)
runs a saved policy beside the scripted ones; it is imported on first use, so
``darrms-bench --help`` stays fast.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "evaluate_learned":
        from benchmarks.evaluate import evaluate_learned

        return evaluate_learned
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["evaluate_learned"]
