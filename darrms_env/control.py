"""The cheap goal-seeking law, gamma_opt, written once for numpy and CasADi.

The scripted non-cooperative agents drive by it, agents that interact with
nobody follow it, and the planner rolls it out (symbolically) for its seeds.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from darrms_env import dynamics
from darrms_env.dynamics import THETA, ControlBounds, V, X, Y

LAW_NUMPY = SimpleNamespace(
    cos=np.cos,
    sin=np.sin,
    fmin=np.minimum,
    fmax=np.maximum,
    atan2=np.arctan2,
    sqrt=np.sqrt,
    fabs=np.abs,
    if_else=np.where,
)
"""The math the goal-seeking law needs, for numpy; :func:`casadi_law` is its twin."""


def casadi_law() -> SimpleNamespace:
    import casadi as ca

    return SimpleNamespace(
        **vars(dynamics.casadi_math()),
        atan2=ca.atan2,
        sqrt=ca.sqrt,
        fabs=ca.fabs,
        if_else=lambda c, a, b: ca.if_else(c, a, b),
    )


def goal_seeking_control(
    state: Any,
    goal_xy: Any,
    bounds: Any,
    m: Any = LAW_NUMPY,
    heading_offset: Any = 0.0,
    speed_frac: Any = 1.0,
    heading_gain: float = 2.0,
    speed_gain: float = 1.0,
) -> tuple[Any, Any]:
    """``(a, omega)`` that turns toward the goal and drives at ``speed_frac * v_max`` (gamma_opt).

    Written against a math namespace so numpy (the policy) and CasADi (the
    planner's seed candidates) run the same law. Speed drops in sharp turns
    so the agent does not orbit a goal it cannot turn onto. ``heading_offset``
    biases the aim to one side, which gives the planner seeds that pass an
    obstacle left or right.
    """
    x, y, v, th = state[X], state[Y], state[V], state[THETA]
    dx, dy = goal_xy[X] - x, goal_xy[Y] - y
    e = m.atan2(dy, dx) + heading_offset - th
    err = m.atan2(m.sin(e), m.cos(e))
    omega = m.fmin(m.fmax(heading_gain * err, -bounds.omega_max), bounds.omega_max)
    dist = m.sqrt(dx * dx + dy * dy)
    v_cruise = speed_frac * bounds.v_max
    # A turning radius v/omega_max that fits inside the goal distance.
    v_turn = m.fmax(bounds.omega_max * dist / 2.0, 1.0)
    v_target = m.if_else(m.fabs(err) < 0.5, v_cruise, m.fmin(v_cruise, v_turn))
    a = m.fmin(m.fmax(speed_gain * (v_target - v), bounds.a_min), bounds.a_max)
    return a, omega


def goal_seeking_controls(
    states: np.ndarray, goals: np.ndarray, cruise_speed: np.ndarray | float, bounds: ControlBounds
) -> np.ndarray:
    """``(n, 2)`` controls ``(a, omega)`` for ``(n, 4)`` states: the law, vectorised over agents."""
    # A plain float stays a Python float: the same IEEE division, without a numpy call.
    cruise = cruise_speed if isinstance(cruise_speed, float) else np.asarray(cruise_speed, dtype=float)
    a, omega = goal_seeking_control(states.T, goals.T, bounds, speed_frac=cruise / bounds.v_max)
    return np.column_stack([a, omega])
