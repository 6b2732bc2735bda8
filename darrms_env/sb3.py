"""A Stable-Baselines3 ``VecEnv`` for parameter sharing: ``B`` worlds x ``n`` acting agents as ``B * n`` sub-envs.

Install with ``pip install darrms-env[sb3]``. Sub-env ``b * n + i`` is agent
``i`` of world ``b``; all share one policy, as SuperSuit's
``pettingzoo_env_to_vec_env_v1`` stack gives, without the stack. An agent
that has left its world is a sub-env whose observation is
:func:`~darrms_env.observation.departed` (zeros, inside the space), reward 0
and ``done`` False until its world ends; when the world ends every one of its
sub-envs is ``done`` at once, with ``terminal_observation`` and
``TimeLimit.truncated`` in its info, and the world resets (autoreset).
Seeding: world ``b`` of ``seed(s)`` (as ``PPO(..., seed=s)`` calls) is a
single env reset with seed ``s + b``, as SB3's ``DummyVecEnv`` seeds its
sub-envs; unseeded worlds draw fresh OS entropy each. :class:`SuperSuitSeeding`
gives SuperSuit's vector env the same seeding.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvWrapper
except ImportError as e:  # an optional stack: say which extra brings it
    raise ImportError(
        f"darrms_env.sb3 needs Stable-Baselines3 ({e}); install it with: pip install 'darrms-env[sb3]'"
    ) from e

from darrms_env import actions as act
from darrms_env import observation as ob
from darrms_env.actions import clip_actions
from darrms_env.checks import fail, integer
from darrms_env.config import DarrmsConfig, make_config
from darrms_env.core import BatchedCore, check_finite


class DarrmsVecEnv(VecEnv):
    """``num_worlds`` worlds stepped together by the batched core, flattened agent by agent."""

    def __init__(self, config: DarrmsConfig | None = None, num_worlds: int = 1, **overrides: Any) -> None:
        cfg = self.config = make_config(config, **overrides)
        self.core = BatchedCore(cfg, num_worlds)
        self.n = self.core.n_acting
        self.render_mode = None  # read by VecEnv.__init__; this adapter does not render
        super().__init__(num_worlds * self.n, ob.observation_space(cfg), act.action_space())
        self._seeds: list[int | None] = [None] * num_worlds
        self._actions: np.ndarray | None = None
        self._obs = np.zeros((num_worlds, self.n, ob.obs_dim(cfg)), dtype=np.float32)
        self._departed = ob.departed(cfg)  # what an agent that has left observes, once: not per step
        self._returns = np.zeros((num_worlds, self.n))

    # --- VecEnv -------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        worlds = np.arange(self.core.batch_size)
        self._fresh(worlds, self._seeds)
        self._seeds = [None] * len(worlds)
        return self._obs.reshape(self.num_envs, -1).copy()

    def seed(self, seed: int | None = None) -> list[int | None]:
        seed = None if seed is None else integer("seed", seed, 0)
        self._seeds = [None if seed is None else seed + b for b in range(self.core.batch_size)]
        return [None if seed is None else seed + b for b in range(self.core.batch_size) for _ in range(self.n)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        b, n = self.core.batch_size, self.n
        if not self.core.seeded(0):  # reset() resets every world
            raise RuntimeError("step() called before reset(); call env.reset() first")
        # Checked before the reshape, which would accept a flat array or fail naming nothing.
        u = check_finite(self._actions, (self.num_envs, act.ACTION_DIM), "sub-envs, 3").reshape(b, n, act.ACTION_DIM)
        u, clipped = clip_actions(u)
        out = self.core.dense(self.core.step(u, checked=True), clipped, infos=False)
        active = out["active"]
        self._obs[active] = out["obs"][active]
        self._obs[~active] = self._departed
        rewards = out["reward"].astype(np.float32)
        ended = ~self.core.running()
        dones = np.repeat(ended, n)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if ended.any():
            worlds = np.flatnonzero(ended)
            truncated = out["truncated"].any(axis=1)
            for w in worlds.tolist():
                for i in range(n):
                    infos[w * n + i] = {
                        "terminal_observation": self._obs[w, i].copy(),
                        "TimeLimit.truncated": bool(truncated[w]),
                    }
            self._fresh(worlds, None)
        return self._obs.reshape(self.num_envs, -1).copy(), rewards.reshape(-1), dones, infos

    def _fresh(self, worlds: np.ndarray, seeds: list[int | None] | None) -> None:
        group = self.core.reset(worlds, None if seeds is None else [seeds[w] for w in worlds.tolist()])
        self._obs[worlds] = self.core.dense([group], infos=False)["obs"][worlds]

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of every sub-env: they are agents of shared worlds, so there is no setting only some."""
        if sorted(set(self._indices(indices))) != list(range(self.num_envs)):
            fail("indices", indices, f"None or every sub-env 0..{self.num_envs - 1}: the sub-envs share one object")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        out = [indices] if isinstance(indices, (int, np.integer)) else list(indices)
        for i in out:  # negative from the end, as DummyVecEnv takes them
            integer("indices", i, -self.num_envs, self.num_envs - 1)
        return [int(i) % self.num_envs for i in out]


class SuperSuitSeeding(VecEnvWrapper):
    """SuperSuit's SB3 vector env, seeded as SB3 seeds: after ``seed(s)``, world ``i`` plays seed ``s + i``.

    ``concat_vec_envs_v1(..., base_class="stable_baselines3")`` forwards ``seed`` to a vector env that has
    none, so ``PPO(..., seed=s)`` raises, and its ``reset()`` drops the seed. This wrapper keeps the seed
    for the next ``reset()`` and hands it to SuperSuit's ``ConcatVecEnv.reset(seed=s)``, which seeds copy
    ``i`` with ``s + i``; later episodes continue each world's streams. It needs ``num_cpus=0`` (or 1):
    with processes SuperSuit seeds copy ``j`` of process ``p`` with ``s + p + j``, so worlds would repeat.
    """

    def __init__(self, venv: VecEnv) -> None:
        inner = getattr(venv, "venv", None)
        if type(inner).__name__ != "ConcatVecEnv":
            fail(
                "venv",
                venv,
                "supersuit.concat_vec_envs_v1(..., num_cpus=0, base_class='stable_baselines3'); with num_cpus >= 2 "
                "SuperSuit seeds copy j of process p with s + p + j and worlds repeat (for several cores use "
                "darrms_env.sb3.DarrmsVecEnv)",
            )
        super().__init__(venv)
        self._seed: int | None = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._seed = seed
        worlds = self.venv.venv.vec_envs
        return [None if seed is None else seed + i for i, w in enumerate(worlds) for _ in range(w.num_envs)]

    def reset(self) -> np.ndarray:
        obs, infos = self.venv.venv.reset(seed=self._seed)
        self._seed = None
        self.reset_infos = self.venv.reset_infos = infos
        return obs

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        return self.venv.step_wait()
