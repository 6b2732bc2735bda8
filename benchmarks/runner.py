"""Run (scenario, policy) episodes as independent tasks and record what happened.

An :class:`EpisodeTask` names one episode: a scenario index, its seed, a policy
and the env overrides. :func:`run_episode` plays it and returns a flat,
JSON-ready record (fields in :data:`RECORD_FIELDS`). :func:`run_benchmark`
runs many tasks inline, on a local process pool or on Ray, and appends each
record to ``records.jsonl`` in the main process as soon as it is back.

Seeds. The episode seed of scenario ``i`` under base seed ``b`` is
``SeedSequence(b, spawn_key=(i,)).generate_state(1, uint64)[0] >> 11``, which
is the first word of ``SeedSequence(b).spawn(i + 1)[i]`` cut to 53 bits (exact
in any JSON reader). It depends on ``b`` and ``i`` only, never on the policy,
so every policy meets the same scenario: the benchmark is paired. The env is
reset with that seed and the policy gets the same seed.

Failures. A policy is responsible for never raising on a solver failure (it
falls back and counts it). So an exception inside an episode is a bug: it is
not hidden as an error record but stops the benchmark with an
:class:`EpisodeError` that names the task and carries the worker's traceback.
Every record finished before it is already on disk, and ``--resume`` goes on
from there once the bug is fixed.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import math
import signal
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

import darrms_env
import policies
from benchmarks import records as rec_io
from darrms_env import DarrmsConfig, make_config
from policies.base import TeamPolicy
from policies.registry import POLICIES, make_policy

SCHEMA_VERSION = 1
BACKENDS = ("local", "ray")
# The only fields that differ between two runs of one task: they measure time.
TIMING_FIELDS = ("planner_cpu_ms_per_s", "wall_time_s")
RADIUS_TRACE_DT_S = 1.0
RECORD_FIELDS = (
    "schema_version",
    "planner_version",
    "env_version",
    "config_hash",
    "seed",
    "scenario_index",
    "policy",
    "scenario",
    "noncoop_behavior",
    "n_coop",
    "n_noncoop",
    "dt_s",
    "steps",
    "sim_time_s",
    "coop_agent_seconds",
    "time_to_goal_s",
    "collided",
    "mean_time_to_goal_s",
    "makespan_s",
    "arrived",
    "collisions",
    "success",
    "attention_radius_mean_m",
    "radius_p5_m",
    "radius_p50_m",
    "radius_p95_m",
    "interaction_fraction",
    "data_kBps",
    "perception_kBps",
    "prediction_kBps",
    "message_kBps",
    "planner_kBps",
    "solves",
    "solver_iterations",
    "fallbacks",
    "safety_overrides",
    "planner_cpu_ms_per_s",
    "wall_time_s",
    "min_separation_m",
    "radius_trace_dt_s",
    "radius_trace",
)


class EpisodeError(RuntimeError):
    """An episode raised; the message names the task and holds the worker's traceback."""


class BackendUnavailable(RuntimeError):
    """The requested execution backend cannot be used here (e.g. Ray not installed)."""


def planner_version() -> str:
    return str(getattr(policies, "__version__", "unknown"))


def derive_seed(base_seed: int, scenario_index: int) -> int:
    """The episode seed of one scenario: a function of the base seed and index only (53 bits)."""
    if scenario_index < 0:
        raise ValueError(f"scenario_index={scenario_index} is negative; allowed: >= 0")
    ss = np.random.SeedSequence(int(base_seed), spawn_key=(int(scenario_index),))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(11))


# --- policies by name ------------------------------------------------------------------------
def load_policy(name: str) -> TeamPolicy:
    """A fresh policy: a registry name, or ``"package.module:factory"`` for a policy of your own."""
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"policy {name!r} cannot be loaded: {e}") from None
        return factory()
    return make_policy(name)


def policy_problem(name: str) -> str | None:
    """Why ``name`` cannot be used as a policy, or ``None`` if it can."""
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            mod = importlib.import_module(module)
        except ImportError as e:
            return f"policy {name!r}: cannot import module {module!r} ({e})"
        if not callable(getattr(mod, attr, None)):
            return f"policy {name!r}: module {module!r} has no callable {attr!r}"
        return None
    if name not in POLICIES:
        return f"policy {name!r} is unknown; known policies: {', '.join(sorted(POLICIES))} (or module:factory)"
    return None


# --- tasks ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeTask:
    """One (scenario, policy) episode. ``env_overrides`` are DarrmsConfig fields."""

    scenario_index: int
    seed: int
    policy: str
    env_overrides: dict[str, Any] = field(default_factory=dict, hash=False)
    record_trace: bool = False

    @property
    def config(self) -> DarrmsConfig:
        return make_config(**self.env_overrides)

    @property
    def config_hash(self) -> str:
        return rec_io.config_hash(self.config.to_dict())

    @property
    def key(self) -> tuple[str, int, int, str]:
        return (self.policy, self.scenario_index, self.seed, self.config_hash)

    def describe(self) -> str:
        return f"policy={self.policy!r}, scenario_index={self.scenario_index}, seed={self.seed}"


def make_tasks(
    policy_names: Sequence[str],
    n_scenarios: int,
    base_seed: int = 0,
    env_overrides: dict[str, Any] | None = None,
    record_trace: bool = False,
) -> list[EpisodeTask]:
    """Every policy on every scenario, interleaved by scenario so a partial run is already paired.

    The config is validated here, so a bad parameter fails before any episode runs.
    """
    overrides = dict(env_overrides or {})
    cfg = make_config(**overrides)
    if cfg.noncoop_behavior == "external":
        raise ValueError(
            "noncoop_behavior='external' makes the non-cooperative agents PettingZoo agents that need "
            "actions; team policies drive only the cooperative ones. allowed here: 'straight', 'erratic'"
        )
    if cfg.n_coop < 1:
        raise ValueError(f"n_coop={cfg.n_coop}: the benchmark needs at least 1 cooperative agent")
    if n_scenarios < 1:
        raise ValueError(f"n_scenarios={n_scenarios}; allowed: >= 1")
    if len(set(policy_names)) != len(policy_names) or not policy_names:
        raise ValueError(f"policies {list(policy_names)}: give at least one, each once")
    return [
        EpisodeTask(i, derive_seed(base_seed, i), p, overrides, record_trace)
        for i in range(n_scenarios)
        for p in policy_names
    ]


# --- one episode -----------------------------------------------------------------------------------
class _EpisodeStats:
    """Per-step bookkeeping of the cooperative agents, from the env's infos."""

    def __init__(self, coop: list[str], dt: float) -> None:
        self.coop, self.dt = coop, dt
        self._coop_set = set(coop)
        self.time_to_goal: dict[str, float | None] = dict.fromkeys(coop)
        self.collided = dict.fromkeys(coop, False)
        self.radii: list[float] = []
        self.min_sep = math.inf
        self.trace_sums: list[float] = []
        self.trace_counts: list[int] = []

    def observe(self, infos: dict[str, dict[str, Any]], after_step: bool) -> None:
        for a, info in infos.items():
            if a not in self._coop_set:
                continue
            sep = info["min_separation"]
            if math.isfinite(sep):  # inf when alone in the world
                self.min_sep = min(self.min_sep, sep)
            if not after_step:
                continue  # reset infos carry the env's initial radius, not a policy's choice
            step = info["step"]
            radius = float(info["attention_radius"])
            self.radii.append(radius)
            # The radius was chosen at the start of this step, at time (step - 1) * dt.
            b = int(math.floor((step - 1) * self.dt / RADIUS_TRACE_DT_S + 1e-9))
            while len(self.trace_sums) <= b:
                self.trace_sums.append(0.0)
                self.trace_counts.append(0)
            self.trace_sums[b] += radius
            self.trace_counts[b] += 1
            if info["reached_goal"] and self.time_to_goal[a] is None:
                self.time_to_goal[a] = step * self.dt
            if info["collided"]:
                self.collided[a] = True

    def radius_trace(self) -> list[float | None]:
        return [round(s / c, 4) if c else None for s, c in zip(self.trace_sums, self.trace_counts, strict=True)]


def _per_agent_second(amount: float, agent_seconds: float, scale: float = 1.0) -> float | None:
    return amount / agent_seconds / scale if agent_seconds > 0 else None


def run_episode(
    task: EpisodeTask,
    *,
    render_mode: str | None = None,
    on_step: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    """Play one episode and return its record.

    ``on_step(env)`` is called after reset and after every step (the video
    writer grabs frames there). With ``task.record_trace`` the record also
    holds a ``trace`` of every world agent's position and radius per step;
    it reads ``env.world_state``, which only benchmarks may do, never policies.
    """
    wall0 = time.perf_counter()
    env = darrms_env.parallel_env(**task.env_overrides, render_mode=render_mode)
    cfg = env.config
    policy = load_policy(task.policy)
    policy.reset(cfg, task.seed)
    obs, infos = env.reset(seed=task.seed)
    coop = [a for a in env.possible_agents if not infos[a]["is_noncoop"]]
    coop_set = set(coop)
    stats = _EpisodeStats(coop, cfg.dt)
    stats.observe(infos, after_step=False)
    trace = _Trace(env) if task.record_trace else None
    if on_step is not None:
        on_step(env)
    cpu_s = 0.0
    coop_agent_steps = 0
    while env.agents:
        living = list(env.agents)
        step_obs = {a: obs[a] for a in living}
        step_infos = {a: infos[a] for a in living}
        t0 = time.process_time()
        actions = policy.act(step_obs, step_infos)
        cpu_s += time.process_time() - t0
        coop_agent_steps += sum(a in coop_set for a in living)
        obs, _rewards, _terms, _truncs, infos = env.step(actions)
        stats.observe(infos, after_step=True)
        if trace is not None:
            trace.add(env)
        if on_step is not None:
            on_step(env)
    record = _build_record(task, env, policy, stats, coop_agent_steps, cpu_s)
    record["wall_time_s"] = time.perf_counter() - wall0
    if trace is not None:
        record["trace"] = trace.as_dict(stats, cfg, env.step_count)
    env.close()
    return rec_io.to_json_value(record)


def _build_record(
    task: EpisodeTask, env: Any, policy: TeamPolicy, stats: _EpisodeStats, coop_agent_steps: int, cpu_s: float
) -> dict[str, Any]:
    cfg = env.config
    acc = policy.accounting
    agent_s = coop_agent_steps * cfg.dt
    ttg = [stats.time_to_goal[a] for a in stats.coop]
    arrived_t = [t for t in ttg if t is not None]
    radii = np.asarray(stats.radii) if stats.radii else None
    collisions = int(env.collisions)
    p5, p50, p95 = np.percentile(radii, [5, 50, 95]).tolist() if radii is not None else (None, None, None)
    record = {
        "schema_version": SCHEMA_VERSION,
        "planner_version": planner_version(),
        "env_version": darrms_env.__version__,
        "config_hash": rec_io.config_hash(cfg.to_dict()),
        "seed": task.seed,
        "scenario_index": task.scenario_index,
        "policy": task.policy,
        "scenario": cfg.scenario,
        "noncoop_behavior": cfg.noncoop_behavior,
        "n_coop": cfg.n_coop,
        "n_noncoop": cfg.n_noncoop,
        "dt_s": cfg.dt,
        "steps": env.step_count,
        "sim_time_s": env.step_count * cfg.dt,
        "coop_agent_seconds": agent_s,
        "time_to_goal_s": ttg,
        "collided": [stats.collided[a] for a in stats.coop],
        "mean_time_to_goal_s": float(np.mean(arrived_t)) if arrived_t else None,
        "makespan_s": max(arrived_t) if len(arrived_t) == len(ttg) else None,
        "arrived": len(arrived_t),
        "collisions": collisions,
        "success": len(arrived_t) == len(ttg) and collisions == 0,
        "attention_radius_mean_m": float(radii.mean()) if radii is not None else None,
        "radius_p5_m": p5,
        "radius_p50_m": p50,
        "radius_p95_m": p95,
        "interaction_fraction": acc.interacting_agent_steps / acc.agent_steps if acc.agent_steps else None,
        "data_kBps": _per_agent_second(acc.data_bytes, agent_s, 1000.0),
        "perception_kBps": _per_agent_second(acc.perception_bytes, agent_s, 1000.0),
        "prediction_kBps": _per_agent_second(acc.prediction_bytes, agent_s, 1000.0),
        "message_kBps": _per_agent_second(acc.message_bytes, agent_s, 1000.0),
        "planner_kBps": _per_agent_second(acc.planner_bytes, agent_s, 1000.0),
        "solves": acc.solves,
        "solver_iterations": acc.solver_iterations,
        "fallbacks": acc.fallbacks,
        "safety_overrides": acc.safety_overrides,
        "planner_cpu_ms_per_s": _per_agent_second(cpu_s * 1000.0, agent_s),
        "wall_time_s": None,
        "min_separation_m": stats.min_sep,
        "radius_trace_dt_s": RADIUS_TRACE_DT_S,
        "radius_trace": stats.radius_trace(),
    }
    return record


class _Trace:
    """Every world agent's position, radius and liveness per step (for figures, not for records.jsonl)."""

    def __init__(self, env: Any) -> None:
        ws = env.world_state
        self.names = list(getattr(env, "world_agents", [f"agent_{i}" for i in range(len(ws["states"]))]))
        self.noncoop = ws["noncoop"].tolist()
        self.goals = ws["goals"].tolist()
        self.positions: list[Any] = []
        self.radii: list[Any] = []
        self.alive: list[Any] = []
        self.dt = env.config.dt
        self.add(env)

    def add(self, env: Any) -> None:
        ws = env.world_state
        self.positions.append(ws["states"][:, :2].tolist())
        self.radii.append(ws["radii"].tolist())
        self.alive.append(ws["alive"].tolist())

    def collided(self, stats: _EpisodeStats, cfg: DarrmsConfig, steps: int) -> list[bool]:
        """Cooperative agents from their infos; scripted ones left the world early and away from their goal."""
        alive = np.asarray(self.alive, dtype=bool)
        pos = np.asarray(self.positions)
        out = []
        for i, name in enumerate(self.names):
            if name in stats.collided:
                out.append(bool(stats.collided[name]))
                continue
            dead = np.flatnonzero(~alive[:, i])
            if not len(dead) or (dead[0] == len(alive) - 1 and steps >= cfg.max_steps):
                out.append(False)
                continue
            away = np.hypot(*(pos[dead[0], i] - np.asarray(self.goals[i]))) > cfg.goal_tolerance
            out.append(bool(away))
        return out

    def as_dict(self, stats: _EpisodeStats, cfg: DarrmsConfig, steps: int) -> dict[str, Any]:
        return {
            "dt_s": self.dt,
            "names": self.names,
            "noncoop": self.noncoop,
            "goals": self.goals,
            "positions": self.positions,
            "radii": self.radii,
            "alive": self.alive,
            "collided": self.collided(stats, cfg, steps),
        }


def execute_task(task: EpisodeTask) -> dict[str, Any]:
    """:func:`run_episode`, with any exception turned into an :class:`EpisodeError` naming the task."""
    try:
        return run_episode(task)
    except Exception as e:
        raise EpisodeError(
            f"episode failed ({task.describe()}): {type(e).__name__}: {e}\n"
            f"--- traceback from the worker ---\n{traceback.format_exc()}"
        ) from None


# --- many episodes ----------------------------------------------------------------------------------
def run_identity(tasks: Sequence[EpisodeTask]) -> dict[str, Any]:
    """What must match for ``--resume`` to add to a run: versions, the task set, the configs."""
    keys = sorted(t.key for t in tasks)
    configs = {t.config_hash: t.config.to_dict() for t in tasks}
    return {
        "schema_version": SCHEMA_VERSION,
        "planner_version": planner_version(),
        "env_version": darrms_env.__version__,
        "n_tasks": len(tasks),
        "policies": list(dict.fromkeys(t.policy for t in tasks)),
        "tasks_sha256": hashlib.sha256(json.dumps(keys).encode()).hexdigest(),
        "configs": configs,
    }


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
    :class:`EpisodeError` when an episode raises.
    """
    tasks = list(tasks)
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}; allowed: {list(BACKENDS)}")
    if workers < 1:
        raise ValueError(f"workers={workers}; allowed: >= 1")
    if len({t.key for t in tasks}) != len(tasks):
        raise ValueError("tasks contain the same (policy, scenario_index, seed, config) more than once")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    records_path = out / rec_io.RECORDS_FILE
    identity = run_identity(tasks)
    existing = _prepare_out_dir(out, records_path, identity, tasks, resume, run_info)
    done = {rec_io.record_key(r) for r in existing}
    pending = [t for t in tasks if t.key not in done]
    new: list[dict[str, Any]] = []

    from tqdm import tqdm

    bar = tqdm(total=len(tasks), initial=len(done), disable=not progress, unit="episode", desc="darrms-bench")
    with rec_io.RecordWriter(records_path) as writer:

        def sink(record: dict[str, Any]) -> None:
            writer.append(record)
            new.append(record)
            bar.update(1)

        try:
            if not pending:
                pass
            elif backend == "ray":
                _run_ray(pending, workers, address, sink)
            elif workers == 1 or len(pending) == 1:
                for task in pending:
                    sink(execute_task(task))
            else:
                _run_local(pending, workers, sink)
        finally:
            bar.close()
    order = {p: i for i, p in enumerate(identity["policies"])}
    return sorted(existing + new, key=lambda r: (r["scenario_index"], order.get(r["policy"], len(order))))


def _prepare_out_dir(
    out: Path,
    records_path: Path,
    identity: dict[str, Any],
    tasks: Sequence[EpisodeTask],
    resume: bool,
    run_info: dict[str, Any] | None,
) -> list[dict[str, Any]]:
    """Check the directory against this run, drop a torn last line, and return the records kept."""
    has_records = records_path.exists() and records_path.stat().st_size > 0
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    if not has_records:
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
    wanted = {t.key for t in tasks}
    seen: set[tuple[str, int, int, str]] = set()
    for n, r in enumerate(existing):
        try:
            key = rec_io.record_key(r)
        except (KeyError, TypeError, ValueError):
            raise rec_io.RunDirError(
                f"{records_path}: line {n + 1} lacks policy/scenario_index/seed/config_hash"
            ) from None
        if key not in wanted:
            raise rec_io.RunDirError(f"{records_path}: line {n + 1} ({key}) is not a task of this run")
        if key in seen:
            raise rec_io.RunDirError(f"{records_path}: line {n + 1} repeats the episode {key}")
        seen.add(key)
    assert manifest is not None
    manifest.setdefault("resumed_utc", []).append(now)
    rec_io.write_json(out / rec_io.MANIFEST_FILE, manifest)
    return existing


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; only the main process should act on it, so that
    # the episodes already running finish and are saved before the run stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_local(pending: list[EpisodeTask], workers: int, sink: Callable[[dict[str, Any]], None]) -> None:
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


def _run_ray(
    pending: list[EpisodeTask], workers: int, address: str | None, sink: Callable[[dict[str, Any]], None]
) -> None:
    try:
        import ray
    except ImportError:
        raise BackendUnavailable(
            "--backend ray needs Ray, which is not installed; install it with: pip install 'darrms-env[ray]'"
        ) from None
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
                try:
                    record = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, EpisodeError):
                        raise EpisodeError(str(cause)) from None
                    raise EpisodeError(f"episode failed ({refs[ref].describe()}) on Ray: {e}") from None
                sink(record)
    except BaseException:
        for ref in waiting:
            ray.cancel(ref)
        raise
    finally:
        if started:
            ray.shutdown()


def strip_timing(record: dict[str, Any]) -> dict[str, Any]:
    """A record without its timing fields, for determinism checks."""
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


__all__ = [
    "BACKENDS",
    "RECORD_FIELDS",
    "SCHEMA_VERSION",
    "TIMING_FIELDS",
    "BackendUnavailable",
    "EpisodeError",
    "EpisodeTask",
    "derive_seed",
    "execute_task",
    "load_policy",
    "make_tasks",
    "policy_problem",
    "run_benchmark",
    "run_episode",
    "run_identity",
    "strip_timing",
]
