"""Run many episodes inline, on a local process pool or on Ray, and resume a run from its directory.

:func:`run_benchmark` appends each record to ``records.jsonl`` in the main
process as soon as it is back, so a killed run loses no finished episode.

Failures. A policy is responsible for never raising on a solver failure (it
falls back and counts it). So an exception inside an episode is a bug: it is
not hidden as an error record but stops the benchmark with an
:class:`EpisodeError` that names the task and carries the worker's traceback.
Every record finished before it is already on disk, and ``--resume`` goes on
from there once the bug is fixed.
"""

from __future__ import annotations

import logging
import signal
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from benchmarks import records as rec_io
from benchmarks.episode import run_episode
from benchmarks.tasks import EpisodeTask, run_identity
from darrms_env.checks import choice, integer

BACKENDS = ("local", "ray")
RAY_MISSING = "--backend ray needs Ray, which is not installed; install it with: pip install 'darrms-env[ray]'"
Sink = Callable[[dict[str, Any]], None]


class EpisodeError(RuntimeError):
    """An episode raised; the message names the task and holds the worker's traceback."""


class BackendUnavailable(RuntimeError):
    """The requested execution backend cannot be used here (e.g. Ray not installed)."""


def execute_task(task: EpisodeTask) -> dict[str, Any]:
    """:func:`run_episode`, with any exception turned into an :class:`EpisodeError` naming the task."""
    try:
        return run_episode(task)
    except Exception as e:
        raise EpisodeError(
            f"episode failed ({task.describe()}): {type(e).__name__}: {e}\n"
            f"--- traceback from the worker ---\n{traceback.format_exc()}"
        ) from None


def run_benchmark(
    tasks: Iterable[EpisodeTask],
    out_dir: str | Path,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    run_info: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run every task not yet recorded in ``out_dir``; return all records, sorted by scenario then policy.

    ``workers=1`` with the local backend runs inline (no pool), for
    debugging. Raises :class:`records.RunDirError` when ``out_dir`` already
    holds records and ``resume`` is off, or holds a different run;
    :class:`BackendUnavailable` when Ray is asked for but missing;
    :class:`EpisodeError` when an episode raises.
    """
    tasks = list(tasks)
    _check_arguments(tasks, workers, backend)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    identity = run_identity(tasks)
    existing = prepare_out_dir(out, identity, tasks, resume, run_info)
    done = {rec_io.record_key(r) for r in existing}
    pending = [t for t in tasks if t.key not in done]
    new: list[dict[str, Any]] = []

    from tqdm import tqdm

    bar = tqdm(total=len(tasks), initial=len(done), disable=not progress, unit="episode", desc="darrms-bench")
    with rec_io.RecordWriter(out / rec_io.RECORDS_FILE) as writer:

        def sink(record: dict[str, Any]) -> None:
            writer.append(record)
            new.append(record)
            bar.update(1)

        try:
            _dispatch(pending, workers, backend, address, sink)
        finally:
            bar.close()
    order = {p: i for i, p in enumerate(identity["policies"])}
    return sorted(existing + new, key=lambda r: (r["scenario_index"], order.get(r["policy"], len(order))))


def _check_arguments(tasks: Sequence[EpisodeTask], workers: int, backend: str) -> None:
    choice("backend", backend, BACKENDS)
    integer("workers", workers, 1)
    if len({t.key for t in tasks}) != len(tasks):
        raise ValueError("tasks contain the same (policy, scenario_index, seed, config) more than once")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise BackendUnavailable(RAY_MISSING) from None


def _dispatch(pending: list[EpisodeTask], workers: int, backend: str, address: str | None, sink: Sink) -> None:
    if not pending:
        return
    if backend == "ray":
        _run_ray(pending, workers, address, sink)
    elif workers == 1 or len(pending) == 1:
        for task in pending:
            sink(execute_task(task))
    else:
        _run_local(pending, workers, sink)


# --- resume -------------------------------------------------------------------------------------
def prepare_out_dir(
    out: Path,
    identity: dict[str, Any],
    tasks: Sequence[EpisodeTask],
    resume: bool,
    run_info: dict[str, Any] | None,
) -> list[dict[str, Any]]:
    """Check the directory against this run, drop a torn last line, and return the records kept."""
    records_path = out / rec_io.RECORDS_FILE
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    if not (records_path.exists() and records_path.stat().st_size > 0):
        manifest = {"identity": identity, "args": run_info or {}, "created_utc": now, "resumed_utc": []}
        rec_io.write_json(out / rec_io.MANIFEST_FILE, manifest)
        return []
    if not resume:
        raise rec_io.RunDirError(
            f"{records_path} already holds records; pass --resume to finish that run, or a new --out"
        )
    manifest = rec_io.read_manifest(out)
    rec_io.check_manifest(manifest, identity, out)
    existing, lines, torn = rec_io.load_records(records_path)
    if torn:
        rec_io.rewrite_records(records_path, lines)
    _check_records(records_path, existing, {t.key for t in tasks})
    assert manifest is not None
    manifest.setdefault("resumed_utc", []).append(now)
    rec_io.write_json(out / rec_io.MANIFEST_FILE, manifest)
    return existing


def _check_records(path: Path, existing: list[dict[str, Any]], wanted: set[tuple[str, int, int, str]]) -> None:
    """Every kept record is a task of this run, and none is there twice."""
    seen: set[tuple[str, int, int, str]] = set()
    for n, r in enumerate(existing):
        try:
            key = rec_io.record_key(r)
        except (KeyError, TypeError, ValueError):
            raise rec_io.RunDirError(f"{path}: line {n + 1} lacks policy/scenario_index/seed/config_hash") from None
        if key not in wanted:
            raise rec_io.RunDirError(f"{path}: line {n + 1} ({key}) is not a task of this run")
        if key in seen:
            raise rec_io.RunDirError(f"{path}: line {n + 1} repeats the episode {key}")
        seen.add(key)


# --- backends -----------------------------------------------------------------------------------
def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; only the main process should act on it, so that
    # the episodes already running finish and are saved before the run stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_local(pending: list[EpisodeTask], workers: int, sink: Sink) -> None:
    pool = ProcessPoolExecutor(max_workers=min(workers, len(pending)), initializer=_ignore_sigint)
    futures: dict[Future, EpisodeTask] = {pool.submit(execute_task, t): t for t in pending}
    consumed: set[Future] = set()
    try:
        for fut in as_completed(futures):
            record = fut.result()
            consumed.add(fut)
            sink(record)
    except BaseException:
        # Keep what is already running: let it finish and save it, then stop.
        pool.shutdown(wait=True, cancel_futures=True)
        for fut in futures:
            if fut not in consumed and fut.done() and not fut.cancelled() and fut.exception() is None:
                sink(fut.result())
        raise
    pool.shutdown(wait=True)


def _run_ray(pending: list[EpisodeTask], workers: int, address: str | None, sink: Sink) -> None:
    import ray  # present: checked before the run directory was touched

    started = False
    if not ray.is_initialized():
        # A new local cluster gets `workers` CPUs; an existing cluster (address) brings its own.
        kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": workers}
        ray.init(**kwargs, include_dashboard=False, logging_level=logging.WARNING)
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(execute_task)
    refs = {remote.remote(t): t for t in pending}
    waiting = list(refs)
    try:
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            for ref in ready:
                sink(_ray_result(ray, ref, refs[ref]))
    except BaseException:
        for ref in waiting:
            ray.cancel(ref)
        raise
    finally:
        if started:
            ray.shutdown()


def _ray_result(ray: Any, ref: Any, task: EpisodeTask) -> dict[str, Any]:
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, EpisodeError):
            raise EpisodeError(str(cause)) from None
        raise EpisodeError(f"episode failed ({task.describe()}) on Ray: {e}") from None


__all__ = ["BACKENDS", "BackendUnavailable", "EpisodeError", "execute_task", "prepare_out_dir", "run_benchmark"]
