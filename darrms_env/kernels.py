"""Compiled twins (numba) of the world's three hot kernels; the numpy ones stay the reference and fallback.

At a handful of agents a step was about a hundred numpy calls on arrays of
4-16 elements, so call overhead, not arithmetic, was its cost. Each twin here
does one kernel's whole work in one compiled call:

- :func:`advance` is :func:`darrms_env.dynamics.step`. The dynamics are not
  written again: numba compiles :func:`~darrms_env.dynamics.rhs`,
  :func:`~darrms_env.dynamics.rk4` and :func:`~darrms_env.dynamics.saturate`
  themselves, with a compiled math namespace in place of numpy's, so one
  source serves numpy, CasADi and numba.
- :func:`check` is :func:`darrms_env.proximity.check` (the dense branch).
- :func:`perceive` is :func:`darrms_env.observation.perceive` (the dense
  branch); the sensor noise is still drawn by numpy, from each world's own
  stream, with the shape the numpy kernel draws.

Worlds of :data:`~darrms_env.proximity.KDTREE_MIN_AGENTS` or more agents keep
the KD-tree kernels. A twin agrees with its numpy kernel to rounding, not to
the bit (libm's sin, cos and hypot against numpy's SIMD ones);
``tests/test_kernels.py`` holds them together. The twins are used when numba
imports and the environment variable ``DARRMS_ENV_NUMBA`` is not ``0``: numba
is a dependency, so records do not depend on the machine. Compiled code is
cached on disk (numba's ``cache=True``); the first use on a new machine
compiles for a few seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from darrms_env import actions, dynamics, observation, proximity, rewards
from darrms_env.compiled import ENABLED, jit, kernel
from darrms_env.dynamics import XY, ControlBounds, X, Y
from darrms_env.rewards import BaseWeights

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig

_EGO, _SLOT = observation.EGO_DIM, observation.SLOT_DIM
_V, _THETA = dynamics.V, dynamics.THETA

if ENABLED:  # numba compiles each kernel at its first call (or loads it from its disk cache)
    from darrms_env.compiled import CompiledMath

    _rhs = jit(dynamics.rhs)
    _rk4 = jit(dynamics.rk4, rhs=_rhs)
    _saturate = jit(dynamics.saturate)

    @kernel
    def _advance(states, controls, bounds, dt_s):
        m = CompiledMath()
        s = np.ascontiguousarray(states.T)
        nxt = _rk4(s, _saturate(s, np.ascontiguousarray(controls.T), bounds, dt_s, m), dt_s, m)
        for i in range(nxt.shape[1]):  # as dynamics.step: v clamped, heading wrapped into (-pi, pi]
            nxt[_V, i] = min(max(nxt[_V, i], 0.0), bounds.v_max)
            th = nxt[_THETA, i]
            if not (-np.pi < th <= np.pi):
                th = np.pi - np.mod(np.pi - th, 2 * np.pi)
                nxt[_THETA, i] = th + 2 * np.pi if th <= -np.pi else th
        return np.ascontiguousarray(nxt.T)

    @kernel
    def _check(old, new, collision_distance):
        g, m = new.shape[0], new.shape[1]
        min_sep = np.full((g, m), np.inf)
        hit = np.zeros((g, m, m), dtype=np.bool_)
        n_hits = 0
        for w in range(g):
            for i in range(m):
                for j in range(i + 1, m):
                    # proximity.closest_approach of the relative motion, for t in [0, 1].
                    r0x, r0y = old[w, j, 0] - old[w, i, 0], old[w, j, 1] - old[w, i, 1]
                    drx = (new[w, j, 0] - new[w, i, 0]) - r0x
                    dry = (new[w, j, 1] - new[w, i, 1]) - r0y
                    den = drx * drx + dry * dry
                    t = -(r0x * drx + r0y * dry) / den if den > 0 else 0.0
                    t = min(max(t, 0.0), 1.0)
                    cx, cy = r0x + t * drx, r0y + t * dry
                    d = np.sqrt(cx * cx + cy * cy)
                    min_sep[w, i] = min(min_sep[w, i], d)
                    min_sep[w, j] = min(min_sep[w, j], d)
                    if d < collision_distance:
                        hit[w, i, j] = True
                        n_hits += 1
        collided = np.zeros((g, m), dtype=np.bool_)
        pairs = np.empty((n_hits, 3), dtype=np.int64)
        p = 0
        for w in range(g):  # ordered by world, then i, then j, as proximity.check's
            for i in range(m):
                for j in range(i + 1, m):
                    if hit[w, i, j]:
                        pairs[p, 0], pairs[p, 1], pairs[p, 2] = w, i, j
                        collided[w, i] = collided[w, j] = True
                        p += 1
        return min_sep, collided, pairs

    @kernel
    def _perceive(states, goals, radii, noncoop, world_ids, noise, scale, k, r_obs, low, high):
        g, m = states.shape[0], states.shape[1]
        kk = noise.shape[2]
        obs = np.zeros((g, m, _EGO + k * _SLOT), dtype=np.float32)
        neighbor_ids = np.full((g, m, k), -1, dtype=np.int64)
        neighbor_kin = np.zeros((g, m, k, 4))
        num = np.zeros((g, m), dtype=np.int64)
        near_d = np.empty(max(kk, 1))
        near_j = np.empty(max(kk, 1), dtype=np.int64)
        kin_j = np.empty(4)
        for w in range(g):
            for i in range(m):
                x, y, v, th = states[w, i, 0], states[w, i, 1], states[w, i, 2], states[w, i, 3]
                c, s = np.cos(th), np.sin(th)
                # Row-vector rotation into the agent's frame: [dx, dy] -> [c dx + s dy, -s dx + c dy].
                gdx, gdy = goals[w, i, 0] - x, goals[w, i, 1] - y
                ex, ey = gdx * c + gdy * s, -gdx * s + gdy * c
                gd = np.hypot(ex, ey)
                row = obs[w, i]
                row[0], row[1], row[2], row[3] = v, c, s, gd
                row[4], row[5] = (ex / gd, ey / gd) if gd > 0 else (1.0, ey)
                row[6], row[7] = radii[w, i], r_obs
                # The kk nearest within min(r_att, r_obs), nearest first, ties by index (a stable sort's order).
                limit = min(radii[w, i], r_obs)
                found = 0
                for j in range(m):
                    if j == i:
                        continue
                    d = np.hypot(states[w, j, 0] - x, states[w, j, 1] - y)
                    if not d <= limit or (found == kk and d >= near_d[kk - 1]):
                        continue
                    q = min(found, kk - 1)
                    while q > 0 and near_d[q - 1] > d:
                        near_d[q], near_j[q] = near_d[q - 1], near_j[q - 1]
                        q -= 1
                    near_d[q], near_j[q] = d, j
                    found = min(found + 1, kk)
                num[w, i] = found
                vc, vs = v * c, v * s
                for q in range(found):
                    j = near_j[q]
                    kin_j[0], kin_j[1] = states[w, j, 0], states[w, j, 1]
                    kin_j[2], kin_j[3] = (
                        states[w, j, 2] * np.cos(states[w, j, 3]),
                        states[w, j, 2] * np.sin(states[w, j, 3]),
                    )
                    rx, ry = kin_j[0] - x, kin_j[1] - y
                    rvx, rvy = kin_j[2] - vc, kin_j[3] - vs
                    if noise.shape[3]:
                        rx += noise[w, i, q, 0] * scale[0]
                        ry += noise[w, i, q, 1] * scale[1]
                        rvx += noise[w, i, q, 2] * scale[2]
                        rvy += noise[w, i, q, 3] * scale[3]
                    px, py = rx * c + ry * s, -rx * s + ry * c
                    base = _EGO + q * _SLOT
                    row[base] = 1.0
                    row[base + 1], row[base + 2] = px, py
                    row[base + 3], row[base + 4] = rvx * c + rvy * s, -rvx * s + rvy * c
                    row[base + 5] = np.hypot(px, py)
                    row[base + 6] = 1.0 if noncoop[w, j] else 0.0
                    neighbor_ids[w, i, q] = world_ids[w, j]
                    kin = neighbor_kin[w, i, q]
                    kin[0], kin[1], kin[2], kin[3] = x + rx, y + ry, vc + rvx, vs + rvy
                for f in range(row.shape[0]):  # observation._clip_into, on the float32 row
                    row[f] = min(max(row[f], low[f]), high[f])
        return obs, neighbor_ids, num, neighbor_kin

    _base_reward = jit(rewards.base_reward)

    @kernel
    def _actuate(u, up, down, offset, radii, controls):
        for w in range(u.shape[0]):
            for i in range(u.shape[1]):
                for j in range(u.shape[2]):  # actions.to_physical, elementwise
                    x = u[w, i, j]
                    phys = x * (up[j] if x >= 0 else down[j]) + offset[j]
                    if j < 2:
                        controls[w, i, j] = phys
                    else:
                        radii[w, i] = phys

    @kernel
    def _clip_actions(raw):
        u = np.empty(raw.shape)
        clipped = np.zeros(raw.shape[0], dtype=np.bool_)
        finite = True
        for i in range(raw.shape[0]):
            for j in range(raw.shape[1]):
                x = float(raw[i, j])
                finite &= np.isfinite(x)
                clipped[i] |= abs(x) > 1.0
                u[i, j] = min(max(x, -1.0), 1.0)
        return u, clipped, finite

    @kernel
    def _world_step(before, controls, goals, radii, prev_dist, noncoop, world_ids, noise, p, k, low, high, scale):
        g, m = before.shape[0], before.shape[1]
        bounds, dt_s, cd, r_obs = ControlBounds(p[0], p[1], p[2], p[3]), p[4], p[5], p[6]
        weights = BaseWeights(p[7], p[8], p[9], p[10], p[11], p[12])
        after = _advance(before.reshape(-1, 4), controls.reshape(-1, 2), bounds, dt_s).reshape(g, m, 4)
        min_sep, collided, pairs = _check(before, after, cd)
        goal_dist = np.empty((g, m))
        base = np.empty((g, m))
        for w in range(g):
            for i in range(m):
                d = np.hypot(goals[w, i, 0] - after[w, i, 0], goals[w, i, 1] - after[w, i, 1])
                goal_dist[w, i] = d
                base[w, i] = _base_reward(prev_dist[w, i] - d, d <= p[13], collided[w, i], radii[w, i], weights)
        obs, neighbor_ids, num, kin = _perceive(
            after, goals, radii, noncoop, world_ids, noise, scale, k, r_obs, low, high
        )
        return after, min_sep, collided, pairs, goal_dist, base, obs, neighbor_ids, num, kin


# --- the twins, with the numpy kernels' signatures -----------------------------------------------


def compiled_step(states: np.ndarray, controls: np.ndarray, bounds: dynamics.ControlBounds, dt_s: float) -> np.ndarray:
    """:func:`darrms_env.dynamics.step` for states ``(..., 4)`` and controls ``(..., 2)``."""
    shape = states.shape
    out = _advance(states.reshape(-1, 4), controls.reshape(-1, 2), bounds, dt_s)
    return out.reshape(shape)


def compiled_check(
    old_xy: np.ndarray, new_xy: np.ndarray, collision_distance: float, max_step_m: float
) -> proximity.Proximity:
    """:func:`darrms_env.proximity.check`: compiled for dense worlds, the KD-tree kernel for large ones."""
    if new_xy.shape[1] >= proximity.KDTREE_MIN_AGENTS:
        return proximity.check(old_xy, new_xy, collision_distance, max_step_m)
    return proximity.Proximity(*_check(old_xy, new_xy, collision_distance))


def compiled_perceive(
    cfg: DarrmsConfig,
    states: np.ndarray,
    goals: np.ndarray,
    radii: np.ndarray,
    noncoop: np.ndarray,
    world_ids: np.ndarray,
    rngs: Sequence[np.random.Generator],
) -> observation.Perception:
    """:func:`darrms_env.observation.perceive`: compiled for dense worlds, the KD-tree kernel for large ones."""
    g, m = states.shape[:2]
    if m >= proximity.KDTREE_MIN_AGENTS:
        return observation.perceive(cfg, states, goals, radii, noncoop, world_ids, rngs)
    low, high = observation.bounds(cfg)
    noise, scale = _noise(cfg, rngs, g, m)
    return observation.Perception(
        *_perceive(states, goals, radii, noncoop, world_ids, noise, scale, cfg.k_slots, cfg.r_obs, low, high)
    )


def _noise(cfg: DarrmsConfig, rngs: Sequence[np.random.Generator], g: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The sensor noise :func:`darrms_env.observation.perceive` draws, world by world, and its scale.

    ``(G, m, kk, 4)``, or ``(G, m, kk, 0)`` when the sensors are exact (nothing is drawn).
    """
    kk = min(cfg.k_slots, m - 1) if m >= 2 else 0
    if not (kk and (cfg.pos_noise_std > 0 or cfg.vel_noise_std > 0)):
        return np.empty((g, m, kk, 0)), observation.noise_scale(cfg)
    noise = np.empty((g, m, kk, 4))
    for w, r in enumerate(rngs):
        r.standard_normal(out=noise[w])
    return noise, observation.noise_scale(cfg)


class Moved(NamedTuple):
    """One step of ``G`` worlds' ``m`` living agents, before the optional rewards and the ends (:func:`world_step`)."""

    after: np.ndarray  # (G, m, 4) states
    proximity: proximity.Proximity
    goal_dist: np.ndarray  # (G, m) m
    base_reward: np.ndarray  # (G, m) rewards.base_reward
    perception: observation.Perception


def world_step(
    cfg: DarrmsConfig,
    before: np.ndarray,
    controls: np.ndarray,
    goals: np.ndarray,
    radii: np.ndarray,
    prev_dist: np.ndarray,
    noncoop: np.ndarray,
    world_ids: np.ndarray,
    rngs: Sequence[np.random.Generator],
) -> Moved:
    """Integrate, collide, arrive, reward and perceive: one compiled call for dense worlds.

    ``prev_dist`` ``(G, m)`` are the goal distances before the step (progress is
    their decrease). Large worlds, or numba off, run the same kernels one by one.
    """
    g, m = before.shape[:2]
    if not ENABLED or m >= proximity.KDTREE_MIN_AGENTS:
        after = dynamics_step(before, controls, dynamics.ControlBounds.from_config(cfg), cfg.dt)
        prox = proximity_check(before[..., XY], after[..., XY], cfg.collision_distance, cfg.v_max * cfg.dt)
        goal_dist = np.hypot(goals[..., X] - after[..., X], goals[..., Y] - after[..., Y])
        base = rewards.base_reward(
            prev_dist - goal_dist,
            goal_dist <= cfg.goal_tolerance,
            prox.collided,
            radii,
            rewards.BaseWeights.from_config(cfg),
        )
        return Moved(after, prox, goal_dist, base, perceive(cfg, after, goals, radii, noncoop, world_ids, rngs))
    params, low, high = _packed(cfg)
    noise, scale = _noise(cfg, rngs, g, m)
    out = _world_step(
        before, controls, goals, radii, prev_dist, noncoop, world_ids, noise, params, cfg.k_slots, low, high, scale
    )
    return Moved(out[0], proximity.Proximity(*out[1:4]), out[4], out[5], observation.Perception(*out[6:]))


@lru_cache(maxsize=64)
def _packed(cfg: DarrmsConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compiled step's scalars in one array (one argument to pass, not fourteen), and the observation bounds."""
    params = np.array(
        [*dynamics.ControlBounds.from_config(cfg), cfg.dt, cfg.collision_distance, cfg.r_obs]
        + [*rewards.BaseWeights.from_config(cfg), cfg.goal_tolerance]
    )
    return (params, *observation.bounds(cfg))


def actuate(u: np.ndarray, cfg: DarrmsConfig, radii: np.ndarray, controls: np.ndarray) -> None:
    """Write :func:`darrms_env.actions.to_physical` of ``u`` ``(B, n, 3)`` into ``radii[:, :n]`` and ``controls[:, :n]``."""
    if not ENABLED:
        phys = actions.to_physical(u, cfg)
        n = u.shape[1]
        radii[:, :n] = phys[..., actions.RADIUS]
        controls[:, :n] = phys[..., : actions.RADIUS]
        return
    _actuate(u, *actions.scales(cfg), radii, controls)


def clip_actions(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """:func:`darrms_env.actions.clip_actions` of ``(n, 3)`` real actions, and whether they were all finite."""
    if not ENABLED:
        return (*actions.clip_actions(raw), bool(np.isfinite(raw).all()))
    return _clip_actions(raw)


# The kernels on their own, compiled where numba is on (else the numpy reference).
dynamics_step, proximity_check, perceive = (
    (compiled_step, compiled_check, compiled_perceive)
    if ENABLED
    else (dynamics.step, proximity.check, observation.perceive)
)
