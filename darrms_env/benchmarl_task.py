"""A BenchMARL task for the DARRMS world, over the TorchRL-native env (:mod:`darrms_env.torchrl_env`).

Install with ``pip install darrms-env[benchmarl]``. The class follows
BenchMARL's ``TaskClass`` protocol (``get_env_fun``, ``group_map``, the specs,
``max_steps``); it subclasses BenchMARL's own base when BenchMARL is
installed and stays importable without it::

    from darrms_env.benchmarl_task import DarrmsTask
    task = DarrmsTask(name="darrms", config={"n_coop": 3, "n_noncoop": 1})
    experiment = benchmarl.experiment.Experiment(task=task, algorithm_config=..., ...)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from darrms_env.checks import fail_type
from darrms_env.config import make_config
from darrms_env.core import BatchedCore

try:  # BenchMARL >= 1.3
    from benchmarl.environments.common import TaskClass as _Base
except ImportError:  # importable without BenchMARL: the protocol only
    _Base = object


class DarrmsTask(_Base):  # type: ignore[misc, valid-type]
    """The DARRMS world for BenchMARL: config fields as the task's ``config`` dict."""

    def __init__(self, name: str = "darrms", config: dict[str, Any] | None = None) -> None:
        self.name = name
        if config is not None and not isinstance(config, Mapping):
            fail_type("config", config, "a dict of DarrmsConfig fields, or None")
        self.config = dict(config or {})
        # Refuse an unknown or out-of-range field, or a world no agent acts in, here, not when a run builds the env.
        BatchedCore(make_config(**self.config), 1)

    def _probe(self) -> Any:
        from darrms_env.torchrl_env import DarrmsTorchEnv

        return DarrmsTorchEnv(num_envs=1, **self.config)

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any) -> Callable[[], Any]:
        if not continuous_actions:
            raise ValueError("DarrmsTask: continuous_actions = False is not allowed; the action is a Box(-1, 1, (3,))")
        from darrms_env.torchrl_env import DarrmsTorchEnv

        config = self.config

        def make() -> Any:
            env = DarrmsTorchEnv(num_envs=num_envs, device=device, **config)
            if seed is not None:
                env.set_seed(seed)
            return env

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: Any) -> bool:
        return False

    def max_steps(self, env: Any) -> int:
        return env.config.max_steps

    def group_map(self, env: Any) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: Any) -> Any:
        return env.full_observation_spec.clone()

    def action_spec(self, env: Any) -> Any:
        return env.full_action_spec.clone()

    def state_spec(self, env: Any) -> None:
        return None

    def action_mask_spec(self, env: Any) -> None:
        return None

    def info_spec(self, env: Any) -> None:
        return None

    @staticmethod
    def env_name() -> str:
        return "darrms"
