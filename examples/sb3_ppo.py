"""PPO (Stable-Baselines3) with one policy shared by the team, trained so that the radius grows with risk.

Run: ``pip install -e ".[sb3]" && python examples/sb3_ppo.py --seed 0``. It
trains on :class:`darrms_env.sb3.DarrmsVecEnv` (the batched core:
``--worlds`` worlds x 3 agents as sub-envs of one VecEnv), saves the actor as
weights only (:mod:`policies.learned`) and prints the paired comparison with
the fixed radius and scripted DARRMS that ``darrms-bench run --policies
fixed,darrms,learned:PATH`` gives. The budget is agent-steps, not wall time,
so one seed gives one policy on any machine.

``REWARD`` adds ``threat_penalty`` (README, "Training"): each step, every
sensed agent on a conflict course (from the true state) that lies outside the
radius costs, so attending pays exactly when it matters. With the default
reward (``--reward '{}'``) the attention cost is the radius's only signal and
the radius shrinks.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training import LEARNABLE_REWARD, input_scale, json_object, parse, parser, positive, report  # noqa: E402

REWARD: dict[str, Any] = LEARNABLE_REWARD
"""Reward options passed to the world as overrides (``{}``: the env's documented defaults)."""


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__, "results/learned/sb3_ppo.npz")
    p.add_argument("--timesteps", type=positive(int), default=4_000_000, help="training budget in agent-steps")
    p.add_argument("--worlds", type=positive(int), default=16, help="worlds stepped together (x 3 agents)")
    p.add_argument("--reward", type=json_object, default=REWARD, help="world overrides to train with, as JSON")
    args = parse(p, argv)

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    from darrms_env.sb3 import DarrmsVecEnv
    from policies.learned import export_sb3_ppo

    class Scaled(VecEnvWrapper):
        """The observation times a fixed per-feature scale, saved with the weights as ``obs_scale``."""

        def __init__(self, venv: Any, scale: np.ndarray) -> None:
            super().__init__(venv)
            self.scale = scale.astype(np.float32)

        def reset(self) -> np.ndarray:
            return self.venv.reset() * self.scale

        def step_wait(self) -> tuple[Any, ...]:
            obs, rewards, dones, infos = self.venv.step_wait()
            for info in infos:
                if "terminal_observation" in info:
                    info["terminal_observation"] = info["terminal_observation"] * self.scale
            return obs * self.scale, rewards, dones, infos

    torch.set_num_threads(args.threads)
    scale = input_scale(args.reward)
    venv = VecNormalize(Scaled(DarrmsVecEnv(num_worlds=args.worlds, **args.reward), scale), norm_obs=False)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=2048, n_epochs=5, ent_coef=0.005, seed=args.seed)
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    train_s = time.perf_counter() - start
    path = export_sb3_ppo(
        model,
        args.out,
        args.reward,
        obs_scale=scale,
        trained_by="examples/sb3_ppo.py (SB3 PPO)",
        seed=args.seed,
        timesteps=model.num_timesteps,
    )
    print(f"saved {path} after {model.num_timesteps} agent-steps in {train_s:.0f} s", flush=True)
    report(path, args.reward, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
