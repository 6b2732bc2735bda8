"""PPO with RLlib on the PettingZoo parallel env: one policy shared by every cooperative agent.

RLlib's new API stack (RLModule, Learner, EnvRunner) with its
``ParallelPettingZooEnv`` wrapper; sampling runs in the driver
(``num_env_runners=0``) so it fits 2 cores. The observation is divided by a
fixed per-feature scale before RLlib sees it; the actor (actor encoder + pi
head, a plain Tanh MLP whose first three outputs are the Gaussian mean) is
saved as weights with that scale. Run::

    pip install 'darrms-env[rllib]'
    python examples/rllib_ppo.py --seed 0 --minutes 7 --out results/learned/rllib_ppo.npz
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import ray
import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME
from ray.tune.registry import register_env

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training import (  # noqa: E402
    LEARNABLE_REWARD,
    budget_flags,
    check_export,
    input_scale,
    parse,
    parser,
    positive,
    report,
    save_actor,
)

import darrms_env  # noqa: E402
from policies.learned import layers_from_torch, load_mlp  # noqa: E402

REWARD: dict[str, Any] = LEARNABLE_REWARD
"""Reward options passed to the world as overrides (empty: the env's documented defaults)."""
ENV: dict[str, Any] = {"max_steps": 400}
"""Other world settings for training and evaluation: a crossing takes about 300 steps."""

POLICY = "shared"
HIDDEN = [64, 64]


class ScaledPettingZooEnv(ParallelPettingZooEnv):
    """RLlib's wrapper with observations multiplied by a fixed scale (saved as the file's ``obs_scale``)."""

    def __init__(self, env_config: dict[str, Any]) -> None:
        overrides = dict(env_config)
        self._scale = input_scale(overrides).astype(np.float32)
        super().__init__(darrms_env.parallel_env(**overrides))
        box = next(iter(self.observation_space.values()))
        scaled = gym.spaces.Box(box.low * self._scale, box.high * self._scale, dtype=np.float32)
        self.observation_space = gym.spaces.Dict(dict.fromkeys(self.observation_space, scaled))

    def _scaled(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: o * self._scale for a, o in obs.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return self._scaled(obs), info

    def step(self, action_dict):
        obs, rew, term, trunc, info = super().step(action_dict)
        return self._scaled(obs), rew, term, trunc, info


def exported_layers(module: Any) -> tuple[list[tuple[np.ndarray, np.ndarray]], str | None]:
    """The actor path of RLlib's default PPO module: its actor encoder, then the pi head."""
    hidden, activation = layers_from_torch(module.encoder.actor_encoder, hidden=True)
    head, _ = layers_from_torch(module.pi)
    return hidden + head, activation


def module_mean(module: Any, obs: np.ndarray) -> np.ndarray:
    """The module's own Gaussian mean for scaled observations (the first half of its distribution inputs)."""
    with torch.no_grad():
        out = module.forward_inference({"obs": torch.as_tensor(obs, dtype=torch.float32)})
    return out["action_dist_inputs"][:, : darrms_env.ACTION_DIM].numpy()


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__, "results/learned/rllib_ppo.npz")
    budget_flags(p, "env steps")
    p.add_argument("--batch", type=positive(int), default=4000, help="env steps per PPO iteration")
    overrides = {**ENV, **REWARD}
    args = parse(p, argv, overrides)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    batch = args.batch if args.frames is None else max(200, min(args.batch, args.frames))
    register_env("darrms", ScaledPettingZooEnv)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    agents = darrms_env.parallel_env(**overrides).possible_agents
    config = (
        PPOConfig()
        .environment("darrms", env_config=overrides)
        .framework("torch")
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1, rollout_fragment_length="auto")
        .learners(num_learners=0)
        .multi_agent(policies={POLICY}, policy_mapping_fn=lambda agent_id, *a, **k: POLICY)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    POLICY: RLModuleSpec(
                        model_config={"fcnet_hiddens": HIDDEN, "fcnet_activation": "tanh", "vf_share_layers": False}
                    )
                }
            )
        )
        .training(
            train_batch_size_per_learner=batch,
            minibatch_size=max(50, batch // 8),
            num_epochs=5,
            lr=3e-4,
            gamma=0.99,
            lambda_=0.95,
            entropy_coeff=1e-3,
        )
        .debugging(seed=args.seed)
    )
    algo = config.build_algo()
    start, steps, i = time.perf_counter(), 0, 0
    while True:
        result = algo.train()
        runner = result.get(ENV_RUNNER_RESULTS, {})
        steps = int(runner.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, steps))
        ret = runner.get("episode_return_mean", float("nan"))
        elapsed = time.perf_counter() - start
        print(f"iter {i:3d}  env steps {steps:7d}  episode return (team) {ret:+8.2f}  {elapsed:5.0f} s", flush=True)
        i += 1
        done = steps >= args.frames if args.frames is not None else elapsed > 60.0 * args.minutes
        if done:
            break
    train_s = time.perf_counter() - start
    module = algo.get_module(POLICY)
    layers, activation = exported_layers(module)
    scale = input_scale(overrides)
    path = save_actor(
        args.out, layers, activation or "tanh", scale, overrides,
        trained_by=f"examples/rllib_ppo.py (RLlib {ray.__version__} PPO)", seed=args.seed, env_steps=steps,
    )  # fmt: skip
    single = darrms_env.parallel_env(**overrides)
    obs, _ = single.reset(seed=args.seed)
    raw = np.stack([obs[a] for a in single.agents])
    check_export(load_mlp(path), raw, module_mean(module, raw * scale))
    algo.stop()
    ray.shutdown()
    print(f"saved {path} after {steps} env steps ({len(agents)} agents) in {train_s:.0f} s", flush=True)
    report(path, overrides, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
