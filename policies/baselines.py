"""The cheap baseline: every agent goal-seeks (gamma_opt) and attends as little as it can."""

from __future__ import annotations

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, from_physical, goal_seeking_controls
from policies.base import (
    Actions,
    ComputeAccounting,
    Infos,
    Observations,
    brake,
    checked_reset,
    coop_agents,
    own_states,
    sound_rows,
)


class GoalSeekingPolicy:
    """gamma_opt for all: drive straight to the goal at top speed, radius R_min.

    It shows what ignoring the others costs (collisions) and what the
    cheapest possible pipeline spends.
    """

    name = "goal_seeking"

    def __init__(self) -> None:
        self.accounting = ComputeAccounting()
        self._cfg: DarrmsConfig | None = None

    def reset(self, env_config: DarrmsConfig, seed: int | None = None) -> None:
        env_config = checked_reset(env_config, seed)  # deterministic
        self._cfg = env_config
        self._bounds = ControlBounds.from_config(env_config)
        self.accounting = ComputeAccounting()

    def act(self, observations: Observations, infos: Infos) -> Actions:
        cfg = self._require_reset()
        agents = coop_agents(observations, infos, cfg)
        if not agents:
            return {}
        states, goals = own_states(agents, infos)
        u = goal_seeking_controls(states, goals, cfg.v_max, self._bounds)
        sound = sound_rows(states, goals)
        if not sound.all():
            u[~sound] = brake(self._bounds)
            self.accounting.input_faults += int((~sound).sum())
        actions = from_physical(u[:, 0], u[:, 1], np.full(len(agents), cfg.r_min), cfg)
        self.accounting.agent_steps += len(agents)
        self.accounting.perception_bytes += sum(infos[a]["perception_bytes"] for a in agents)
        return dict(zip(agents, actions, strict=True))

    def _require_reset(self) -> DarrmsConfig:
        if self._cfg is None:
            raise RuntimeError(f"{type(self).__name__}.act() called before reset(env_config)")
        return self._cfg
