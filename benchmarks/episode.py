"""One episode: the loop, its per-step bookkeeping, and the record the metrics table makes of it.

:func:`run_episode` plays an :class:`~benchmarks.tasks.EpisodeTask` and returns
a flat, JSON-ready record whose fields are the record fields of
:data:`benchmarks.metrics.METRICS`, in table order.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

import darrms_env
from benchmarks import metrics
from benchmarks import records as rec_io
from benchmarks.tasks import EpisodeTask, check_weights, load_policy
from darrms_env import DarrmsConfig
from darrms_env.checks import fail
from policies.base import ComputeAccounting


class EpisodeStats:
    """Per-step bookkeeping of the cooperative agents, from the env's infos (and, for the encounter
    split of the radius, the true states: a metric may know what no agent does)."""

    def __init__(self, coop: list[str], dt: float) -> None:
        self.coop, self.dt = coop, dt
        self._coop_set = set(coop)
        self.time_to_goal: dict[str, float | None] = dict.fromkeys(coop)
        self.collided = dict.fromkeys(coop, False)
        self.radii: list[float] = []
        self.min_sep = math.inf
        self.trace_sums: list[float] = []
        self.trace_counts: list[int] = []
        self.returns = dict.fromkeys(coop, 0.0)
        self.near_closing_radii: list[float] = []
        self.alone_radii: list[float] = []

    def encounters(self, env: Any) -> dict[str, tuple[bool, bool]]:
        """Each living cooperative agent's ``(near_closing, alone)`` in the true state before a step."""
        ws = env.world_state
        alive = np.flatnonzero(ws["alive"])
        near, alone = darrms_env.encounter_flags(ws["states"][alive], metrics.NEAR_M, metrics.FAR_M)
        names = env.world_agents
        return {
            names[i]: (bool(n), bool(a))
            for i, n, a in zip(alive, near, alone, strict=True)
            if names[i] in self._coop_set
        }

    def observe_encounters(self, before: dict[str, tuple[bool, bool]], infos: dict[str, dict[str, Any]]) -> None:
        """File each radius chosen this step under the encounter its agent was in when choosing it."""
        for a, (near, alone) in before.items():
            if a in infos:
                radius = float(infos[a]["attention_radius"])
                if near:
                    self.near_closing_radii.append(radius)
                if alone:
                    self.alone_radii.append(radius)

    def add_rewards(self, rewards: dict[str, float]) -> None:
        for a, r in rewards.items():
            if a in self._coop_set:
                self.returns[a] += float(r)

    @property
    def mean_return(self) -> float | None:
        return float(np.mean(list(self.returns.values()))) if self.returns else None

    def observe(self, infos: dict[str, dict[str, Any]], after_step: bool) -> None:
        for a, info in infos.items():
            if a not in self._coop_set:
                continue
            sep = info["min_separation"]
            if math.isfinite(sep):  # inf when alone in the world
                self.min_sep = min(self.min_sep, sep)
            if after_step:  # reset infos carry the env's initial radius, not a policy's choice
                self._observe_step(a, info)

    def _observe_step(self, a: str, info: dict[str, Any]) -> None:
        step = info["step"]
        radius = float(info["attention_radius"])
        self.radii.append(radius)
        # The radius was chosen at the start of this step, at time (step - 1) * dt.
        b = int(math.floor((step - 1) * self.dt / metrics.RADIUS_TRACE_DT_S + 1e-9))
        while len(self.trace_sums) <= b:
            self.trace_sums.append(0.0)
            self.trace_counts.append(0)
        self.trace_sums[b] += radius
        self.trace_counts[b] += 1
        if info["reached_goal"] and self.time_to_goal[a] is None:
            self.time_to_goal[a] = step * self.dt
        if info["collided"]:
            self.collided[a] = True

    def count_coop(self, agents: list[str]) -> int:
        return sum(a in self._coop_set for a in agents)

    def radius_trace(self) -> list[float | None]:
        return [round(s / c, 4) if c else None for s, c in zip(self.trace_sums, self.trace_counts, strict=True)]


@dataclass
class Episode:
    """A finished episode, as the metrics table's sources read it."""

    task: EpisodeTask
    config: DarrmsConfig
    steps: int
    collisions: int
    noncoop_collisions: int
    stats: EpisodeStats
    accounting: ComputeAccounting
    decision_cpu_s: list[float]  # CPU of each act() call: one team decision per step
    coop_agent_steps: int
    wall_time_s: float

    @property
    def cpu_s(self) -> float:
        return float(sum(self.decision_cpu_s))

    def decision_cpu_ms(self, q: float) -> float | None:
        """The ``q``-th percentile (100: the worst) of one team decision's CPU time, in ms."""
        return float(np.percentile(self.decision_cpu_s, q)) * 1000.0 if self.decision_cpu_s else None

    @property
    def agent_seconds(self) -> float:
        return self.coop_agent_steps * self.config.dt

    @property
    def time_to_goal(self) -> list[float | None]:
        return [self.stats.time_to_goal[a] for a in self.stats.coop]

    @property
    def arrived_times(self) -> list[float]:
        return [t for t in self.time_to_goal if t is not None]

    @property
    def all_arrived(self) -> bool:
        return len(self.arrived_times) == len(self.stats.coop)

    @cached_property
    def radii(self) -> np.ndarray | None:
        """Every radius a cooperative agent chose, one per agent-step (None if none was chosen)."""
        return np.asarray(self.stats.radii) if self.stats.radii else None

    @staticmethod
    def mean_or_none(values: list[float]) -> float | None:
        """The mean, or ``None`` (not 0) when there is nothing to average."""
        return float(np.mean(values)) if values else None

    def radius_percentile(self, q: float) -> float | None:
        return float(np.percentile(self.radii, q)) if self.radii is not None else None

    def per_agent_second(self, amount: float, scale: float = 1.0) -> float | None:
        agent_s = self.agent_seconds
        return amount / agent_s / scale if agent_s > 0 else None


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
    task.import_user_modules()
    env = darrms_env.parallel_env(**task.env_overrides, render_mode=render_mode)
    policy = load_policy(task.policy, task.policy_overrides)
    check_weights(task, policy)
    policy.reset(env.config, task.seed)
    obs, infos = env.reset(seed=task.seed, options=task.reset_options)
    stats = EpisodeStats([a for a in env.possible_agents if not infos[a]["is_noncoop"]], env.config.dt)
    stats.observe(infos, after_step=False)
    trace = Trace(env) if task.record_trace else None
    if on_step is not None:
        on_step(env)
    decision_cpu_s: list[float] = []
    coop_agent_steps = 0
    while env.agents:
        living = list(env.agents)
        t0 = time.process_time()
        actions = policy.act({a: obs[a] for a in living}, {a: infos[a] for a in living})
        decision_cpu_s.append(time.process_time() - t0)
        coop_agent_steps += stats.count_coop(living)
        before = stats.encounters(env)
        obs, rewards, _terms, _truncs, infos = env.step(actions)
        stats.observe(infos, after_step=True)
        stats.observe_encounters(before, infos)
        stats.add_rewards(rewards)
        if trace is not None:
            trace.add(env)
        if on_step is not None:
            on_step(env)
    wall_s = time.perf_counter() - wall0
    acc = policy.accounting
    _check_accounting(task.policy, acc)
    record = build_record(
        Episode(
            task,
            env.config,
            env.step_count,
            int(env.collisions),
            int(env.noncoop_collisions),
            stats,
            acc,
            decision_cpu_s,
            coop_agent_steps,
            wall_s,
        )
    )
    if trace is not None:
        record["trace"] = trace.as_dict(stats, env.config, env.step_count)
    env.close()
    return rec_io.to_json_value(record)


def _check_accounting(policy: str, acc: ComputeAccounting) -> None:
    """Refuse a policy's counters that no work can make: a user policy's negative or NaN ones reached the
    summary as "-18.15 kB/s" and "-5.0 solves"."""
    for f in dataclasses.fields(acc):
        value = getattr(acc, f.name)
        if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 0):
            fail(f"policy {policy!r}: accounting.{f.name}", value, "a count >= 0 (an int) of the work it did")


def build_record(episode: Episode) -> dict[str, Any]:
    """The record of a finished episode: every record field of the metrics table, in table order."""
    return {m.record: m.source(episode) for m in metrics.table() if m.record and m.source is not None}


class Trace:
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

    def collided(self, stats: EpisodeStats, cfg: DarrmsConfig, steps: int) -> list[bool]:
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

    def as_dict(self, stats: EpisodeStats, cfg: DarrmsConfig, steps: int) -> dict[str, Any]:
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


__all__ = ["Episode", "EpisodeStats", "Trace", "build_record", "run_episode"]
