"""Per-step team-decision CPU: every ``policy.act`` timed, for the real-time bar (DESIGN §4b, §7).

The episode record holds CPU per agent-second; this script keeps each step's
CPU (``time.process_time`` around one ``act``) and solves, so the p99 of one
team decision can be read against ``dt``. Usage::

    python -m benchmarks.decision_cpu --scenarios 20 --set n_coop=16 --set n_noncoop=2 --workers 2

Timings are CPU seconds on this machine; the solves and the accounting are deterministic.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

import darrms_env
from benchmarks.tasks import EpisodeTask, load_policy, make_tasks


def time_episode(task: EpisodeTask) -> dict[str, Any]:
    """One episode: the CPU seconds and solves of every ``act``, and the final accounting."""
    env = darrms_env.parallel_env(**task.env_overrides)
    policy = load_policy(task.policy, task.policy_overrides)
    policy.reset(env.config, task.seed)
    obs, infos = env.reset(seed=task.seed)
    cpu, solves = [], []
    while env.agents:
        living = list(env.agents)
        before = policy.accounting.solves
        t0 = time.process_time()
        actions = policy.act({a: obs[a] for a in living}, {a: infos[a] for a in living})
        cpu.append(time.process_time() - t0)
        solves.append(policy.accounting.solves - before)
        obs, _r, _te, _tr, infos = env.step(actions)
    env.close()
    return {"policy": task.policy, "cpu_s": cpu, "solves": solves, "accounting": policy.accounting.as_dict()}


def summarise(results: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out = {}
    for name in dict.fromkeys(r["policy"] for r in results):
        mine = [r for r in results if r["policy"] == name]
        ms = np.concatenate([r["cpu_s"] for r in mine]) * 1e3
        solves = np.concatenate([r["solves"] for r in mine])
        acct = {k: float(np.mean([r["accounting"][k] for r in mine])) for k in mine[0]["accounting"]}
        out[name] = {
            "steps": int(ms.size),
            "decision_ms_p50": float(np.percentile(ms, 50)),
            "decision_ms_p99": float(np.percentile(ms, 99)),
            "decision_ms_max": float(ms.max()),
            "solves_per_step_p99": float(np.percentile(solves, 99)),
            "solves_per_step_max": int(solves.max()),
            **{f"mean_{k}": v for k, v in acct.items()},
        }
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=10)
    parser.add_argument("--policies", default="fixed,darrms")
    parser.add_argument("--set", action="append", default=[], help="world field=value (e.g. n_coop=16)")
    parser.add_argument("--policy-set", action="append", default=[], help="policy.NAME=VALUE")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    env = {k: json.loads(v) if v[:1].isdigit() or v[:1] in "-[{" else v for k, v in (s.split("=", 1) for s in args.set)}
    sections: dict[str, dict[str, Any]] = {}
    for item in args.policy_set:
        key, value = item.split("=", 1)
        section, name = key.split(".", 1)
        sections.setdefault(section, {})[name] = json.loads(value)
    tasks = make_tasks(args.policies.split(","), args.scenarios, env_overrides=env, policy_overrides=sections)
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(time_episode, tasks))
    print(json.dumps(summarise(results), indent=1))


if __name__ == "__main__":
    main()
