"""The retired first version: importing it says what replaced it, as PettingZoo's deprecated envs do."""

from pettingzoo.utils.deprecated_module import DeprecatedEnv

raise DeprecatedEnv(
    "darrms_v0 is replaced by darrms_v1 (darrms-env 0.2): the observation's goal offset became a distance "
    "clipped at goal_clip_m plus a bearing (cos, sin), so the ego block has 8 fields, and actions for agents "
    "that have left are ignored and counted in the info instead of refused. Use: from darrms_env import darrms_v1"
)
