"""The metrics table: one row per quantity, read by the records, the summary, its CSV/Markdown and the plots.

A row (:class:`Metric`) says how an episode yields the quantity (``source``,
stored in the record field ``record``), how a policy's summary aggregates it
(``reducer`` over the policy's records, stored as ``summary``), how
``summary.md`` shows it (``label``, ``fmt``, ``paper_row``), whether it is
compared pair by pair against the baseline (``paired``), whether it measures
time rather than behaviour (``timing``), and whether it has a figure
(``plot``). Records hold the fields in table order, and so do the summary and
its CSV; the Markdown table shows the paper's Table rows first.

Adding a metric is adding a row, e.g. the planner's iterations per solve::

    Metric(
        "iterations_per_solve",
        lambda ep: ep.accounting.solver_iterations / ep.accounting.solves if ep.accounting.solves else None,
        reducer=mean, label="Solver iterations per solve", fmt=".1f",
    ),

A source reads an :class:`benchmarks.episode.Episode`: the task, the world's
config, ``steps``, ``collisions`` (pairs with a cooperative agent) and
``noncoop_collisions`` (pairs of two non-cooperative agents), the per-step
``stats`` of the cooperative agents, the policy's ``accounting``
(``policies.base.ComputeAccounting``), and the CPU and wall time spent (in
all, and per ``act()`` call: ``decision_cpu_ms(q)``).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

import darrms_env
from benchmarks.tasks import SCHEMA_VERSION, planner_version

if TYPE_CHECKING:
    from benchmarks.episode import Episode

RADIUS_TRACE_DT_S = 1.0
NEAR_M = 50.0
"""A neighbour this close and closing is the risk a radius should grow for (issue 10's bar)."""
FAR_M = 100.0
"""No one this close: an agent alone, whose radius may shrink."""


# --- reducers: a policy's per-episode values -> its summary value --------------------------------
def _present(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def mean(values: Sequence[Any]) -> float | None:
    """Mean of the values present (each episode weighs the same)."""
    xs = _present(values)
    return float(np.mean(xs)) if xs else None


def mean_of_items(values: Sequence[Sequence[Any]]) -> float | None:
    """Mean over the items of per-episode lists (e.g. over every agent that arrived)."""
    return mean([t for v in values for t in v if t is not None])


def median(values: Sequence[Any]) -> float | None:
    xs = _present(values)
    return statistics.median(xs) if xs else None


def minimum(values: Sequence[Any]) -> float | None:
    xs = _present(values)
    return min(xs) if xs else None


def maximum(values: Sequence[Any]) -> float | None:
    xs = _present(values)
    return max(xs) if xs else None


def total(values: Sequence[Any]) -> int:
    """Sum of counts: events that should not happen are totalled, not averaged."""
    return int(sum(values))


def count(values: Sequence[Any]) -> int:
    return len(values)


def count_positive(values: Sequence[Any]) -> int:
    return int(sum(v > 0 for v in values))


def fraction(values: Sequence[Any]) -> float | None:
    """Share of episodes where the value is true."""
    return sum(bool(v) for v in values) / len(values) if values else None


# --- the row ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Plot:
    """A figure of one metric, per policy: its ``kind`` is one of :data:`benchmarks.plots.PLOTTERS`."""

    file: str
    kind: str
    title: str
    xlabel: str
    ylabel: str
    present: str = "with a value"  # what an item with a value is, in the legend (``distribution``)
    empty: str = "no values"  # the figure's text when no episode has one


@dataclass(frozen=True)
class Metric:
    """One quantity: how an episode yields it and how a summary aggregates, shows and pairs it."""

    record: str | None  # the record field; None: a summary-only row computed from ``reads``
    source: Callable[[Episode], Any] | None = None
    reducer: Callable[[Sequence[Any]], Any] | None = None  # the policy's values -> summary value
    summary: str | None = None  # the summary key, when it differs from ``record``
    reads: str | None = None  # the record field the reducer reads, when it differs from ``record``
    label: str | None = None  # the row in summary.md
    fmt: str | Callable[[Mapping[str, Any]], str] = ""  # format spec, or the whole cell from the policy's summary
    paper_row: int | None = None  # its row in the paper's Table: such rows are shown first, in that order
    paired: str | None = None  # label of its paired difference against the baseline
    pairs_on: str | None = None  # the per-episode record field paired, when it differs from ``reads``
    timing: bool = False  # measures the machine, not the behaviour: differs between runs of one task
    plot: Plot | None = None

    @property
    def key(self) -> str:
        """The summary key."""
        return self.summary or self.record or ""

    @property
    def field(self) -> str:
        """The record field the summary reads."""
        return self.reads or self.record or ""

    @property
    def pair_field(self) -> str:
        return self.pairs_on or self.field


def _kbps(amount: Callable[[Episode], float]) -> Callable[[Episode], float | None]:
    return lambda ep: ep.per_agent_second(amount(ep), 1000.0)


def _encounter_metrics(situation: str, name: str, label: str) -> tuple[Metric, Metric]:
    """The team's mean radius in one encounter situation, and the agent-steps behind it (None when there are none)."""
    radii = f"{situation}_radii"
    return (
        Metric(
            name,
            lambda ep: ep.mean_or_none(getattr(ep.stats, radii)),
            reducer=mean,
            label=f"Attention radius, {label} (m)",
            fmt=".2f",
        ),
        Metric(
            f"{situation}_steps",
            lambda ep: len(getattr(ep.stats, radii)),
            reducer=total,
            label=f"Agent-steps with {label} (total)",
        ),
    )


METRICS: tuple[Metric, ...] = (
    # --- what was played ---------------------------------------------------------------------
    Metric("schema_version", lambda ep: SCHEMA_VERSION),
    Metric("planner_version", lambda ep: planner_version()),
    Metric("env_version", lambda ep: darrms_env.__version__),
    Metric("config_hash", lambda ep: ep.task.config_hash),
    Metric("seed", lambda ep: ep.task.seed),
    Metric("scenario_index", lambda ep: ep.task.scenario_index),
    Metric("policy", lambda ep: ep.task.policy),
    Metric("scenario", lambda ep: "layouts" if ep.task.layout is not None else ep.config.scenario),
    Metric("noncoop_behavior", lambda ep: ep.config.noncoop_behavior),
    Metric("n_coop", lambda ep: ep.config.n_coop),
    Metric("n_noncoop", lambda ep: ep.config.n_noncoop),
    Metric("dt_s", lambda ep: ep.config.dt),
    Metric("steps", lambda ep: ep.steps),
    Metric("sim_time_s", lambda ep: ep.steps * ep.config.dt),
    Metric("coop_agent_seconds", lambda ep: ep.agent_seconds),
    # --- outcome -----------------------------------------------------------------------------
    Metric(
        "time_to_goal_s",
        lambda ep: ep.time_to_goal,
        reducer=mean_of_items,
        label="Average time to destination (s)",
        fmt=".3f",
        paper_row=2,
        paired="time to destination (s), mean per episode",  # the Table pools arrived agents
        pairs_on="mean_time_to_goal_s",
        plot=Plot(
            "time_to_goal.png",
            "distribution",
            "Distribution of time to destination",
            "time to destination (s); dashed: mean",
            "cooperative agents",
            present="arrived",
            empty="no cooperative agent arrived",
        ),
    ),
    Metric("collided", lambda ep: [ep.stats.collided[a] for a in ep.stats.coop]),
    Metric("mean_time_to_goal_s", lambda ep: float(np.mean(ep.arrived_times)) if ep.arrived_times else None),
    Metric(
        "makespan_s",
        lambda ep: max(ep.arrived_times) if ep.all_arrived else None,
        reducer=mean,
        label="Makespan, all arrived (s)",
        fmt=".3f",
    ),
    Metric("arrived", lambda ep: len(ep.arrived_times)),
    Metric(
        "collisions",
        lambda ep: ep.collisions,
        reducer=total,
        label="Collisions (pairs / episodes with one)",
        fmt=lambda s: f"{s['collisions']} / {s['collision_episodes']}",
    ),
    Metric(None, summary="collision_episodes", reads="collisions", reducer=count_positive),
    Metric(
        "noncoop_collisions",
        lambda ep: ep.noncoop_collisions,
        reducer=total,
        label="Collisions between two non-cooperative agents (not the team's)",
    ),
    Metric(
        "success",
        # DESIGN §6: every cooperative agent home and none of them in a collision; a contact between
        # two non-cooperative agents never lowers it.
        lambda ep: ep.all_arrived and not any(ep.stats.collided.values()),
        summary="success_rate",
        reducer=fraction,
        label="Success rate",
        fmt=".1%",
    ),
    Metric(
        "mean_return",
        lambda ep: ep.stats.mean_return,
        reducer=mean,
        label="Return per cooperative agent (the env's reward, mean)",
        fmt=".2f",
    ),
    # --- attention ---------------------------------------------------------------------------
    Metric(
        "attention_radius_mean_m",
        lambda ep: float(ep.radii.mean()) if ep.radii is not None else None,
        summary="attention_radius_m",
        reducer=mean,
        label="Average attention radius (m)",
        fmt=".2f",
        paper_row=1,
    ),
    Metric("radius_p5_m", lambda ep: ep.radius_percentile(5)),
    Metric("radius_p50_m", lambda ep: ep.radius_percentile(50)),
    Metric("radius_p95_m", lambda ep: ep.radius_percentile(95)),
    *_encounter_metrics("near_closing", "radius_near_closing_m", f"a closing neighbour within {NEAR_M:g} m"),
    *_encounter_metrics("alone", "radius_alone_m", f"no one within {FAR_M:g} m"),
    Metric(
        "interaction_fraction",
        lambda ep: (
            ep.accounting.interacting_agent_steps / ep.accounting.agent_steps if ep.accounting.agent_steps else None
        ),
        reducer=mean,
        label="Interaction fraction",
        fmt=".3f",
    ),
    # --- compute -----------------------------------------------------------------------------
    Metric(
        "data_kBps",
        _kbps(lambda ep: ep.accounting.data_bytes),
        reducer=mean,
        label="Average resource consumption rate (kB/s)",
        fmt=".2f",
        paper_row=3,
        paired="resource consumption rate (kB/s)",
        plot=Plot(
            "compute_vs_safety.png",
            "against_separation",
            "Compute against safety (one point per episode)",
            "minimum separation in the episode (m)",
            "data rate per agent (kB/s)",
        ),
    ),
    Metric("perception_kBps", _kbps(lambda ep: ep.accounting.perception_bytes)),
    Metric("prediction_kBps", _kbps(lambda ep: ep.accounting.prediction_bytes)),
    Metric("message_kBps", _kbps(lambda ep: ep.accounting.message_bytes)),
    Metric("planner_kBps", _kbps(lambda ep: ep.accounting.planner_bytes)),
    Metric("solves", lambda ep: ep.accounting.solves, reducer=mean, label="Solves per episode", fmt=".1f"),
    Metric("solver_iterations", lambda ep: ep.accounting.solver_iterations),
    Metric("fallbacks", lambda ep: ep.accounting.fallbacks, reducer=total, label="Fallbacks (total)"),
    Metric(
        "safety_overrides", lambda ep: ep.accounting.safety_overrides, reducer=total, label="Safety overrides (total)"
    ),
    Metric(
        "planner_cpu_ms_per_s",
        lambda ep: ep.per_agent_second(ep.cpu_s * 1000.0),
        reducer=median,  # CPU time is noisy
        label="Planner CPU (ms per agent-second, median)",
        fmt=".3f",
        paired="planner CPU (ms/s, means: noisy)",
        timing=True,
    ),
    Metric(
        "decision_cpu_p99_ms",
        lambda ep: ep.decision_cpu_ms(99),
        reducer=median,
        label="Team-decision CPU p99 (ms per act() call, median over episodes)",
        fmt=".2f",
        timing=True,
    ),
    Metric(
        "decision_cpu_max_ms",
        lambda ep: ep.decision_cpu_ms(100),
        reducer=maximum,
        label="Team-decision CPU, worst call (ms)",
        fmt=".2f",
        timing=True,
    ),
    Metric("wall_time_s", lambda ep: ep.wall_time_s, timing=True),
    # --- safety and the radius over time -----------------------------------------------------
    Metric("min_separation_m", lambda ep: ep.stats.min_sep, reducer=minimum, label="Minimum separation (m)", fmt=".2f"),
    Metric("radius_trace_dt_s", lambda ep: RADIUS_TRACE_DT_S),
    Metric(
        "radius_trace",
        lambda ep: ep.stats.radius_trace(),
        plot=Plot(
            "radius_over_time.png",
            "trace",
            "Attention radius over time",
            "simulated time (s)",
            "cooperative attention radius (m)",
        ),
    ),
    # --- decisions that stay cheap (issue 8): checks, keeps, searches, budget overruns ----------
    Metric("check_kBps", _kbps(lambda ep: ep.accounting.check_bytes)),
    Metric("plan_checks", lambda ep: ep.accounting.plan_checks),
    Metric(
        "plans_kept",
        lambda ep: ep.accounting.plans_kept,
        reducer=mean,
        label="Standing plans kept per episode",
        fmt=".1f",
    ),
    Metric(
        "order_searches",
        lambda ep: ep.accounting.order_searches,
        reducer=mean,
        label="Order-of-play searches per episode",
        fmt=".2f",
    ),
    Metric(
        "decision_overruns",
        lambda ep: ep.accounting.decision_overruns,
        reducer=total,
        label="Decisions deferred by the budget (total)",
    ),
    # --- faults the team survived (issue 11) -------------------------------------------
    Metric(
        "prediction_failures",
        lambda ep: ep.accounting.prediction_failures,
        reducer=total,
        label="Predictor faults, track restarted (total)",
    ),
    Metric(
        "input_faults",
        lambda ep: ep.accounting.input_faults,
        reducer=total,
        label="Non-finite inputs ignored or braked on (total)",
    ),
    Metric(None, summary="episodes", reads="policy", reducer=count, label="Episodes"),
)


def table() -> tuple[Metric, ...]:
    """The table as it is now (read at call time, so a row added to :data:`METRICS` is seen everywhere)."""
    return METRICS


def record_fields() -> tuple[str, ...]:
    return tuple(m.record for m in table() if m.record)


def timing_fields() -> tuple[str, ...]:
    return tuple(m.record for m in table() if m.record and m.timing)


def summarised() -> tuple[Metric, ...]:
    return tuple(m for m in table() if m.reducer is not None)


def paired() -> tuple[Metric, ...]:
    return tuple(m for m in summarised() if m.paired)


def plotted() -> tuple[Metric, ...]:
    return tuple(m for m in table() if m.plot is not None)


RECORD_FIELDS = record_fields()
TIMING_FIELDS = timing_fields()
"""The only record fields that differ between two runs of one task: they measure time."""


def strip_timing(record: Mapping[str, Any]) -> dict[str, Any]:
    """A record without its timing fields, for determinism checks."""
    timing = set(timing_fields())
    return {k: v for k, v in record.items() if k not in timing}


__all__ = [
    "FAR_M",
    "METRICS",
    "NEAR_M",
    "RADIUS_TRACE_DT_S",
    "RECORD_FIELDS",
    "TIMING_FIELDS",
    "Metric",
    "Plot",
    "count",
    "count_positive",
    "fraction",
    "mean",
    "maximum",
    "mean_of_items",
    "median",
    "minimum",
    "paired",
    "plotted",
    "record_fields",
    "strip_timing",
    "summarised",
    "table",
    "timing_fields",
]
