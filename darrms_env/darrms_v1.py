"""Versioned entry point, as PettingZoo environments ship: ``from darrms_env import darrms_v1``."""

from darrms_env.factories import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
