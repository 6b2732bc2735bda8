"""darrms-env: a PettingZoo ParallelEnv of unicycle agents that choose their attention radius."""

from darrms_env.config import DarrmsConfig, make_config, parameter_table
from darrms_env.dynamics import ControlBounds, casadi_step_function, step, wrap_angle

__all__ = [
    "ControlBounds",
    "DarrmsConfig",
    "casadi_step_function",
    "make_config",
    "parameter_table",
    "step",
    "wrap_angle",
]
