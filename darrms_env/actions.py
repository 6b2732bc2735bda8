"""The action layout: ``Box(-1, 1, (3,))`` rescaled to ``(a, omega, r_att)``.

| index | meaning | -1 maps to | 0 maps to | +1 maps to |
|---|---|---|---|---|
| 0 | acceleration a (m/s^2) | a_min | 0 | a_max |
| 1 | turn rate omega (rad/s) | -omega_max | 0 | omega_max |
| 2 | attention radius r_att (m) | R_min | (R_min + R_max) / 2 | R_max |

Acceleration is scaled piecewise so that 0 means "hold speed" even though
the braking and throttle bounds differ.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces

from darrms_env.checks import fail, fail_type, finite_array

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig

ACTION_DIM = 3
ACCEL, OMEGA, RADIUS = range(ACTION_DIM)
"""Columns of an action, normalised or physical; ``(ACCEL, OMEGA)`` are also a control ``(a, omega)``."""


def action_space() -> spaces.Box:
    return spaces.Box(low=-1.0, high=1.0, shape=(ACTION_DIM,), dtype=np.float32)


def to_physical(actions: np.ndarray, cfg: DarrmsConfig) -> np.ndarray:
    """``(..., 3)`` normalised actions in [-1, 1] -> ``(..., 3)`` ``(a, omega, r_att)``.

    Values outside the box are refused, not extrapolated: 2 would map to twice
    ``a_max``, a control the env never applies (``step`` clips first).
    """
    u = finite_array("actions", actions)
    if u.ndim == 0 or u.shape[-1] != ACTION_DIM:
        fail("actions shape", u.shape, f"(..., {ACTION_DIM}): rows of (a, omega, r_att) in [-1, 1]")
    if u.size and np.abs(u).max() > 1.0:
        fail("actions", actions, "values in [-1, 1] (the action box; clip first)")
    return scaled(u, _config(cfg))


def scaled(u: np.ndarray, cfg: DarrmsConfig) -> np.ndarray:
    """:func:`to_physical` without its checks: for float actions already clipped into the box (``env.step``'s)."""
    up, down, offset = scales(cfg)
    return u * np.where(u >= 0, up, down) + offset


def _config(cfg: DarrmsConfig) -> DarrmsConfig:
    from darrms_env.config import DarrmsConfig

    if not isinstance(cfg, DarrmsConfig):
        fail_type("cfg", cfg, "a DarrmsConfig (env.config)")
    return cfg


@lru_cache(maxsize=64)
def scales(cfg: DarrmsConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column slopes for u >= 0 and u < 0, and the offset, of the piecewise-affine map."""
    half = 0.5 * (cfg.r_max - cfg.r_min)
    up = np.array([cfg.a_max, cfg.omega_max, half])
    down = np.array([-cfg.a_min, cfg.omega_max, half])
    offset = np.array([0.0, 0.0, cfg.r_min + half])
    for a in (up, down, offset):
        a.flags.writeable = False
    return up, down, offset


def clip_actions(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised actions ``(..., 3)`` as float64 clipped into ``[-1, 1]``, and which ones were outside."""
    u = np.array(u, dtype=np.float64)
    clipped = (np.abs(u) > 1.0).any(axis=-1)
    return np.minimum(np.maximum(u, -1.0, out=u), 1.0, out=u), clipped


def from_physical(
    accel: np.ndarray, omega: np.ndarray, radius_m: np.ndarray, cfg: DarrmsConfig, *, checked: bool = True
) -> np.ndarray:
    """Inverse of :func:`to_physical`, clipped into the action box (float32).

    Non-finite inputs are refused here: clipping would pass a NaN on to ``step``,
    far from the code that made it. ``checked=False`` skips those checks, the
    config's type check and the broadcast, for a caller whose arrays are
    already finite and of one shape (a team policy's own controls): the checks
    were a ninth of DARRMS's ``act()`` in the paper's scenario.
    """
    if not checked:
        return _normalised(accel, omega, radius_m, cfg)
    cfg = _config(cfg)
    parts = {"accel": accel, "omega": omega, "radius_m": radius_m}
    accel, omega, radius_m = (finite_array(name, value) for name, value in parts.items())
    try:
        accel, omega, radius_m = np.broadcast_arrays(accel, omega, radius_m)
    except ValueError:
        shapes = {name: np.shape(value) for name, value in zip(parts, (accel, omega, radius_m), strict=True)}
        fail(
            "accel, omega, radius_m shapes", shapes, "shapes that broadcast together (one value per agent, or scalars)"
        )
    return _normalised(accel, omega, radius_m, cfg)


def _normalised(accel: np.ndarray, omega: np.ndarray, radius_m: np.ndarray, cfg: DarrmsConfig) -> np.ndarray:
    a = np.where(accel >= 0, accel / cfg.a_max, -accel / cfg.a_min)
    w = omega / cfg.omega_max
    r = 2.0 * (radius_m - cfg.r_min) / (cfg.r_max - cfg.r_min) - 1.0
    return np.clip(np.stack([a, w, r], axis=-1), -1.0, 1.0).astype(np.float32)
