"""PPO with RLlib on the PettingZoo parallel env: one policy shared by every cooperative agent.

RLlib's new API stack (RLModule, Learner, EnvRunner) with its
``ParallelPettingZooEnv`` wrapper; sampling runs in the driver
(``num_env_runners=0``) so it fits 2 cores. The observation is divided by a
fixed per-feature scale before RLlib sees it, and that scale is folded into the
first layer when the actor (encoder + pi head, a plain Tanh MLP whose first
three outputs are the Gaussian mean) is saved as weights. Run::

    pip install 'darrms-env[rllib]'
    python examples/rllib_ppo.py --seed 0 --minutes 8 --out results/learned/rllib_ppo.npz
"""

from __future__ import annotations

import argparse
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
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from policy_io import act, evaluate, fold_input_scale, input_scale, print_table, save_policy  # noqa: E402

import darrms_env  # noqa: E402

REWARD: dict[str, Any] = {}
"""Reward options passed to the world as overrides (empty: the env's documented defaults)."""
ENV: dict[str, Any] = {"max_steps": 400}
"""Other world settings for training and evaluation: a crossing takes about 300 steps."""

POLICY = "shared"
HIDDEN = [64, 64]


class ScaledPettingZooEnv(ParallelPettingZooEnv):
    """RLlib's wrapper with observations divided by a fixed scale (so the saved MLP needs no normaliser)."""

    def __init__(self, env_config: dict[str, Any]) -> None:
        overrides = dict(env_config)
        self._scale = input_scale(overrides).astype(np.float32)
        super().__init__(darrms_env.parallel_env(**overrides))
        box = next(iter(self.observation_space.values()))
        scaled = gym.spaces.Box(box.low / self._scale, box.high / self._scale, dtype=np.float32)
        self.observation_space = gym.spaces.Dict(dict.fromkeys(self.observation_space, scaled))

    def _scaled(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: o / self._scale for a, o in obs.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return self._scaled(obs), info

    def step(self, action_dict):
        obs, rew, term, trunc, info = super().step(action_dict)
        return self._scaled(obs), rew, term, trunc, info


def exported_layers(module: Any) -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    """The actor path of RLlib's default PPO module (actor encoder, then pi head) as Linear layers."""
    linears = [
        m for part in (module.encoder.actor_encoder, module.pi) for m in part.modules() if isinstance(m, nn.Linear)
    ]
    acts = {type(m) for part in (module.encoder.actor_encoder, module.pi) for m in part.modules()}
    activation = "relu" if nn.ReLU in acts else "tanh"
    return [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy()) for m in linears], activation


def check_export(module: Any, layers: list, activation: str, scale: np.ndarray, overrides: dict, seed: int) -> None:
    """The saved MLP must give the module's own Gaussian mean: fail loudly if RLlib's layout ever differs."""
    env = darrms_env.parallel_env(**overrides)
    obs, _ = env.reset(seed=seed)
    raw = np.stack([obs[a] for a in env.agents])
    with torch.no_grad():
        inputs = module.forward_inference({"obs": torch.as_tensor(raw / scale, dtype=torch.float32)})
    want = np.clip(inputs["action_dist_inputs"][:, : darrms_env.ACTION_DIM].numpy(), -1.0, 1.0)
    got = act(fold_input_scale(layers, scale), activation, raw)
    if not np.allclose(got, want, atol=1e-4):
        raise RuntimeError(f"exported actor differs from RLlib's module by {np.abs(got - want).max():.3g}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--minutes", type=float, default=8.0, help="training wall-time budget")
    p.add_argument("--frames", type=int, default=None, help="training budget in env steps (overrides --minutes)")
    p.add_argument("--batch", type=int, default=4000, help="env steps per PPO iteration")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--out", default="results/learned/rllib_ppo.npz")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    overrides = {**ENV, **REWARD}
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
    check_export(module, layers, activation, scale, overrides, args.seed)
    meta = {"algo": "ppo", "stack": "rllib", "seed": args.seed, "env_steps": steps, "overrides": overrides}
    path = save_policy(args.out, fold_input_scale(layers, scale), activation, meta)
    algo.stop()
    ray.shutdown()
    print(f"saved {path} after {steps} env steps ({len(agents)} agents) in {train_s:.0f} s", flush=True)
    print_table(evaluate(path, overrides, episodes=args.eval_episodes), "RLlib PPO")
    return 0


if __name__ == "__main__":
    sys.exit(main())
