"""Run many episodes inline, on a local process pool or on Ray, and resume a run from its directory.

:func:`run_benchmark` appends each record to ``records.jsonl`` in the main
process as soon as it is back, so a killed run loses no finished episode.

Failures. A policy is responsible for never raising on a solver failure (it
falls back and counts it). So an exception inside an episode is a bug: it is
not hidden as an error record but stops the benchmark with an
:class:`EpisodeError` that names the task and carries the worker's traceback.
Every record finished before it is already on disk, and ``--resume`` goes on
from there once the bug is fixed.

A hang is different: an episode that runs past ``episode_timeout_s`` of wall
time is stopped where it runs (a ``SIGALRM`` timer in the process that plays
it, so no other episode is touched) and recorded as a failure, a record with
``timed_out: true`` that the summary counts. The default is ten times the
episode's simulated length (``max_steps * dt``), at least a minute: far beyond
any working policy, so a default run's records never depend on the clock. The
timer interrupts Python code (a loop, a ``sleep``); a hang inside one call to a
C extension is only stopped when that call returns.

Pool workers are started by the ``forkserver`` (``spawn`` where it is missing),
never forked from this multi-threaded process, and they die with the main
process (a watchdog thread, or Linux's parent-death signal for a direct
child), so a killed run leaves no orphan holding its pipes or files.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NamedTuple

from benchmarks import records as rec_io
from benchmarks.episode import run_episode
from benchmarks.metrics import table
from benchmarks.tasks import SCHEMA_VERSION, EpisodeTask, env_version, planner_version, run_identity
from darrms_env.checks import choice, integer, real

BACKENDS = ("local", "ray")
RAY_MISSING = "--backend ray needs Ray, which is not installed; install it with: pip install 'darrms-env[ray]'"
Sink = Callable[[dict[str, Any]], None]


class EpisodeError(RuntimeError):
    """An episode raised; the message names the task and holds the worker's traceback."""


class BackendUnavailable(RuntimeError):
    """The requested execution backend cannot be used here (e.g. Ray not installed)."""


class EpisodeTimeout(BaseException):
    """Raised inside an episode when its wall-time budget is spent.

    A ``BaseException``, so a policy's ``except Exception`` fallback cannot swallow it.
    """


def default_episode_timeout(task: EpisodeTask) -> float:
    """Ten times the episode's simulated length, at least 60 s (see the module doc)."""
    cfg = task.config
    return max(60.0, 10.0 * cfg.max_steps * cfg.dt)


def execute_task(task: EpisodeTask, timeout_s: float | None = None) -> dict[str, Any]:
    """:func:`run_episode` under a wall-time budget (``None``: the default, ``0``: none).

    A timed-out episode gives :func:`timed_out_record`; any exception becomes an
    :class:`EpisodeError` naming the task.
    """
    budget = default_episode_timeout(task) if timeout_s is None else timeout_s
    try:
        with _deadline(budget):
            return run_episode(task)
    except EpisodeTimeout:
        return timed_out_record(task, budget)
    except Exception as e:
        raise EpisodeError(
            f"episode failed ({task.describe()}): {type(e).__name__}: {e}\n"
            f"--- traceback from the worker ---\n{traceback.format_exc()}"
        ) from None


def timed_out_record(task: EpisodeTask, timeout_s: float) -> dict[str, Any]:
    """The record of an episode stopped by its timeout: its identity, the flag and the budget."""
    return {
        "policy": task.policy,
        "scenario_index": task.scenario_index,
        "seed": task.seed,
        "config_hash": task.config_hash,
        "schema_version": SCHEMA_VERSION,
        "planner_version": planner_version(),
        "env_version": env_version(),
        rec_io.TIMED_OUT: True,
        "timeout_s": timeout_s,
    }


_RETRY_S = 0.05


@contextlib.contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Raise :class:`EpisodeTimeout` in this thread after ``seconds`` (0: never).

    Needs ``SIGALRM`` and the main thread (pool and Ray workers, and the inline run, are); elsewhere
    the episode runs unbounded. A timer already armed by the caller (e.g. pytest-timeout) keeps
    working: it fires at its own time through its own handler, and is re-armed afterwards.

    Once due, the timeout is raised again every :data:`_RETRY_S` until it leaves the episode:
    a signal that lands in CasADi's Python glue can be swallowed there (an exception pending
    while SWIG probes an argument is cleared), which let one in four 8+2 first episodes run on.
    """
    if not seconds or not hasattr(signal, "setitimer") or threading.current_thread() is not threading.main_thread():
        yield
        return
    start = time.monotonic()
    outer_s, _ = signal.getitimer(signal.ITIMER_REAL)

    def expire(signum: int, frame: Any) -> None:
        left = seconds - (time.monotonic() - start)
        if left <= 1e-3:
            signal.setitimer(signal.ITIMER_REAL, _RETRY_S)
            raise EpisodeTimeout
        if callable(previous):  # the caller's timer was due first
            previous(signum, frame)
        signal.setitimer(signal.ITIMER_REAL, left)

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, min(seconds, outer_s) if outer_s else seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if outer_s:
            signal.setitimer(signal.ITIMER_REAL, max(outer_s - (time.monotonic() - start), 1e-3))


def run_benchmark(
    tasks: Iterable[EpisodeTask],
    out_dir: str | Path,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    run_info: dict[str, Any] | None = None,
    episode_timeout_s: float | None = None,
) -> list[dict[str, Any]]:
    """Run every task not yet recorded in ``out_dir``; return all records, sorted by scenario then policy.

    ``workers=1`` with the local backend runs inline (no pool), for
    debugging. ``episode_timeout_s`` bounds each episode's wall time (``None``:
    :func:`default_episode_timeout`, ``0``: unbounded). Raises
    :class:`records.RunDirError` when ``out_dir`` already holds records and
    ``resume`` is off, holds a different run, or another run is writing to it;
    :class:`BackendUnavailable` when Ray is asked for but missing;
    :class:`EpisodeError` when an episode raises.
    """
    runs = [(tasks, out_dir, run_info)]
    return run_benchmarks(runs, workers, backend, address, resume, progress, episode_timeout_s)[0]


Run = tuple[Iterable[EpisodeTask], str | Path, dict[str, Any] | None]
"""One run of :func:`run_benchmarks`: its tasks, its directory and its manifest's ``args``."""


class _OpenRun(NamedTuple):
    """A run of :func:`run_benchmarks` once its directory is locked and checked."""

    identity: dict[str, Any]
    existing: list[dict[str, Any]]  # records kept from before (resume)
    pending: list[EpisodeTask]
    writer: rec_io.RecordWriter
    new: list[dict[str, Any]]  # records of this call, as they come back


def run_benchmarks(
    runs: Sequence[Run],
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    episode_timeout_s: float | None = None,
) -> list[list[dict[str, Any]]]:
    """Several runs, each in its own directory as :func:`run_benchmark` keeps it, played as one.

    Their pending episodes are dispatched interleaved (:func:`interleave`), so
    the runs' CPU figures sample the same minutes of a machine whose speed
    drifts: the scale sweep's points, run one after another, read N = 32
    against N = 4 as 2.83x and 3.26x on the same records.
    Each record goes to its own run's file as soon as it is back. Returns each
    run's records, in the order of ``runs``.
    """
    runs = [(list(tasks), Path(out), info) for tasks, out, info in runs]
    _check_arguments([t for tasks, _, _ in runs for t in tasks], workers, backend)
    if episode_timeout_s is not None:
        real("episode_timeout_s", episode_timeout_s, 0.0, unit="s")
    from tqdm import tqdm

    with contextlib.ExitStack() as stack:
        opened: list[_OpenRun] = []
        for tasks, out, info in runs:
            out.mkdir(parents=True, exist_ok=True)
            stack.enter_context(rec_io.RunLock(out))
            identity = run_identity(tasks)
            existing = prepare_out_dir(out, identity, tasks, resume, info)
            done = {rec_io.record_key(r) for r in existing}
            writer = stack.enter_context(rec_io.RecordWriter(out / rec_io.RECORDS_FILE))
            opened.append(_OpenRun(identity, existing, [t for t in tasks if t.key not in done], writer, []))
        route = {t.key: run for run in opened for t in run.pending}
        total, kept = sum(len(tasks) for tasks, _, _ in runs), sum(len(run.existing) for run in opened)
        bar = tqdm(total=total, initial=kept, disable=not progress, unit="episode", desc="darrms-bench")

        def sink(record: dict[str, Any]) -> None:
            run = route[rec_io.record_key(record)]
            run.writer.append(record)
            run.new.append(record)
            bar.update(1)

        try:
            _dispatch(interleave([run.pending for run in opened]), workers, backend, address, sink, episode_timeout_s)
        finally:
            bar.close()
    results = []
    for run in opened:
        order = {p: i for i, p in enumerate(run.identity["policies"])}
        results.append(
            sorted(run.existing + run.new, key=lambda r: (r["scenario_index"], order.get(r["policy"], len(order))))
        )
    return results


def interleave(groups: Sequence[Sequence[Any]]) -> list[Any]:
    """The groups' items merged, each group spread evenly over the whole: item ``i`` of a group of ``n`` at
    ``(i + 1/2) / n`` of the way, ties in group order. Round robin would run a short group's items (the scale
    sweep's 20 at N = 32 against 50 at N = 4) all in the first part of the run."""
    keyed = [((i + 0.5) / len(g), k, item) for k, g in enumerate(groups) for i, item in enumerate(g)]
    return [item for _, _, item in sorted(keyed, key=lambda e: e[:2])]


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


def _dispatch(
    pending: list[EpisodeTask], workers: int, backend: str, address: str | None, sink: Sink, timeout_s: float | None
) -> None:
    if not pending:
        return
    if backend == "ray":
        _run_ray(pending, workers, address, sink, timeout_s)
    elif workers == 1 or len(pending) == 1:
        with _interrupts_noted() as interrupted:
            for task in pending:
                record = execute_task(task, timeout_s)
                if interrupted():  # a Ctrl-C that CasADi's glue swallowed: the episode may be cut short, drop it
                    raise KeyboardInterrupt
                sink(record)
    else:
        _run_local(pending, workers, sink, timeout_s)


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
    rec_io.check_manifest(manifest, identity, out, run_info)
    existing, lines, torn = rec_io.load_records(records_path)
    if torn:
        rec_io.rewrite_records(records_path, lines)
    _check_records(records_path, existing, {t.key for t in tasks})
    assert manifest is not None
    manifest.setdefault("resumed_utc", []).append(now)
    rec_io.write_json(out / rec_io.MANIFEST_FILE, manifest)
    return existing


def _check_records(path: Path, existing: list[dict[str, Any]], wanted: set[tuple[str, int, int, str]]) -> None:
    """Every kept record is whole, a task of this run, and none is there twice."""
    seen: set[tuple[str, int, int, str]] = set()
    fields = [m.record for m in table() if m.record]
    for n, r in enumerate(existing):
        key = _valid_key(path, n, r)
        missing = [] if r.get(rec_io.TIMED_OUT) is True else [f for f in fields if f not in r]
        if missing:
            raise rec_io.RunDirError(f"{path}: line {n + 1} lacks {missing}; the records file is damaged")
        if key not in wanted:
            raise rec_io.RunDirError(f"{path}: line {n + 1} ({key}) is not a task of this run")
        if key in seen:
            raise rec_io.RunDirError(f"{path}: line {n + 1} repeats the episode {key}")
        seen.add(key)


def _valid_key(path: Path, n: int, record: dict[str, Any]) -> tuple[str, int, int, str]:
    """The record's key, its parts checked for type (a scenario_index of 1.4 is refused, not truncated)."""
    try:
        policy, config = record["policy"], record["config_hash"]
        if not isinstance(policy, str) or not isinstance(config, str):
            raise TypeError("policy and config_hash must be strings")
        integer("scenario_index", record["scenario_index"], 0)
        integer("seed", record["seed"], 0)
    except (KeyError, TypeError, ValueError) as e:
        raise rec_io.RunDirError(
            f"{path}: line {n + 1} has no valid policy/scenario_index/seed/config_hash ({e}); the records file "
            "is damaged"
        ) from None
    return rec_io.record_key(record)


# --- backends -----------------------------------------------------------------------------------
def pool_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` where it exists, else ``spawn``: never ``fork`` from a process that runs threads."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["benchmarks.executors"])  # workers start with the heavy imports done
        return ctx
    return multiprocessing.get_context("spawn")


def _init_worker(sys_path: list[str], main_pid: int) -> None:
    # Ctrl-C reaches the whole process group; only the main process should act on it, so that
    # the episodes already running finish and are saved before the run stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.path[:] = sys_path  # a `module:factory` policy imports from where the caller could
    die_with(main_pid)


def die_with(main_pid: int) -> None:
    """End this process when ``main_pid`` dies.

    A forkserver worker's parent is the forkserver, which itself lives as long as any worker does, so a
    parent-death signal would never fire: a watchdog thread polls the main process instead. A direct
    child (``spawn``) on Linux gets the kernel's parent-death signal.
    """
    if sys.platform.startswith("linux") and os.getppid() == main_pid:
        import ctypes

        pr_set_pdeathsig = 1
        with contextlib.suppress(OSError, AttributeError):
            if ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0) == 0:
                if not _alive(main_pid):  # it died before the signal was armed
                    os._exit(1)
                return
    threading.Thread(target=_watch, args=(main_pid,), daemon=True, name="darrms-main-watch").start()


def _watch(main_pid: int) -> None:
    while _alive(main_pid):
        time.sleep(0.5)
    os._exit(1)


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no procfs: the signal probe above is all there is


def _run_local(pending: list[EpisodeTask], workers: int, sink: Sink, timeout_s: float | None) -> None:
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(pending)),
        mp_context=pool_context(),
        initializer=_init_worker,
        initargs=(list(sys.path), os.getpid()),
    )
    futures: dict[Future, EpisodeTask] = {pool.submit(execute_task, t, timeout_s): t for t in pending}
    consumed: set[Future] = set()
    try:
        for fut in as_completed(futures):
            record = fut.result()
            consumed.add(fut)
            sink(record)
    except BaseException:
        try:  # keep what is already running: let it finish and save it, then stop
            pool.shutdown(wait=True, cancel_futures=True)
            for fut in futures:
                if fut not in consumed and fut.done() and not fut.cancelled() and fut.exception() is None:
                    sink(fut.result())
        except KeyboardInterrupt:
            # A second Ctrl-C: stop now, losing only the episodes still running. Cut short, the shutdown
            # left a worker waiting for work forever, and the interpreter's exit joined it (a hang).
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


@contextlib.contextmanager
def _interrupts_noted() -> Iterator[Callable[[], bool]]:
    """Note every SIGINT while the inline run plays, and still raise it as Python does by default.

    A ``KeyboardInterrupt`` raised inside CasADi's Python glue can be cleared there (as
    :func:`_deadline` says of its timeout): an early Ctrl-C let the run play to its end. The note
    stops the run once the episode it was in returns. Outside the main thread signals are not ours.
    """
    noted = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        yield noted.is_set  # another thread's, or SIGINT ignored: left as it is
        return

    def note(signum: int, frame: Any) -> None:
        noted.set()
        previous(signum, frame)

    signal.signal(signal.SIGINT, note)
    try:
        yield noted.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_ray(
    pending: list[EpisodeTask], workers: int, address: str | None, sink: Sink, timeout_s: float | None
) -> None:
    import ray  # present: checked before the run directory was touched

    started = False
    if not ray.is_initialized():
        # A new local cluster gets `workers` CPUs; an existing cluster (address) brings its own.
        kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": workers}
        # The kernel switch reaches cluster workers, which do not inherit this process's environment.
        kernels = {k: os.environ[k] for k in ("DARRMS_ENV_NUMBA",) if k in os.environ}
        runtime_env = {"env_vars": kernels} if kernels else None
        _check_reachable(address)
        try:
            ray.init(**kwargs, runtime_env=runtime_env, include_dashboard=False, logging_level=logging.WARNING)
        except (ConnectionError, RuntimeError, ValueError) as e:  # Ray's ConnectionError read as a write failure
            where = f"the Ray cluster at --address {address!r}" if address else "a local Ray cluster"
            raise BackendUnavailable(f"cannot start or reach {where}: {e}") from None
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(_execute_on_ray)
    refs = {remote.remote(t, timeout_s, list(sys.path)): t for t in pending}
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


RAY_CONNECT_TIMEOUT_S = 5.0


def _check_reachable(address: str | None) -> None:
    """Refuse a ``host:port`` address where nothing accepts a connection within :data:`RAY_CONNECT_TIMEOUT_S`:
    ``ray.init`` retried one for minutes, silently. Only the port is probed, so a listener that is not a Ray
    head passes here and is left to Ray; so are ``auto``, ``ray://`` and other forms, which it fails fast on.
    """
    host, _, port = (address or "").rpartition(":")
    bare_ipv6 = ":" in host and not host.startswith("[")
    if not host or "/" in host or bare_ipv6 or not (port.isascii() and port.isdecimal()):
        return
    if not 0 < int(port) < 65536:
        raise BackendUnavailable(f"'--address' = {address!r} is not allowed; allowed: a port in [1, 65535]")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise BackendUnavailable(
            f"--address {address!r}: no Ray head answers there ({e}); allowed: the host:port of a running "
            "Ray head (`ray start --head` prints it), 'auto' on one of its nodes, or no --address for a local cluster"
        ) from None


def _execute_on_ray(task: EpisodeTask, timeout_s: float | None, sys_path: list[str]) -> dict[str, Any]:
    # As in the pool: a `module:factory` policy imports from where the caller could (paths missing on
    # a remote node are harmless).
    sys.path.extend(p for p in sys_path if p not in sys.path)
    return execute_task(task, timeout_s)


def _ray_result(ray: Any, ref: Any, task: EpisodeTask) -> dict[str, Any]:
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, EpisodeError):
            raise EpisodeError(str(cause)) from None
        raise EpisodeError(f"episode failed ({task.describe()}) on Ray: {e}") from None


__all__ = [
    "BACKENDS",
    "BackendUnavailable",
    "EpisodeError",
    "EpisodeTimeout",
    "default_episode_timeout",
    "die_with",
    "execute_task",
    "pool_context",
    "prepare_out_dir",
    "run_benchmark",
    "timed_out_record",
]
