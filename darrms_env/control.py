"""The cheap goal-seeking controller: the scripted non-cooperative agents use it,
and so does gamma_opt, the strategy of agents that interact with nobody."""

from __future__ import annotations

import numpy as np

from darrms_env.dynamics import THETA, ControlBounds, V, X, Y, wrap_angle

HEADING_GAIN = 2.0  # 1/s: turn rate per radian of heading error (saturates at omega_max)


def goal_seeking_controls(
    states: np.ndarray,
    goals: np.ndarray,
    cruise_speed: np.ndarray | float,
    bounds: ControlBounds,
    dt_s: float,
) -> np.ndarray:
    """``(n, 2)`` controls ``(a, omega)`` that turn toward the goal and hold cruise speed.

    Speed drops with the heading error so a badly aimed agent turns tightly
    instead of orbiting its goal.
    """
    dx = goals[:, 0] - states[:, X]
    dy = goals[:, 1] - states[:, Y]
    err = wrap_angle(np.arctan2(dy, dx) - states[:, THETA])
    # np.minimum/np.maximum rather than np.clip: several times cheaper on tiny arrays.
    omega = np.minimum(np.maximum(HEADING_GAIN * err, -bounds.omega_max), bounds.omega_max)
    v_target = np.asarray(cruise_speed) * np.maximum(np.cos(err), 0.2)
    accel = np.minimum(np.maximum((v_target - states[:, V]) / dt_s, bounds.a_min), bounds.a_max)
    return np.column_stack([accel, omega])
