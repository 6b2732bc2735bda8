"""The unicycle model, written once for numpy and numba (the simulator) and CasADi (the planner).

State ``(x, y, v, theta)``, control ``(a, omega)``::

    x' = v cos(theta),  y' = v sin(theta),  v' = a,  theta' = omega

The right-hand side and the RK4 step are written against a tiny math
namespace (``cos``, ``sin``, ``fmin``, ``fmax``, ``vstack``) so that numpy arrays and
CasADi symbols run through the *same* code, and numba compiles it too
(:mod:`~darrms_env.kernels`). That is the single source of truth STYLE.md
asks for; ``tests/test_dynamics.py`` and ``tests/test_kernels.py`` hold them equal.

Speed bounds are kept exactly rather than by clamping after the fact: the
acceleration is saturated so that ``v + a*dt`` stays in ``[0, v_max]``. Since
``v' = a`` is constant over a step, RK4 then integrates speed exactly and the
bound holds at every stage, which a clamp-after-Euler step would break.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:  # the config imports the registries, which use the dynamics
    from darrms_env.config import DarrmsConfig

STATE_DIM = 4
CONTROL_DIM = 2
X, Y, V, THETA = range(STATE_DIM)
XY = slice(X, Y + 1)
"""The position columns ``(x, y)`` of a state, e.g. ``states[:, XY]``."""

NUMPY_MATH = SimpleNamespace(cos=np.cos, sin=np.sin, fmin=np.minimum, fmax=np.maximum, vstack=np.array)


def rhs(state: Any, control: Any, m: Any = NUMPY_MATH) -> Any:
    """Time derivative of ``(x, y, v, theta)`` under ``(a, omega)``.

    ``state`` is anything indexable by component: a CasADi 4-vector, or a
    numpy ``(4, n)`` array holding ``n`` agents as columns.
    """
    v, th = state[V], state[THETA]
    return m.vstack((v * m.cos(th), v * m.sin(th), control[0], control[1]))


def rk4(state: Any, control: Any, dt_s: float, m: Any = NUMPY_MATH) -> Any:
    """One classical Runge-Kutta step with the control held constant."""
    k1 = rhs(state, control, m)
    k2 = rhs(state + (dt_s / 2) * k1, control, m)
    k3 = rhs(state + (dt_s / 2) * k2, control, m)
    k4 = rhs(state + dt_s * k3, control, m)
    return state + (dt_s / 6) * (k1 + 2 * (k2 + k3) + k4)


def saturate(state: Any, control: Any, bounds: ControlBounds, dt_s: float, m: Any = NUMPY_MATH) -> Any:
    """Clip controls to their bounds and to what keeps ``v`` in ``[0, v_max]`` this step."""
    v = state[V]
    a = m.fmin(m.fmax(control[0], bounds.a_min), bounds.a_max)
    a = m.fmin(m.fmax(a, -v / dt_s), (bounds.v_max - v) / dt_s)
    w = m.fmin(m.fmax(control[1], -bounds.omega_max), bounds.omega_max)
    return m.vstack((a, w))


class ControlBounds(NamedTuple):
    """The bounds the dynamics enforce, lifted from the config (a tuple, so compiled kernels take it)."""

    a_min: float
    a_max: float
    omega_max: float
    v_max: float

    @classmethod
    def from_config(cls, cfg: DarrmsConfig) -> ControlBounds:
        return cls(cfg.a_min, cfg.a_max, cfg.omega_max, cfg.v_max)


def wrap_angle(theta: Any) -> Any:
    """Wrap to ``(-pi, pi]``; angles already inside are returned bit-for-bit."""
    theta = np.asarray(theta)
    wrapped = np.pi - np.mod(np.pi - theta, 2 * np.pi)
    # Rounding can land a hair below -pi for inputs a hair above pi.
    wrapped = np.where(wrapped <= -np.pi, wrapped + 2 * np.pi, wrapped)
    return np.where((theta > -np.pi) & (theta <= np.pi), theta, wrapped)


def step(states: np.ndarray, controls: np.ndarray, bounds: ControlBounds, dt_s: float) -> np.ndarray:
    """Advance all agents at once: ``(n, 4)`` states, ``(n, 2)`` controls -> ``(n, 4)``.

    Controls are saturated first, so any input is safe; the heading is wrapped.
    """
    s = states.T
    nxt = rk4(s, saturate(s, controls.T, bounds, dt_s), dt_s)
    # RK4 gives v exactly, but float rounding can leave it a hair outside.
    np.minimum(np.maximum(nxt[V], 0.0, out=nxt[V]), bounds.v_max, out=nxt[V])
    th = nxt[THETA]
    if not ((th > -np.pi) & (th <= np.pi)).all():  # most steps no heading leaves (-pi, pi]: skip the wrap
        nxt[THETA] = wrap_angle(th)
    return nxt.T.copy()


def casadi_math() -> Any:
    """The CasADi namespace for :func:`rhs`, :func:`rk4` and :func:`saturate`."""
    import casadi as ca

    return SimpleNamespace(cos=ca.cos, sin=ca.sin, fmin=ca.fmin, fmax=ca.fmax, vstack=lambda xs: ca.vertcat(*xs))


def casadi_step_function(bounds: ControlBounds, dt_s: float, saturated: bool = True) -> Any:
    """The same step as :func:`step` (without wrapping) as a CasADi ``Function``.

    ``saturated=False`` gives the smooth RK4 map a planner uses with explicit
    bound constraints, where the non-smooth ``fmin``/``fmax`` would hurt IPOPT.
    """
    import casadi as ca

    m = casadi_math()
    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", CONTROL_DIM)
    c = saturate(x, u, bounds, dt_s, m) if saturated else u
    return ca.Function("unicycle_step", [x, u], [rk4(x, c, dt_s, m)], ["x", "u"], ["x_next"])
