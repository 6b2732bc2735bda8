"""Env-steps per second of darrms_env, side by side with mpe2's ``simple_spread`` and VMAS.

This machine is noisy, so the envs are measured in interleaved rounds in one
process and compared by the ratio of medians, never against a fixed number.
``batch`` sizes add the batched core (``B`` worlds of 4 acting agents) beside
VMAS ``navigation`` (4 agents, CPU) when vmas is installed.

    darrms-bench throughput --batch 1,64,1024 --collector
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
from darrms_env import compiled

AGENT_COUNTS = (4, 16, 64, 256)
MPE2_AGENTS = 4


def darrms_kwargs(n_agents: int) -> dict[str, Any]:
    """A world of ``n_agents - 1`` cooperative agents and one non-cooperative one.

    The arena grows with N to keep density constant. Collisions are only
    counted, and :func:`_reset` puts every goal out of reach, so all N
    agents stay alive for a whole round and the cost measured is N agents'.
    """
    half = 150.0 * math.sqrt(n_agents / 4)
    return {
        "n_coop": n_agents - 1,
        "n_noncoop": 1,
        "scenario": "random",
        "arena_half_size": half,
        "density_reference_agents": None,  # the arena above already grows with N
        "min_start_goal_distance": half,
        "collision_mode": "count",
        "max_steps": 10**7,
    }


def darrms_factory(n_agents: int) -> Callable[[], Any]:
    kwargs = darrms_kwargs(n_agents)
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


MPE2_VERSIONS = ("simple_spread_v4", "simple_spread_v3")
"""mpe2 1.2 renamed ``simple_spread_v3`` to ``v4``: the first one that imports is measured."""


def mpe2_module() -> Any | None:
    import importlib

    for name in MPE2_VERSIONS:
        try:
            return importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    return None


def mpe2_factory() -> Callable[[], Any] | None:
    module = mpe2_module()
    if module is None:
        return None
    return lambda: module.parallel_env(N=MPE2_AGENTS, continuous_actions=True, max_cycles=10**7)


BATCH_SIZES = (1, 64, 1024)
BATCH_AGENTS = 4


class _BatchedDarrms:
    """``B`` worlds of the core with 4 acting agents (3 cooperative, 1 external): VMAS navigation's shape.

    A step is what a batched learner gets: :meth:`BatchedCore.step` and the
    dense observation, reward and done arrays (no infos).
    """

    def __init__(self, batch: int) -> None:
        from darrms_env.core import BatchedCore

        cfg = darrms_env.make_config(**{**darrms_kwargs(BATCH_AGENTS), "noncoop_behavior": "external"})
        self.core = BatchedCore(cfg, batch)
        self.batch = batch

    def round(self, min_seconds: float, rng: np.random.Generator) -> float:
        core = self.core
        worlds = np.arange(self.batch)
        core.reset(worlds, [int(s) for s in rng.integers(2**31, size=self.batch)])
        # Unreachable goals, as for the single env: every agent stays for the whole round.
        heading = np.stack([np.cos(core.states[..., 3]), np.sin(core.states[..., 3])], axis=-1)
        core.goals[:] = core.states[..., :2] + FAR_M * heading
        pool = rng.uniform(-1, 1, (8, self.batch, core.n_acting, 3))
        steps, elapsed = 0, 0.0
        while elapsed < min_seconds:
            t0 = time.perf_counter()
            for k in range(10):
                core.dense(core.step(pool[k % 8]), infos=False)
            elapsed += time.perf_counter() - t0
            steps += 10
        return steps * self.batch / elapsed


class _Vmas:
    """VMAS ``navigation``, ``B`` worlds of 4 agents on the CPU, continuous actions."""

    def __init__(self, batch: int) -> None:
        import torch
        import vmas

        torch.set_num_threads(1)
        self.torch = torch
        self.env = vmas.make_env(
            "navigation", num_envs=batch, device="cpu", continuous_actions=True, n_agents=4, seed=0
        )
        self.batch = batch

    def round(self, min_seconds: float, rng: np.random.Generator) -> float:
        torch, env = self.torch, self.env
        env.reset()
        shape = (8, len(env.agents), self.batch, env.get_agent_action_size(env.agents[0]))
        pool = torch.as_tensor(rng.uniform(-1, 1, shape), dtype=torch.float32)
        steps, elapsed = 0, 0.0
        while elapsed < min_seconds:
            t0 = time.perf_counter()
            for k in range(10):
                env.step(list(pool[k % 8]))
            elapsed += time.perf_counter() - t0
            steps += 10
        return steps * self.batch / elapsed


def _vmas_available() -> bool:
    try:
        import vmas  # noqa: F401
    except ImportError:
        return False
    return True


def run_batched(
    batch_sizes: tuple[int, ...] = BATCH_SIZES, rounds: int = 5, seconds_per_round: float = 0.5, seed: int = 0
) -> dict[str, Any]:
    """Median env-steps/s of the batched core and of VMAS navigation per batch size, interleaved."""
    rng = np.random.default_rng(seed)
    contenders: dict[str, Any] = {}
    warmup: dict[str, float] = {}
    vmas = _vmas_available()
    for b in batch_sizes:
        contenders[f"darrms_B{b}"] = _BatchedDarrms(b)
        if vmas:
            contenders[f"vmas_B{b}"] = _Vmas(b)
    for name, c in contenders.items():  # warm-up outside the measured rounds (allocators, torch)
        t0 = time.perf_counter()
        c.round(0.05, rng)
        warmup[name] = time.perf_counter() - t0
    samples: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(rounds):
        for name, c in contenders.items():
            samples[name].append(c.round(seconds_per_round, rng))
    rows = []
    for b in batch_sizes:
        row: dict[str, Any] = {
            "batch": b,
            "agents": BATCH_AGENTS,
            "darrms_env_steps_per_s": statistics.median(samples[f"darrms_B{b}"]),
        }
        if vmas:
            row["vmas_env_steps_per_s"] = statistics.median(samples[f"vmas_B{b}"])
            row["ratio_vs_vmas"] = row["darrms_env_steps_per_s"] / row["vmas_env_steps_per_s"]
        rows.append(row)
    return {"rows": rows, "vmas_installed": vmas, "warmup_s": warmup, "jit": compiled.description()}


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
    agent_counts: tuple[int, ...] = AGENT_COUNTS,
    rounds: int = 5,
    seconds_per_round: float = 0.5,
    seed: int = 0,
    batch_sizes: tuple[int, ...] = (),
) -> dict[str, Any]:
    """Median env-steps/s per agent count, and mpe2's, measured in interleaved rounds; then ``batch_sizes``."""
    rng = np.random.default_rng(seed)
    contenders: dict[str, Callable[[], Any]] = {f"darrms_{n}": darrms_factory(n) for n in agent_counts}
    mpe = mpe2_factory()
    if mpe is not None:
        contenders["mpe2_simple_spread_4"] = mpe
    envs = {name: make() for name, make in contenders.items()}
    warmup: dict[str, float] = {}
    for name, env in envs.items():  # compiled kernels load (or compile) here, outside the measured rounds
        t0 = time.perf_counter()
        _steps_per_second(env, 0.05, rng)
        warmup[name] = time.perf_counter() - t0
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
        "jit": compiled.description(),
        "warmup_s": warmup,
    }
    if mpe is not None:
        mpe_sps = statistics.median(samples["mpe2_simple_spread_4"])
        result["mpe2_simple_spread_4_steps_per_s"] = mpe_sps
        four = next((r["steps_per_s"] for r in rows if r["agents"] == 4), None)
        if four is not None:
            result["ratio_vs_mpe2_at_4"] = four / mpe_sps
        result["mpe2_env"] = mpe2_module().__name__
    if batch_sizes:
        result["batched"] = run_batched(batch_sizes, rounds, seconds_per_round, seed)
    return result


def format_table(result: dict[str, Any]) -> str:
    lines = ["| agents | env-steps/s | us per agent-step |", "|---:|---:|---:|"]
    for r in result["darrms"]:
        lines.append(f"| {r['agents']} | {r['steps_per_s']:,.0f} | {r['us_per_agent_step']:.1f} |")
    if "mpe2_simple_spread_4_steps_per_s" in result:
        name = result["mpe2_env"].rsplit(".", 1)[-1]
        lines.append(f"| mpe2 {name} (4, continuous) | {result['mpe2_simple_spread_4_steps_per_s']:,.0f} | |")
    if "ratio_vs_mpe2_at_4" in result:
        lines.append(f"\nratio darrms/mpe2 at 4 agents: {result['ratio_vs_mpe2_at_4']:.2f}x")
    elif "mpe2_simple_spread_4_steps_per_s" in result:
        lines.append("\nno ratio: --agents has no 4, the size mpe2's simple_spread is measured at")
    else:
        lines.append("\nmpe2 not installed: no ratio (pip install mpe2)")
    counts = [r["agents"] for r in result["darrms"]]
    spread = result["per_agent_cost_spread"]
    lines.append(f"per-agent cost spread {min(counts)}..{max(counts)} agents (max/min): {spread:.2f}x")
    if "jit" in result:
        slowest = max(result["warmup_s"].items(), key=lambda kv: kv[1])
        lines.append(
            f"kernels: {result['jit']}; warm-up outside the measured rounds, longest {slowest[1]:.2f} s ({slowest[0]})"
        )
    if "batched" in result:
        lines.append("\n| worlds B (4 agents) | darrms env-steps/s | VMAS navigation env-steps/s | ratio |")
        lines.append("|---:|---:|---:|---:|")
        for r in result["batched"]["rows"]:
            vm = r.get("vmas_env_steps_per_s")
            vms = f"{vm:,.0f}" if vm else "vmas not installed"
            ratio = f"{r['ratio_vs_vmas']:.2f}x" if vm else ""
            lines.append(f"| {r['batch']} | {r['darrms_env_steps_per_s']:,.0f} | {vms} | {ratio} |")
    return "\n".join(lines)


def collector_rates(n_worlds: int = 256, frames_per_world: int = 20, batches: int = 4) -> dict[str, float]:
    """env-steps/s of a TorchRL ``Collector`` on the native batched env against the ``PettingZooWrapper`` path.

    Same world (3 + 1 agents, 200-step episodes), no policy (random actions
    from the spec), one torch thread; the first batch warms up and is not
    counted. Needs the ``torchrl`` extra.
    """
    import torch
    from torchrl.collectors import Collector
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from darrms_env.torchrl_env import DarrmsTorchEnv

    torch.set_num_threads(1)
    kwargs = {"n_coop": 3, "n_noncoop": 1, "max_steps": 200}

    def rate(env: Any, frames: int) -> float:
        collector = Collector(env, None, frames_per_batch=frames, total_frames=frames * batches)
        it = iter(collector)
        next(it)
        t0, n = time.perf_counter(), 0
        for batch in it:
            n += batch.numel()
        elapsed = time.perf_counter() - t0
        collector.shutdown()
        return n / elapsed

    coop = [f"coop_{i}" for i in range(kwargs["n_coop"])]
    wrapped = PettingZooWrapper(darrms_env.parallel_env(**kwargs), use_mask=True, group_map={"coop": coop})
    pz = rate(wrapped, 200)
    native = rate(DarrmsTorchEnv(num_envs=n_worlds, **kwargs), n_worlds * frames_per_world)
    return {
        "pettingzoo_wrapper_env_steps_per_s": pz,
        f"native_b{n_worlds}_env_steps_per_s": native,
        "ratio": native / pz,
    }
