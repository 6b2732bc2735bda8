"""MAPPO with TorchRL on the native batched env: one shared actor, a centralised critic.

Follows TorchRL's multi-agent PPO tutorial (``MultiAgentMLP``, ``ClipPPOLoss``,
GAE), on :class:`darrms_env.torchrl_env.DarrmsTorchEnv`, which steps
``--worlds`` worlds at once. The actor is shared by the cooperative agents and
sees only its own observation; the critic sees every agent's observation
(``centralised=True``). The env keeps per-agent ``done``: an agent that has
left stays done, with zero reward and a constant observation, until its world resets,
so those steps are masked out of the policy loss.

The action distribution is a Gaussian whose mean is the action in [-1, 1]
space (the env clips samples into the box), so the saved MLP's first three
outputs are the deterministic action. Run::

    pip install 'darrms-env[torchrl]'
    python examples/torchrl_mappo.py --seed 0 --minutes 7 --out results/learned/torchrl_mappo.npz
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

try:
    from torchrl.collectors import Collector
except ImportError:  # torchrl < 0.11
    from torchrl.collectors import SyncDataCollector as Collector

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

from darrms_env.torchrl_env import DarrmsTorchEnv  # noqa: E402
from policies.learned import layers_from_torch, load_mlp  # noqa: E402

REWARD: dict[str, Any] = LEARNABLE_REWARD
"""Reward options passed to the world as overrides (empty: the env's documented defaults)."""
ENV: dict[str, Any] = {"max_steps": 400}
"""Other world settings for training and evaluation: a crossing takes about 300 steps."""

GROUP = "coop"
HIDDEN, DEPTH = 64, 2


class Scale(nn.Module):
    """Multiplies the observation by a fixed per-feature scale (saved as the file's ``obs_scale``)."""

    def __init__(self, scale: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale


def build(env: DarrmsTorchEnv, scale: np.ndarray) -> tuple[ProbabilisticActor, TensorDictModule, MultiAgentMLP]:
    """The tutorial's networks: a shared decentralised actor and a centralised critic."""
    n = len(env.group_map[GROUP])
    d = env.observation_spec[GROUP, "observation"].shape[-1]
    act_dim = env.full_action_spec[GROUP, "action"].shape[-1]
    actor_mlp = MultiAgentMLP(
        d, 2 * act_dim, n_agents=n, centralised=False, share_params=True, depth=DEPTH, num_cells=HIDDEN,
        activation_class=nn.Tanh,
    )  # fmt: skip
    module = TensorDictModule(
        nn.Sequential(Scale(scale), actor_mlp, NormalParamExtractor()),
        in_keys=[(GROUP, "observation")],
        out_keys=[(GROUP, "loc"), (GROUP, "scale")],
    )
    actor = ProbabilisticActor(
        module,
        spec=env.full_action_spec[GROUP, "action"],
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=IndependentNormal,
        return_log_prob=True,
        log_prob_key=(GROUP, "sample_log_prob"),
    )
    critic = TensorDictModule(
        nn.Sequential(
            Scale(scale),
            MultiAgentMLP(
                d,
                1,
                n_agents=n,
                centralised=True,
                share_params=True,
                depth=DEPTH,
                num_cells=HIDDEN,
                activation_class=nn.Tanh,
            ),
        ),  # fmt: skip
        in_keys=[(GROUP, "observation")],
        out_keys=[(GROUP, "state_value")],
    )
    return actor, critic, actor_mlp


def exported_layers(actor_mlp: MultiAgentMLP) -> tuple[list[tuple[np.ndarray, np.ndarray]], str | None]:
    """The shared actor as a plain ``MLP`` (``share_params=True`` keeps one parameter set) and its layers."""
    plain = MLP(
        in_features=actor_mlp.n_agent_inputs,
        out_features=actor_mlp.n_agent_outputs,
        depth=DEPTH,
        num_cells=HIDDEN,
        activation_class=nn.Tanh,
    )
    plain.load_state_dict(dict(actor_mlp.params.flatten_keys(".").items()))
    return layers_from_torch(plain)


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__, "results/learned/torchrl_mappo.npz")
    budget_flags(p, "world-steps")
    p.add_argument("--worlds", type=positive(int), default=16, help="worlds stepped together")
    p.add_argument("--steps-per-batch", type=positive(int), default=200, help="steps per world per PPO batch")
    overrides = {**ENV, **REWARD}
    args = parse(p, argv, overrides)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    env = DarrmsTorchEnv(num_envs=args.worlds, **overrides)
    env.set_seed(args.seed)  # world b plays seed + b, then continues its own streams
    scale = input_scale(overrides)
    actor, critic, actor_mlp = build(env, scale)

    frames_per_batch = args.worlds * args.steps_per_batch
    if args.frames is not None:
        frames_per_batch = min(frames_per_batch, args.frames)
    total = args.frames if args.frames is not None else -1
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3, normalize_advantage=False)
    loss.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, "action"),
        sample_log_prob=(GROUP, "sample_log_prob"),
        value=(GROUP, "state_value"),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    minibatch, epochs = max(1, frames_per_batch // 4), 4

    start, frames = time.perf_counter(), 0
    for i, batch in enumerate(collector):
        frames += batch.numel()
        with torch.no_grad():
            loss.value_estimator(
                batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        # An agent that had already left acted on a constant observation: no policy gradient from those steps.
        adv = loss.tensor_keys.advantage
        batch[adv] = batch[adv] * (~batch[GROUP, "done"]).float()
        flat = batch.reshape(-1)
        for _ in range(epochs):
            for idx in torch.randperm(flat.numel()).split(minibatch):
                values = loss(flat[idx])
                total_loss = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
                optim.zero_grad()
                total_loss.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
        collector.update_policy_weights_()
        live = ~batch[GROUP, "done"]
        reward = batch["next", GROUP, "reward"][live].mean().item()
        loc_r = batch[GROUP, "loc"][..., 2][live.squeeze(-1)].mean().item()
        elapsed = time.perf_counter() - start
        print(
            f"batch {i:3d}  frames {frames:7d}  reward/agent-step {reward:+.4f}  radius action {loc_r:+.2f}  {elapsed:5.0f} s",
            flush=True,
        )
        if args.frames is None and elapsed > 60.0 * args.minutes:
            break
    collector.shutdown()
    train_s = time.perf_counter() - start

    layers, activation = exported_layers(actor_mlp)
    path = save_actor(
        args.out, layers, activation or "tanh", scale, overrides,
        trained_by="examples/torchrl_mappo.py (TorchRL MAPPO)", seed=args.seed, frames=frames,
    )  # fmt: skip
    with torch.no_grad():
        td = actor(env.reset())
    obs, loc = (td[GROUP, key].numpy() for key in ("observation", "loc"))
    check_export(load_mlp(path), obs.reshape(-1, obs.shape[-1]), loc.reshape(-1, loc.shape[-1]))
    print(f"saved {path} after {frames} world-steps in {train_s:.0f} s", flush=True)
    report(path, overrides, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
