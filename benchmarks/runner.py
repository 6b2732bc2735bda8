"""Former home of the runner, kept only for ``tests/test_golden.py``: use ``benchmarks.tasks``/``episode``."""

from benchmarks.episode import run_episode
from benchmarks.tasks import make_tasks

__all__ = ["make_tasks", "run_episode"]
