"""Constructors in PettingZoo's conventions: ``parallel_env``, ``env`` (AEC) and ``raw_env``."""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from darrms_env.env import DarrmsParallelEnv


def parallel_env(**kwargs: Any) -> DarrmsParallelEnv:
    """The native parallel env; keyword arguments are config fields, ``config``, ``render_mode``."""
    return DarrmsParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC form, unwrapped."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC form with PettingZoo's order-enforcing wrapper, as PettingZoo envs ship."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
