"""Planner latency: one follower solve per backend, and one order-of-play decision.

Bars (DESIGN.md §7): a warm follower solve (20 knots) <= 5 ms median; an
order-of-play decision for 3 followers <= 60 ms median. Timings are wall
clock (``time.perf_counter``) around the planner calls, after a warm-up call
that builds every solver; everything else in the result is deterministic for
a seed. The CLI calls :func:`run_planner_latency` and :func:`format_table`.

The cases are seeded crossings: followers start 25 m from a common centre,
heading for the antipode, so their 5 s plans meet; the leader (the
non-cooperative agent's prediction, with sigma growing along the horizon)
crosses between them. A "warm" solve is the replanning one: solve, advance
one replanning period (1 s = 4 knots), perturb the state, and solve again
from the shifted plan against the advanced obstacles.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from darrms_env import DarrmsConfig
from policies.darrms import DarrmsParams
from policies.ordering import (
    FollowerSpec,
    LeaderPrediction,
    branch_and_bound_order,
    choose_order,
    exhaustive_order,
)
from policies.stackelberg import BACKENDS, FollowerPlanner, ObstacleSet, shift_plan

BARS_MS = {"single_solve_median": 5.0, "decision_3_followers_median": 60.0}
POLICY = DarrmsParams()
PLANNER = POLICY.planner
"""The planner exactly as the DARRMS policy runs it (20 knots of 0.2 s)."""
KNOT_DT_S = PLANNER.knot_dt_s
REPLAN_KNOTS = round(POLICY.replan_period * DarrmsConfig().dt / KNOT_DT_S)
"""One replanning period (10 env steps = 1 s) in knots."""


# --------------------------------------------------------------------------
# seeded cases
# --------------------------------------------------------------------------
def crossing_case(
    rng: np.random.Generator,
    n_followers: int,
    n_knots: int = PLANNER.n_knots,
    knot_dt_s: float = KNOT_DT_S,
    with_leader: bool = True,
    radius_m: float = 25.0,
) -> tuple[list[FollowerSpec], LeaderPrediction | None]:
    """Followers on a circle heading across it, and a leader crossing between them."""
    base = rng.uniform(0.0, 2.0 * np.pi)
    angles = base + np.arange(n_followers) * 2.0 * np.pi / max(n_followers, 1) + rng.normal(0.0, 0.25, n_followers)
    followers = []
    for i, a in enumerate(angles):
        x0 = np.array(
            [radius_m * np.cos(a), radius_m * np.sin(a), rng.uniform(6.0, 10.0), a + np.pi + rng.normal(0, 0.1)]
        )
        followers.append(FollowerSpec(i, x0, -2.5 * x0[:2] + rng.normal(0.0, 3.0, 2)))
    leader = None
    if with_leader:
        b = base + np.pi / max(n_followers, 1) + rng.normal(0.0, 0.3)
        start = 1.2 * radius_m * np.array([np.cos(b), np.sin(b)])
        heading = -start / np.linalg.norm(start)
        t = knot_dt_s * np.arange(n_knots + 1)
        pos = start + rng.uniform(6.0, 10.0) * t[:, None] * heading
        leader = LeaderPrediction(pos, 0.5 + 0.4 * t)
    return followers, leader


def advance(obstacles: ObstacleSet, steps: int) -> ObstacleSet:
    """Constant-velocity obstacles ``steps`` knots later (the last velocity extrapolated)."""
    if obstacles.count == 0:
        return obstacles
    vel = obstacles.positions[:, -1:] - obstacles.positions[:, -2:-1]
    tail = obstacles.positions[:, -1:] + vel * np.arange(1, steps + 1)[None, :, None]
    sig_tail = np.repeat(obstacles.sigma[:, -1:], steps, axis=1)
    return ObstacleSet(
        np.concatenate([obstacles.positions[:, steps:], tail], axis=1),
        np.concatenate([obstacles.sigma[:, steps:], sig_tail], axis=1),
        obstacles.active,
    )


def single_cases(
    rng: np.random.Generator, count: int, n_obstacles: int, n_knots: int = PLANNER.n_knots, knot_dt_s: float = KNOT_DT_S
) -> list[tuple[np.ndarray, np.ndarray, ObstacleSet]]:
    """``count`` (x0, goal, obstacles) problems: follower 0 of a crossing, leader + other followers' paths."""
    cases = []
    for _ in range(count):
        followers, leader = crossing_case(rng, n_obstacles + 1, n_knots, knot_dt_s)
        trajs: list[tuple[np.ndarray, np.ndarray | None]] = []
        if n_obstacles >= 1 and leader is not None:
            trajs.append((leader.positions, leader.sigma))
        for f in followers[1:n_obstacles]:
            # Another follower driving straight at its current speed and heading.
            t = knot_dt_s * np.arange(n_knots + 1)[:, None]
            trajs.append((f.x0[:2] + f.x0[2] * t * np.array([np.cos(f.x0[3]), np.sin(f.x0[3])]), None))
        me = followers[0]
        cases.append((me.x0, me.goal, ObstacleSet.from_trajectories(trajs, n_knots)))
    return cases


# --------------------------------------------------------------------------
# measurements
# --------------------------------------------------------------------------
def _summary(times_s: list[float]) -> dict[str, float]:
    ms = np.asarray(times_s) * 1e3
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "n": len(ms)}


def measure_single_solves(backend: str, n_obstacles: int, repeats: int, seed: int, jit: bool = False) -> dict[str, Any]:
    """Warm (replanning) and cold solve latency of one follower for one backend."""
    env = DarrmsConfig()
    planner = FollowerPlanner(env, PLANNER.replace(backend=backend, jit=jit))
    planner.warm_up()
    rng = np.random.default_rng(seed)
    cases = single_cases(rng, repeats + 1, n_obstacles)
    noise = np.random.default_rng(seed + 1).normal(0.0, 1.0, (len(cases), 4)) * np.array([0.2, 0.2, 0.1, 0.02])
    warm_t, cold_t, warm_it, cold_it = [], [], [], []
    warm_ok = cold_ok = 0
    for i, (x0, goal, obs) in enumerate(cases):
        t0 = time.perf_counter()
        first = planner.solve(x0, goal, obs)
        t1 = time.perf_counter()
        x1 = first.states[REPLAN_KNOTS] + noise[i]
        later = advance(obs, REPLAN_KNOTS)
        guess = shift_plan(first, REPLAN_KNOTS)
        t2 = time.perf_counter()
        second = planner.solve(x1, goal, later, warm=guess)
        t3 = time.perf_counter()
        if i == 0:
            continue  # warm-up: first calls pay for lazy allocations
        cold_t.append(t1 - t0)
        warm_t.append(t3 - t2)
        cold_ok += first.success
        warm_ok += second.success
        cold_it.append(first.iterations)
        warm_it.append(second.iterations)
    return {
        "backend": backend,
        "jit": jit,
        "n_obstacles": n_obstacles,
        "warm": _summary(warm_t) | {"success_rate": warm_ok / repeats, "mean_iterations": float(np.mean(warm_it))},
        "cold": _summary(cold_t) | {"success_rate": cold_ok / repeats, "mean_iterations": float(np.mean(cold_it))},
        "fallbacks": planner.stats.fallbacks,
    }


def measure_decisions(n_followers: int, repeats: int, seed: int, jit: bool = False) -> dict[str, Any]:
    """One order-of-play decision: exhaustive against branch and bound, same cases."""
    env = DarrmsConfig()
    planner = FollowerPlanner(env, PLANNER.replace(jit=jit))
    planner.warm_up()
    rng = np.random.default_rng(seed)
    cases = [crossing_case(rng, n_followers) for _ in range(repeats + 1)]
    methods = {
        "exhaustive": lambda f, lead: exhaustive_order(planner, f, lead),
        "branch_and_bound": lambda f, lead: branch_and_bound_order(planner, f, lead),
        "branch_and_bound_sibling": lambda f, lead: branch_and_bound_order(planner, f, lead, bound="sibling"),
        "choose_order": lambda f, lead: choose_order(planner, f, lead),
    }
    out: dict[str, Any] = {"n_followers": n_followers, "jit": jit}
    best: dict[str, list[float]] = {}
    for name, run in methods.items():
        times, solves, fallbacks = [], [], 0
        for i, (followers, leader) in enumerate(cases):
            t0 = time.perf_counter()
            result = run(followers, leader)
            elapsed = time.perf_counter() - t0
            if i == 0:
                continue
            times.append(elapsed)
            solves.append(result.solves)
            fallbacks += result.fallbacks
            best.setdefault(name, []).append(result.total_cost)
        out[name] = _summary(times) | {"mean_solves": float(np.mean(solves)), "fallbacks": fallbacks}
    ref = np.asarray(best["exhaustive"])
    for name in ("branch_and_bound", "branch_and_bound_sibling"):
        gap = (np.asarray(best[name]) - ref) / np.abs(ref)
        out[name]["max_rel_gap_to_exhaustive"] = float(gap.max())
    return out


def run_planner_latency(
    repeats: int = 30,
    seed: int = 0,
    backends: tuple[str, ...] = BACKENDS,
    follower_counts: tuple[int, ...] = (1, 2, 3, 4),
    obstacle_counts: tuple[int, ...] = (0, 1, 2),
    jit: bool = False,
) -> dict[str, Any]:
    """Every planner latency figure, as a JSON-ready dict.

    ``repeats`` cases per configuration (plus one untimed warm-up case);
    ``jit=True`` also compiles the NLP to C (needs a C compiler).
    """
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"benchmark parameter 'repeats' = {repeats!r} is not allowed; allowed: integer >= 1")
    single = [measure_single_solves(b, m, repeats, seed, jit) for b in backends for m in obstacle_counts]
    decisions = [measure_decisions(n, repeats, seed, jit) for n in follower_counts]
    default = PLANNER
    result: dict[str, Any] = {
        "repeats": repeats,
        "seed": seed,
        "jit": jit,
        "planner": {"n_knots": default.n_knots, "knot_dt_s": default.knot_dt_s, "default_backend": default.backend},
        "bars_ms": BARS_MS,
        "single_solve": single,
        "decision": decisions,
    }
    result["bars_met"] = _bars_met(result)
    return result


def _bars_met(result: dict[str, Any]) -> dict[str, bool]:
    backend = result["planner"]["default_backend"]
    warm = [s["warm"]["median_ms"] for s in result["single_solve"] if s["backend"] == backend]
    three = [d["choose_order"]["median_ms"] for d in result["decision"] if d["n_followers"] == 3]
    met = {}
    if warm:
        met["single_solve_median"] = max(warm) <= BARS_MS["single_solve_median"]
    if three:
        met["decision_3_followers_median"] = three[0] <= BARS_MS["decision_3_followers_median"]
    return met


def format_table(result: dict[str, Any]) -> str:
    """Markdown tables of :func:`run_planner_latency`'s result."""
    lines = [
        f"Planner latency ({result['repeats']} cases each, seed {result['seed']}, jit={result['jit']}; "
        f"default backend {result['planner']['default_backend']})",
        "",
        "One follower solve, 20 knots (warm = replanning from the shifted plan)",
        "",
        "| backend | obstacles | warm median ms | warm p95 ms | warm iters | warm ok | cold median ms | cold ok |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in result["single_solve"]:
        w, c = s["warm"], s["cold"]
        lines.append(
            f"| {s['backend']} | {s['n_obstacles']} | {w['median_ms']:.2f} | {w['p95_ms']:.2f} | "
            f"{w['mean_iterations']:.1f} | {w['success_rate']:.0%} | {c['median_ms']:.2f} | {c['success_rate']:.0%} |"
        )
    lines += [
        "",
        "One order-of-play decision (leader + followers)",
        "",
        "| followers | method | median ms | p95 ms | mean solves | max rel gap to exhaustive |",
        "|---|---|---|---|---|---|",
    ]
    for d in result["decision"]:
        for name in ("exhaustive", "branch_and_bound", "branch_and_bound_sibling", "choose_order"):
            m = d[name]
            gap = m.get("max_rel_gap_to_exhaustive")
            gap_s = "" if gap is None else f"{gap:.1e}"
            lines.append(
                f"| {d['n_followers']} | {name} | {m['median_ms']:.1f} | {m['p95_ms']:.1f} | "
                f"{m['mean_solves']:.1f} | {gap_s} |"
            )
    lines += [
        "",
        "Bars: "
        + ", ".join(
            f"{k} <= {v} ms: {'met' if result['bars_met'].get(k) else 'MISSED'}" for k, v in result["bars_ms"].items()
        ),
    ]
    return "\n".join(lines)
