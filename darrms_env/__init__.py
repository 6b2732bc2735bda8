"""darrms-env: a PettingZoo ParallelEnv of unicycle agents that choose their attention radius.

Public API (``policies`` and user code use only these names)::

    import darrms_env
    env = darrms_env.parallel_env(n_coop=3, n_noncoop=1)        # native ParallelEnv
    aec = darrms_env.env()                                       # AEC form
    from darrms_env import darrms_v1                             # versioned module

Extension points are registries: :func:`register_scenario` adds a layout and
:func:`register_noncoop_behavior` a non-cooperative behaviour; the config's
choices, :func:`scenario_names` and :func:`noncoop_behavior_names` read them.
"""

from pathlib import Path

from darrms_env.actions import ACTION_DIM, from_physical, to_physical
from darrms_env.config import DarrmsConfig, make_config, parameter_table
from darrms_env.control import casadi_law, goal_seeking_control, goal_seeking_controls
from darrms_env.dynamics import (
    CONTROL_DIM,
    STATE_DIM,
    THETA,
    XY,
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
from darrms_env.fingerprint import source_fingerprint
from darrms_env.kernels import hold_controls
from darrms_env.noncoop import (
    NoncoopBehavior,
    get_noncoop_behavior,
    noncoop_behavior_names,
    register_noncoop_behavior,
    unregister_noncoop_behavior,
)
from darrms_env.observation import (
    EGO_DIM,
    SLOT_DIM,
    DecodedObservation,
    decode,
    obs_dim,
    observation_table,
    perception_bytes,
)
from darrms_env.rendering import PALETTE, Palette, RenderFrame
from darrms_env.risk import encounter_flags, near_miss_depth, unattended_threats
from darrms_env.scenarios import Scenario, get_scenario, register_scenario, scenario_names, unregister_scenario

__version__ = f"0.2.0+{source_fingerprint(Path(__file__).parent)}"
"""The release plus a fingerprint of this package's source: records carry it, and ``--resume`` refuses a changed simulator."""


def __getattr__(name: str) -> tuple[str, ...]:
    """``SCENARIOS`` and ``NONCOOP_BEHAVIORS``: the registries' names when read, never a stale copy."""
    if name == "SCENARIOS":
        return scenario_names()
    if name == "NONCOOP_BEHAVIORS":
        return noncoop_behavior_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ACTION_DIM",
    "NONCOOP_BEHAVIORS",
    "PALETTE",
    "SCENARIOS",
    "CONTROL_DIM",
    "EGO_DIM",
    "INFO_KEYS",
    "SLOT_DIM",
    "STATE_DIM",
    "THETA",
    "V",
    "X",
    "XY",
    "Y",
    "ControlBounds",
    "DarrmsConfig",
    "DarrmsParallelEnv",
    "DecodedObservation",
    "NoncoopBehavior",
    "Palette",
    "RenderFrame",
    "Scenario",
    "casadi_math",
    "casadi_step_function",
    "decode",
    "encounter_flags",
    "near_miss_depth",
    "unattended_threats",
    "env",
    "from_physical",
    "get_noncoop_behavior",
    "get_scenario",
    "casadi_law",
    "goal_seeking_control",
    "goal_seeking_controls",
    "hold_controls",
    "make_config",
    "noncoop_behavior_names",
    "scenario_names",
    "obs_dim",
    "observation_table",
    "parallel_env",
    "parameter_table",
    "perception_bytes",
    "raw_env",
    "register_noncoop_behavior",
    "register_scenario",
    "rhs",
    "rk4",
    "saturate",
    "source_fingerprint",
    "step",
    "to_physical",
    "unregister_noncoop_behavior",
    "unregister_scenario",
    "wrap_angle",
]


def _register() -> None:
    """Register with PettingZoo's registry where this PettingZoo has one."""
    try:
        from pettingzoo import register
    except ImportError:
        return
    for kind, factory in (("parallel", "parallel_env"), ("aec", "env")):
        register(kind, "darrms-v1", entry_point=f"darrms_env.factories:{factory}")  # the module darrms_v1
        register(kind, "darrms-v0", entry_point="darrms_env.factories:retired")  # as darrms_v0: says what replaced it


_register()
