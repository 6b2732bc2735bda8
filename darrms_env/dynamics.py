"""The unicycle model, written once for numpy (the simulator) and CasADi (the planner).

State ``(x, y, v, theta)``, control ``(a, omega)``::

    x' = v cos(theta),  y' = v sin(theta),  v' = a,  theta' = omega

The right-hand side and the RK4 step are written against a tiny math
namespace (``cos``, ``sin``, ``fmin``, ``fmax``) so that numpy arrays and
CasADi symbols run through the *same* code. That is the single source of
truth STYLE.md asks for; ``tests/test_dynamics.py`` holds the two equal.

Speed bounds are kept exactly rather than by clamping after the fact: the
acceleration is saturated so that ``v + a*dt`` stays in ``[0, v_max]``. Since
``v' = a`` is constant over a step, RK4 then integrates speed exactly and the
bound holds at every stage, which a clamp-after-Euler step would break.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from darrms_env.config import DarrmsConfig

STATE_DIM = 4
CONTROL_DIM = 2
X, Y, V, THETA = range(STATE_DIM)

NUMPY_MATH = SimpleNamespace(cos=np.cos, sin=np.sin, fmin=np.minimum, fmax=np.maximum)


def rhs(state: tuple, control: tuple, m: Any = NUMPY_MATH) -> tuple:
    """Time derivative of ``(x, y, v, theta)`` under ``(a, omega)``."""
    _, _, v, th = state
    a, w = control
    return (v * m.cos(th), v * m.sin(th), a, w)


def rk4(state: tuple, control: tuple, dt_s: float, m: Any = NUMPY_MATH) -> tuple:
    """One classical Runge-Kutta step with the control held constant."""

    def add(s: tuple, k: tuple, h: float) -> tuple:
        return tuple(si + h * ki for si, ki in zip(s, k, strict=True))

    k1 = rhs(state, control, m)
    k2 = rhs(add(state, k1, dt_s / 2), control, m)
    k3 = rhs(add(state, k2, dt_s / 2), control, m)
    k4 = rhs(add(state, k3, dt_s), control, m)
    return tuple(s + dt_s / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True))


def saturate(state: tuple, control: tuple, bounds: ControlBounds, dt_s: float, m: Any = NUMPY_MATH) -> tuple:
    """Clip controls to their bounds and to what keeps ``v`` in ``[0, v_max]`` this step."""
    _, _, v, _ = state
    a, w = control
    a = m.fmin(m.fmax(a, bounds.a_min), bounds.a_max)
    a = m.fmin(m.fmax(a, -v / dt_s), (bounds.v_max - v) / dt_s)
    w = m.fmin(m.fmax(w, -bounds.omega_max), bounds.omega_max)
    return (a, w)


@dataclass(frozen=True, slots=True)
class ControlBounds:
    """The bounds the dynamics enforce, lifted from the config."""

    a_min: float
    a_max: float
    omega_max: float
    v_max: float

    @classmethod
    def from_config(cls, cfg: DarrmsConfig) -> ControlBounds:
        return cls(cfg.a_min, cfg.a_max, cfg.omega_max, cfg.v_max)


def wrap_angle(theta: Any) -> Any:
    """Wrap to ``(-pi, pi]``."""
    wrapped = np.mod(theta + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def step(states: np.ndarray, controls: np.ndarray, bounds: ControlBounds, dt_s: float) -> np.ndarray:
    """Advance all agents at once: ``(n, 4)`` states, ``(n, 2)`` controls -> ``(n, 4)``.

    Controls are saturated first, so any input is safe; the heading is wrapped.
    """
    s = tuple(states[:, i] for i in range(STATE_DIM))
    u = saturate(s, (controls[:, 0], controls[:, 1]), bounds, dt_s)
    nxt = rk4(s, u, dt_s)
    out = np.stack(nxt, axis=1)
    # RK4 gives v exactly, but float rounding can leave it a hair outside.
    out[:, V] = np.clip(out[:, V], 0.0, bounds.v_max)
    out[:, THETA] = wrap_angle(out[:, THETA])
    return out


def casadi_math() -> Any:
    """The CasADi namespace for :func:`rhs`, :func:`rk4` and :func:`saturate`."""
    import casadi as ca

    return SimpleNamespace(cos=ca.cos, sin=ca.sin, fmin=ca.fmin, fmax=ca.fmax)


def casadi_step_function(bounds: ControlBounds, dt_s: float, saturated: bool = True) -> Any:
    """The same step as :func:`step` (without wrapping) as a CasADi ``Function``.

    ``saturated=False`` gives the smooth RK4 map a planner uses with explicit
    bound constraints, where the non-smooth ``fmin``/``fmax`` would hurt IPOPT.
    """
    import casadi as ca

    m = casadi_math()
    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", CONTROL_DIM)
    s = tuple(x[i] for i in range(STATE_DIM))
    c = (u[0], u[1])
    if saturated:
        c = saturate(s, c, bounds, dt_s, m)
    nxt = rk4(s, c, dt_s, m)
    return ca.Function("unicycle_step", [x, u], [ca.vertcat(*nxt)], ["x", "u"], ["x_next"])
