"""Constructors in PettingZoo's conventions: ``parallel_env``, ``env`` (AEC) and ``raw_env``."""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from darrms_env.actions import ACTION_DIM
from darrms_env.checks import fail, finite_array
from darrms_env.env import DarrmsParallelEnv


class _AecEnv(parallel_to_aec_wrapper):
    """PettingZoo's AEC form of the parallel env, checking each action on the call that gives it.

    The AEC API steps a done agent with ``None`` (``env.last()`` reports it done); PettingZoo's
    converter refuses anything else with a bare ``AssertionError``.
    """

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        done = self.terminations[agent] or self.truncations[agent]
        if action is not None and done:
            fail(
                f"action of {agent!r}",
                action,
                "None: the agent is done and has left the world (env.last() says so); the AEC API steps it with None",
            )
        if not done:  # checked on the call that gives it, not when the last agent's step runs the world
            if action is None:
                fail(f"action of {agent!r}", action, f"an array of shape ({ACTION_DIM},): the agent is alive")
            finite_array(f"action of {agent!r}", action, (ACTION_DIM,))
        super().step(action)

    def observe(self, agent: str) -> Any:
        if agent not in self.possible_agents:  # the converter's bare KeyError named no parameter
            fail("agent", agent, f"one of the env's agents {self.possible_agents}")
        return super().observe(agent)


def parallel_env(**kwargs: Any) -> DarrmsParallelEnv:
    """The native parallel env; keyword arguments are config fields, ``config``, ``render_mode``."""
    return DarrmsParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC form, as ``pettingzoo.utils.parallel_to_aec`` builds it (with its order enforcing)."""
    return wrappers.OrderEnforcingWrapper(_AecEnv(parallel_env(**kwargs)))


def env(**kwargs: Any) -> AECEnv:
    """The AEC form with PettingZoo's order-enforcing wrapper, as PettingZoo envs ship."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


def retired(**kwargs: Any) -> Any:
    """The registry's ``darrms-v0``: raises the retired module's ``DeprecatedEnv``, which says what replaced it."""
    del kwargs
    import importlib

    importlib.import_module("darrms_env.darrms_v0")  # raises on import
    raise AssertionError("unreachable: darrms_env.darrms_v0 raises DeprecatedEnv")  # pragma: no cover
