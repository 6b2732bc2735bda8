"""Planner latency: one follower solve per backend, and one order-of-play decision.

Bars (DESIGN.md §7): a warm follower solve (20 knots) <= 5 ms median; an
order-of-play decision for 3 followers <= 60 ms median. Timings are wall
clock (``time.perf_counter``) around the planner calls, after a warm-up call
that builds every solver; everything else in the result is deterministic for
a seed. The CLI calls :func:`run_planner_latency` and :func:`format_table`.

The cases are the seeded crossings of :mod:`benchmarks.cases` (4 s plans, as
the DARRMS policy runs the planner). A "warm" solve is the replanning one:
solve, advance one replanning period (1 s = 5 knots of 0.2 s), perturb the
state, and solve again from the shifted plan against the advanced obstacles.
Solves and fallbacks are read from the planner's one counter, its
``accounting``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.cases import PLANNER, POLICY, REPLAN_KNOTS, advance, crossing_case, one_period_later, single_cases
from darrms_env import DarrmsConfig
from darrms_env.checks import integer
from policies.base import ComputeAccounting
from policies.planning import (
    BACKENDS,
    FollowerPlanner,
    OrderCache,
    branch_and_bound_order,
    choose_order,
    exhaustive_order,
    shift_plan,
    solver_cache,
)

MIN_GAIN = POLICY.reorder_min_gain
SPEEDUP_OBSTACLES = (0, 2, 7)
"""Obstacle counts of the compiled-against-interpreted rows: a lone solve, the paper's, a dense set's."""
BARS_MS = {"single_solve_median": 5.0, "decision_3_followers_median": 60.0}


# --------------------------------------------------------------------------
# measurements
# --------------------------------------------------------------------------
def _summary(times_s: list[float]) -> dict[str, float]:
    ms = np.asarray(times_s) * 1e3
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "n": len(ms)}


def measure_single_solves(backend: str, n_obstacles: int, repeats: int, seed: int, jit: bool = True) -> dict[str, Any]:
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
        "fallbacks": planner.accounting.fallbacks,
    }


def measure_compiled_speedup(n_obstacles: int, repeats: int, seed: int) -> dict[str, Any] | None:
    """The default solver compiled to C against CasADi's interpreter, on the same problems, side by side.

    Each case is solved cold by both (:func:`_side_by_side`); ``identical``
    counts the cases whose plans agree bit for bit. ``None`` where no compiled
    solver can be built.
    """
    if not solver_cache.enabled():
        return None
    planners = {jit: FollowerPlanner(DarrmsConfig(), PLANNER.replace(jit=jit)) for jit in (True, False)}
    for planner in planners.values():
        planner.warm_up()
    if not planners[True].compiled:
        return None
    cases = single_cases(np.random.default_rng(seed), repeats + 1, n_obstacles)
    ways = {
        name: (lambda case, pl=planners[jit]: pl.solve(*case))
        for name, jit in (("compiled", True), ("interpreted", False))
    }
    return _side_by_side(n_obstacles, cases, ways, lambda a, b: bool(np.array_equal(a.states, b.states)))


def measure_buffered_calls(n_obstacles: int, repeats: int, seed: int) -> dict[str, Any]:
    """A solve's CasADi calls (seeds, one cost, the solver) on numpy buffers against CasADi's ordinary call.

    The same problems both ways (:func:`_side_by_side`); ``identical`` counts
    the cases whose seeds, cost, solution and iterations agree bit for bit.
    """
    planner = FollowerPlanner(DarrmsConfig(), PLANNER)
    planner.shape(n_obstacles)  # built (or loaded) before any timing
    cases = [planner.problem(*c) for c in single_cases(np.random.default_rng(seed), repeats + 1, n_obstacles)]
    ways = {name: (lambda inst, b=name == "buffered": _solve_calls(inst, b)) for name in ("buffered", "ordinary")}
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # noqa: E731
    return _side_by_side(n_obstacles, cases, ways, same)


def _side_by_side(
    n_obstacles: int, cases: list[Any], ways: dict[str, Callable[[Any], Any]], same: Callable[[Any, Any], bool]
) -> dict[str, Any]:
    """Every case run both ``ways``, in alternating order (the machine's speed drifts), the first untimed:
    each way's median ms, the ratio of their total times (first way over second), and the cases that agree."""
    names = list(ways)
    times: dict[str, list[float]] = {name: [] for name in names}
    identical = 0
    for i, case in enumerate(cases):
        got = {}
        for name in names if i % 2 else names[::-1]:
            t0 = time.perf_counter()
            got[name] = ways[name](case)
            if i:
                times[name].append(time.perf_counter() - t0)
        if i:
            identical += same(*(got[name] for name in names))
    first, second = names
    return {
        "n_obstacles": n_obstacles,
        f"{first}_median_ms": float(np.median(times[first]) * 1e3),
        f"{second}_median_ms": float(np.median(times[second]) * 1e3),
        "cpu_ratio": float(np.sum(times[first]) / np.sum(times[second])),
        "identical": identical,
        "n": len(cases) - 1,
    }


def _solve_calls(inst: Any, buffered: bool) -> tuple[np.ndarray, ...]:
    """The CasADi calls of one solve from the cheapest seed: seeds and costs, that seed's cost, the solution."""
    sh, c = inst.shape, inst.shape.problem
    bounds = {"lbx": sh.lbx, "ubx": sh.ubx, "lbg": c.lbg, "ubg": c.ubg}
    if buffered:
        seeds = c.run_seeds(p=inst.p)
        costs, guesses = seeds["J"], seeds["W"].reshape(-1, seeds["J"].size, order="F")
        guess = guesses[:, int(np.argmin(costs))]
        cost = c.run_cost(w=guess, p=inst.p)["J"]
        sol = c.run_solver(x0=guess, p=inst.p, **bounds)
        return guesses, costs, cost, sol["x"], sol["f"], np.array([c.run_solver.stats()["iter_count"]])
    w, j = c.seed_fn(inst.p)
    guesses, costs = np.asarray(w), np.asarray(j).ravel()
    guess = guesses[:, int(np.argmin(costs))]
    cost = np.asarray(c.cost_fn(guess, inst.p)).ravel()
    sol = c.solver(x0=guess, p=inst.p, **bounds)
    x, f = np.asarray(sol["x"]).ravel(), np.asarray(sol["f"]).ravel()
    return guesses, costs, cost, x, f, np.array([c.solver.stats()["iter_count"]])


def measure_decisions(n_followers: int, repeats: int, seed: int, jit: bool = True) -> dict[str, Any]:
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
            planner.accounting = ComputeAccounting()
            t0 = time.perf_counter()
            result = run(followers, leader)
            elapsed = time.perf_counter() - t0
            if i == 0:
                continue
            times.append(elapsed)
            solves.append(planner.accounting.solves)
            fallbacks += result.fallbacks
            best.setdefault(name, []).append(result.total_cost)
        out[name] = _summary(times) | {"mean_solves": float(np.mean(solves)), "fallbacks": fallbacks}
    ref = np.asarray(best["exhaustive"])
    for name in ("branch_and_bound", "branch_and_bound_sibling"):
        gap = (np.asarray(best[name]) - ref) / np.abs(ref)
        out[name]["max_rel_gap_to_exhaustive"] = float(gap.max())
    return out


REDECISIONS = {
    # name: (followers before, followers after, leader before, leader after)
    "joins (2 -> 3 followers)": ((0, 1), (0, 1, 2), True, True),
    "leaves (4 -> 3 followers)": ((0, 1, 2, 3), (0, 1, 2), True, True),
    "leader appears (3 followers)": ((0, 1, 2), (0, 1, 2), False, True),
}
"""One-member changes of a standing set; the bar (DESIGN §7): at most two solves per follower after it."""


def measure_redecisions(repeats: int, seed: int, jit: bool = True) -> list[dict[str, Any]]:
    """Re-decision of a standing set one replanning period after a one-member change (the cached order is the incumbent)."""
    planner = FollowerPlanner(DarrmsConfig(), PLANNER.replace(jit=jit))
    planner.warm_up()
    rng = np.random.default_rng(seed)
    cases = [crossing_case(rng, 4) for _ in range(repeats + 1)]
    out = []
    for name, (before, after, lead_before, lead_after) in REDECISIONS.items():
        times, solves, methods = [], [], []
        for i, (followers, leader) in enumerate(cases):
            cache = OrderCache()
            lead0, ctx0 = (leader, (-1,)) if lead_before else (None, ())
            first = choose_order(planner, [followers[j] for j in before], lead0, cache=cache, context=ctx0)
            plans = {before[k]: plan for k, plan in first.plans.items()}
            later, warm, lead = one_period_later(followers, plans, leader)
            specs = [later[j] for j in after]
            warm_after = {k: warm[j] for k, j in enumerate(after) if j in warm}
            planner.accounting = ComputeAccounting()
            t0 = time.perf_counter()
            lead1, ctx1 = (lead, (-1,)) if lead_after else (None, ())
            result = choose_order(
                planner,
                specs,
                lead1,
                warm=warm_after,
                cache=cache,
                context=ctx1,
                min_gain=MIN_GAIN,
                standing=warm_after,  # the standing plans, kept where they still clear (as the policy does)
                keep_tolerance_m=POLICY.keep_tolerance_m,
            )
            elapsed = time.perf_counter() - t0
            if i == 0:
                continue
            times.append(elapsed)
            solves.append(planner.accounting.solves)
            methods.append(result.method)
        methods_seen = {m: methods.count(m) for m in sorted(set(methods))}
        out.append(
            {
                "change": name,
                "followers": len(after),
                "mean_solves": float(np.mean(solves)),
                "max_solves": int(max(solves)),
                "methods": methods_seen,
            }
            | _summary(times)
        )
    return out


def run_planner_latency(
    repeats: int = 30,
    seed: int = 0,
    backends: tuple[str, ...] = BACKENDS,
    follower_counts: tuple[int, ...] = (1, 2, 3, 4),
    obstacle_counts: tuple[int, ...] = (0, 1, 2),
    jit: bool = True,
) -> dict[str, Any]:
    """Every planner latency figure, as a JSON-ready dict.

    ``repeats`` cases per configuration (plus one untimed warm-up case);
    ``jit`` runs the solvers compiled to C, as the policies do, where a C
    compiler is found (:mod:`policies.planning.solver_cache`); ``"jit"`` in
    the result says whether they were.
    """
    repeats = integer("repeats", repeats, 1)
    single = [measure_single_solves(b, m, repeats, seed, jit) for b in backends for m in obstacle_counts]
    decisions = [measure_decisions(n, repeats, seed, jit) for n in follower_counts]
    redecisions = measure_redecisions(repeats, seed, jit)
    speedup = [r for r in (measure_compiled_speedup(m, repeats, seed) for m in SPEEDUP_OBSTACLES) if r is not None]
    buffered = [measure_buffered_calls(m, repeats, seed) for m in SPEEDUP_OBSTACLES]
    default = PLANNER
    result: dict[str, Any] = {
        "repeats": repeats,
        "seed": seed,
        "jit": jit and solver_cache.enabled(),
        "planner": {"n_knots": default.n_knots, "knot_dt_s": default.knot_dt_s, "default_backend": default.backend},
        "bars_ms": BARS_MS,
        "single_solve": single,
        "decision": decisions,
        "redecision": redecisions,
        "compiled_vs_interpreted": speedup,
        "buffered_vs_ordinary": buffered,
    }
    result["bars_met"] = _bars_met(result)
    return result


def _bars_met(result: dict[str, Any]) -> dict[str, bool]:
    backend = result["planner"]["default_backend"]
    warm = [s["warm"]["median_ms"] for s in result["single_solve"] if s["backend"] == backend]
    three = [d["choose_order"]["median_ms"] for d in result["decision"] if d["n_followers"] == 3]
    met = {}
    redecisions = result.get("redecision", [])
    if redecisions:
        met["redecision_two_solves_per_follower"] = all(r["mean_solves"] <= 2 * r["followers"] for r in redecisions)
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
        "Re-decision after a one-member change, one replanning period later (bar: <= 2 solves per follower)",
        "",
        "| change | followers | mean solves | max solves | median ms | p95 ms | methods |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result.get("redecision", []):
        methods = ", ".join(f"{m}: {n}" for m, n in r["methods"].items())
        lines.append(
            f"| {r['change']} | {r['followers']} | {r['mean_solves']:.1f} | {r['max_solves']} | "
            f"{r['median_ms']:.1f} | {r['p95_ms']:.1f} | {methods} |"
        )
    if result.get("compiled_vs_interpreted"):
        lines += [
            "",
            "The solver compiled to C against the interpreter, same cold solves side by side",
            "",
            "| obstacles | compiled median ms | interpreted median ms | time ratio | identical plans |",
            "|---|---|---|---|---|",
        ]
        for r in result["compiled_vs_interpreted"]:
            lines.append(
                f"| {r['n_obstacles']} | {r['compiled_median_ms']:.2f} | {r['interpreted_median_ms']:.2f} | "
                f"{r['cpu_ratio']:.3f} | {r['identical']}/{r['n']} |"
            )
    if result.get("buffered_vs_ordinary"):
        lines += [
            "",
            "A solve's CasADi calls (seeds, a cost, the solver) on numpy buffers against the ordinary call, side by side",
            "",
            "| obstacles | buffered median ms | ordinary median ms | time ratio | identical results |",
            "|---|---|---|---|---|",
        ]
        for r in result["buffered_vs_ordinary"]:
            lines.append(
                f"| {r['n_obstacles']} | {r['buffered_median_ms']:.2f} | {r['ordinary_median_ms']:.2f} | "
                f"{r['cpu_ratio']:.3f} | {r['identical']}/{r['n']} |"
            )
    lines += [
        "",
        "Bars: "
        + ", ".join(
            f"{k} <= {v} ms: {'met' if result['bars_met'].get(k) else 'MISSED'}" for k, v in result["bars_ms"].items()
        ),
    ]
    return "\n".join(lines)
