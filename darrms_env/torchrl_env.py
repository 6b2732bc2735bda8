"""A TorchRL-native ``EnvBase`` over the batched core: ``B`` worlds in one env, no PettingZoo wrapper.

Install with ``pip install darrms-env[torchrl]``. Groups follow TorchRL's
multi-agent convention: ``("coop", "observation")`` is ``(B, n_coop, D)``, and a
``"noncoop"`` group exists when the non-cooperative agents act
(``noncoop_behavior="external"``). Each group carries per-agent ``done``,
``terminated`` and ``truncated`` ``(B, n, 1)``: an agent that has left the world
stays done (its reward zero, its observation zeros inside the space:
:func:`~darrms_env.observation.departed`) until its world resets.
The root ``done`` ``(B, 1)`` is per world: no acting agent is left. World
``b`` of an env seeded with ``s`` is a single env reset with seed ``s + b``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.data import Categorical as DiscreteSpec
    from torchrl.envs import EnvBase
except ImportError as e:  # an optional stack: say which extra brings it
    raise ImportError(
        f"darrms_env.torchrl_env needs TorchRL ({e}); install it with: pip install 'darrms-env[torchrl]'"
    ) from e

from darrms_env import observation as ob
from darrms_env.actions import ACTION_DIM, clip_actions
from darrms_env.checks import fail, integer
from darrms_env.config import DarrmsConfig, make_config
from darrms_env.core import BatchedCore, check_finite


class DarrmsTorchEnv(EnvBase):
    """``num_envs`` DARRMS worlds stepped together, as TorchRL tensordicts."""

    def __init__(
        self, config: DarrmsConfig | None = None, num_envs: int = 1, device: Any = "cpu", **overrides: Any
    ) -> None:
        cfg = self.config = make_config(config, **overrides)
        self.core = BatchedCore(cfg, num_envs)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        groups = {"coop": [f"coop_{i}" for i in range(cfg.n_coop)]}
        if self.core.n_acting > cfg.n_coop:
            groups["noncoop"] = [f"noncoop_{i}" for i in range(cfg.n_noncoop)]
        self.group_map = {g: agents for g, agents in groups.items() if agents}  # an empty group has no specs
        self._slices = {}
        start = 0
        for group, agents in self.group_map.items():
            self._slices[group] = slice(start, start + len(agents))
            start += len(agents)
        self._next_seeds: list[int | None] | None = None
        self._left = np.zeros((num_envs, self.core.n_acting), dtype=bool)
        self._truncated = np.zeros(num_envs, dtype=bool)
        self._obs = np.zeros((num_envs, self.core.n_acting, ob.obs_dim(cfg)), dtype=np.float32)
        self._departed = ob.departed(cfg)  # what an agent that has left observes, once: not per step
        self._make_specs()

    def _make_specs(self) -> None:
        b, d = self.batch_size[0], ob.obs_dim(self.config)
        low, high = (torch.tensor(x) for x in ob.bounds(self.config))  # a copy: the cached bounds are read-only
        obs, act, rew, done = {}, {}, {}, {}
        for group, agents in self.group_map.items():
            n = len(agents)
            shape = (b, n)
            obs[group] = Composite(
                observation=Bounded(low.expand(*shape, d), high.expand(*shape, d), (*shape, d), dtype=torch.float32),
                shape=shape,
            )
            act[group] = Composite(action=Bounded(-1.0, 1.0, (*shape, ACTION_DIM), dtype=torch.float32), shape=shape)
            rew[group] = Composite(reward=Unbounded((*shape, 1), dtype=torch.float32), shape=shape)
            done[group] = Composite({k: DiscreteSpec(2, (*shape, 1), dtype=torch.bool) for k in _DONE}, shape=shape)
        self.observation_spec = Composite(obs, shape=(b,))
        self.action_spec = Composite(act, shape=(b,))
        self.reward_spec = Composite(rew, shape=(b,))
        self.done_spec = Composite(
            {**done, **{k: DiscreteSpec(2, (b, 1), dtype=torch.bool) for k in _DONE}}, shape=(b,)
        )

    # --- EnvBase ------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        b = self.batch_size[0]
        seed = None if seed is None else integer("seed", seed, 0)
        self._next_seeds = [None if seed is None else seed + w for w in range(b)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        b = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            worlds = np.arange(b)
        else:
            worlds = np.flatnonzero(mask.reshape(b, -1).any(-1).cpu().numpy())
        unseeded = [w for w in range(b) if not self.core.seeded(w) and w not in set(worlds.tolist())]
        if unseeded:  # TorchRL hands back the caller's entries for worlds not reset: they have none yet
            fail("tensordict['_reset']", mask.reshape(b, -1).any(-1).tolist(), "every world at the first reset")
        seeds = None if self._next_seeds is None else [self._next_seeds[w] for w in worlds.tolist()]
        if len(worlds):
            fresh = self.core.dense([self.core.reset(worlds, seeds)], infos=False)
            self._obs[worlds] = fresh["obs"][worlds]
        if self._next_seeds is not None:
            for w in worlds.tolist():
                self._next_seeds[w] = None  # spent once the reset took: later episodes continue the world's streams
        self._left[worlds] = False
        self._truncated[worlds] = False
        return self._pack(self._obs, np.zeros((b, self.core.n_acting)), with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        b = self.batch_size[0]
        if not self.core.seeded(0):  # the first reset resets every world
            raise RuntimeError("step() called before reset(); call env.reset() first")
        parts = []
        for group in self.group_map:
            action = tensordict.get((group, "action"), None)
            if action is None:
                keys = sorted(map(str, tensordict.keys(True, True)))
                fail(f"tensordict[({group!r}, 'action')]", None, f"the group's actions; the tensordict holds {keys}")
            parts.append(action.detach().cpu().numpy())
        u = check_finite(np.concatenate(parts, axis=1), (b, self.core.n_acting, ACTION_DIM))
        u, clipped = clip_actions(u)
        out = self.core.dense(self.core.step(u, checked=True), clipped, infos=False)
        active = out["active"]
        self._left |= out["terminated"]
        self._truncated |= out["truncated"].any(axis=1)
        self._obs[active] = out["obs"][active]
        self._obs[~active] = self._departed
        return self._pack(self._obs, out["reward"], with_reward=True)

    def _pack(self, obs: np.ndarray, reward: np.ndarray, with_reward: bool) -> TensorDictBase:
        b = self.batch_size[0]
        left = self._left
        trunc_agents = np.broadcast_to(self._truncated[:, None], left.shape) & ~left
        running = self.core.running()
        data: dict[str, Any] = {}
        for group, sl in self._slices.items():
            g: dict[str, Any] = {"observation": torch.from_numpy(obs[:, sl].copy())}
            if with_reward:
                g["reward"] = torch.from_numpy(reward[:, sl, None].astype(np.float32))
            term, trunc = left[:, sl, None], trunc_agents[:, sl, None]
            g["terminated"] = torch.from_numpy(term.copy())
            g["truncated"] = torch.from_numpy(trunc.copy())
            g["done"] = torch.from_numpy(term | trunc)
            data[group] = TensorDict(g, batch_size=(b, sl.stop - sl.start))
        data["done"] = torch.from_numpy(~running[:, None])
        data["truncated"] = torch.from_numpy(self._truncated[:, None].copy())
        data["terminated"] = torch.from_numpy((~running & ~self._truncated)[:, None])
        return TensorDict(data, batch_size=(b,), device=self.device)


_DONE = ("done", "terminated", "truncated")
