"""Env-steps per second of darrms_env, side by side with mpe2's ``simple_spread_v3``.

This machine is noisy, so the two envs are measured in interleaved rounds in
one process and compared by the ratio of medians, never against a fixed
number.
"""

from __future__ import annotations

import math
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import darrms_env

AGENT_COUNTS = (4, 16, 64, 256)
MPE2_AGENTS = 4


def darrms_factory(n_agents: int) -> Callable[[], Any]:
    """A world of ``n_agents - 1`` cooperative agents and one non-cooperative one.

    The arena grows with N to keep density constant. Collisions are only
    counted, and :func:`_reset` puts every goal out of reach, so all N
    agents stay alive for a whole round and the cost measured is N agents'.
    """
    half = 150.0 * math.sqrt(n_agents / 4)
    kwargs = {
        "n_coop": n_agents - 1,
        "n_noncoop": 1,
        "scenario": "random",
        "arena_half_size": half,
        "min_start_goal_distance": half,
        "collision_mode": "count",
        "max_steps": 10**7,
    }
    return lambda: darrms_env.parallel_env(**kwargs)


FAR_M = 5.0e3
"""Goals this far along each agent's heading: unreachable within a measuring round."""


def _reset(env: Any, seed: int) -> None:
    """Reset mpe2 plainly; darrms_env with its scenario's starts and goals pushed out of reach."""
    if not isinstance(env, darrms_env.DarrmsParallelEnv):
        env.reset(seed=seed)
        return
    _, infos = env.reset(seed=seed)
    world = env.world_state
    starts = world["states"]
    heading = np.column_stack([np.cos(starts[:, 3]), np.sin(starts[:, 3])])
    env.reset(seed=seed, options={"starts": starts, "goals": starts[:, :2] + FAR_M * heading})


def mpe2_factory() -> Callable[[], Any] | None:
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    return lambda: simple_spread_v3.parallel_env(N=MPE2_AGENTS, continuous_actions=True, max_cycles=10**7)


def _steps_per_second(env: Any, min_seconds: float, rng: np.random.Generator) -> float:
    """Steps/s of one round: seeded random actions drawn before timing, resets outside it."""
    _reset(env, int(rng.integers(2**31)))
    pool = {a: _actions(env.action_space(a), rng) for a in env.possible_agents}
    steps, elapsed = 0, 0.0
    while elapsed < min_seconds:
        if not env.agents:
            _reset(env, int(rng.integers(2**31)))
        batch = [{a: pool[a][(steps + k) % 16] for a in env.agents} for k in range(50)]
        t0 = time.perf_counter()
        for actions in batch:
            if not env.agents:
                break
            env.step({a: actions[a] for a in env.agents})
            steps += 1
        elapsed += time.perf_counter() - t0
    return steps / elapsed


def _actions(space: Any, rng: np.random.Generator, count: int = 16) -> np.ndarray:
    """``count`` seeded uniform draws inside a Box action space (the space's own sampler is unseeded)."""
    u = rng.uniform(size=(count, *space.shape))
    return (space.low + u * (space.high - space.low)).astype(space.dtype)


def run_throughput(
    agent_counts: tuple[int, ...] = AGENT_COUNTS, rounds: int = 5, seconds_per_round: float = 0.5, seed: int = 0
) -> dict[str, Any]:
    """Median env-steps/s per agent count, and mpe2's, measured in interleaved rounds."""
    rng = np.random.default_rng(seed)
    contenders: dict[str, Callable[[], Any]] = {f"darrms_{n}": darrms_factory(n) for n in agent_counts}
    mpe = mpe2_factory()
    if mpe is not None:
        contenders["mpe2_simple_spread_4"] = mpe
    envs = {name: make() for name, make in contenders.items()}
    samples: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(rounds):
        for name, env in envs.items():
            samples[name].append(_steps_per_second(env, seconds_per_round, rng))
    rows = []
    for n in agent_counts:
        sps = statistics.median(samples[f"darrms_{n}"])
        rows.append({"agents": n, "steps_per_s": sps, "us_per_agent_step": 1e6 / (sps * n)})
    per_agent = [r["us_per_agent_step"] for r in rows]
    result: dict[str, Any] = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {platform.python_version()}".strip(),
        "rounds": rounds,
        "seconds_per_round": seconds_per_round,
        "darrms": rows,
        "per_agent_cost_spread": max(per_agent) / min(per_agent),
    }
    if mpe is not None:
        mpe_sps = statistics.median(samples["mpe2_simple_spread_4"])
        result["mpe2_simple_spread_4_steps_per_s"] = mpe_sps
        four = next((r["steps_per_s"] for r in rows if r["agents"] == 4), None)
        if four is not None:
            result["ratio_vs_mpe2_at_4"] = four / mpe_sps
    return result


def format_table(result: dict[str, Any]) -> str:
    lines = ["| agents | env-steps/s | us per agent-step |", "|---:|---:|---:|"]
    for r in result["darrms"]:
        lines.append(f"| {r['agents']} | {r['steps_per_s']:,.0f} | {r['us_per_agent_step']:.1f} |")
    if "mpe2_simple_spread_4_steps_per_s" in result:
        lines.append(f"| mpe2 simple_spread_v3 (4, continuous) | {result['mpe2_simple_spread_4_steps_per_s']:,.0f} | |")
    if "ratio_vs_mpe2_at_4" in result:
        lines.append(f"\nratio darrms/mpe2 at 4 agents: {result['ratio_vs_mpe2_at_4']:.2f}x")
    else:
        lines.append("\nmpe2 not installed: no ratio (pip install mpe2)")
    lines.append(f"per-agent cost spread 4..256 agents (max/min): {result['per_agent_cost_spread']:.2f}x")
    return "\n".join(lines)
