"""darrms-env: a PettingZoo ParallelEnv of unicycle agents that choose their attention radius.

Public API (``policies`` and user code use only these names)::

    import darrms_env
    env = darrms_env.parallel_env(n_coop=3, n_noncoop=1)        # native ParallelEnv
    aec = darrms_env.env()                                       # AEC form
    from darrms_env import darrms_v0                             # versioned module
"""

from darrms_env.actions import ACTION_DIM, from_physical, to_physical
from darrms_env.config import (
    NONCOOP_BEHAVIORS,
    SCENARIOS,
    DarrmsConfig,
    make_config,
    noncoop_behavior_names,
    parameter_table,
    scenario_names,
)
from darrms_env.control import casadi_law, goal_seeking_control, goal_seeking_controls
from darrms_env.dynamics import (
    CONTROL_DIM,
    STATE_DIM,
    THETA,
    ControlBounds,
    V,
    X,
    Y,
    casadi_math,
    casadi_step_function,
    rhs,
    rk4,
    saturate,
    step,
    wrap_angle,
)
from darrms_env.env import INFO_KEYS, DarrmsParallelEnv
from darrms_env.factories import env, parallel_env, raw_env
from darrms_env.observation import (
    EGO_DIM,
    SLOT_DIM,
    DecodedObservation,
    decode,
    observation_table,
    perception_bytes,
)

__version__ = "0.1.0"

__all__ = [
    "ACTION_DIM",
    "NONCOOP_BEHAVIORS",
    "SCENARIOS",
    "CONTROL_DIM",
    "EGO_DIM",
    "INFO_KEYS",
    "SLOT_DIM",
    "STATE_DIM",
    "THETA",
    "V",
    "X",
    "Y",
    "ControlBounds",
    "DarrmsConfig",
    "DarrmsParallelEnv",
    "DecodedObservation",
    "casadi_math",
    "casadi_step_function",
    "decode",
    "env",
    "from_physical",
    "casadi_law",
    "goal_seeking_control",
    "goal_seeking_controls",
    "make_config",
    "noncoop_behavior_names",
    "scenario_names",
    "observation_table",
    "parallel_env",
    "parameter_table",
    "perception_bytes",
    "raw_env",
    "rhs",
    "rk4",
    "saturate",
    "step",
    "to_physical",
    "wrap_angle",
]


def _register() -> None:
    """Register with PettingZoo's registry where this PettingZoo has one."""
    try:
        from pettingzoo import register
    except ImportError:
        return
    register("parallel", "darrms-v0", entry_point="darrms_env.factories:parallel_env")
    register("aec", "darrms-v0", entry_point="darrms_env.factories:env")


_register()
