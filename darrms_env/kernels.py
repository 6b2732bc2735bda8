"""The world's hot kernels compiled (numba); the numpy kernels stay the reference and the fallback.

At a handful of agents a step used to be about a hundred numpy calls on
arrays of 4-16 elements, so call overhead, not arithmetic, was its cost.
:func:`world_step` does a group's whole step (integrate, collide, measure the
goals, the five default reward terms, perceive) in one compiled call, and
:func:`actuate` and :func:`clip_actions` the action side in one each.

No rule is written twice where it can be compiled from its one source:
:func:`darrms_env.compiled.jit` compiles :func:`~darrms_env.dynamics.rhs`,
:func:`~darrms_env.dynamics.rk4`, :func:`~darrms_env.dynamics.saturate`,
:func:`~darrms_env.rewards.base_reward` and
:func:`~darrms_env.observation.ego_frame` themselves. What is restated in
loops (the swept check, the nearest-neighbour slots, the clip, the affine
actuation) mirrors its numpy twin operation for operation, and
``tests/test_kernels.py`` holds every twin to it: on this project's machine
they agree bit for bit (libm's and numpy's sin and cos agree there).
The sensor noise is drawn by numpy in both (:func:`~darrms_env.observation.draw_noise`).

Worlds of :data:`~darrms_env.proximity.KDTREE_MIN_AGENTS` or more agents run
the numpy KD-tree kernels. ``DARRMS_ENV_NUMBA=0`` runs the numpy kernels
throughout (:data:`~darrms_env.compiled.ENABLED`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from darrms_env import actions, checks, compiled, dynamics, observation, proximity, rewards
from darrms_env.compiled import ENABLED, jit
from darrms_env.dynamics import XY, ControlBounds, X, Y
from darrms_env.rewards import BaseWeights

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig

SOURCES_DIGEST = "4f85717b973d03baa0fd44d8b32c75627556bb3da9605093a07f697a2f3112cd"
""":func:`~darrms_env.compiled.sources_digest` of :data:`_SOURCES`. numba re-validates a cached kernel by
this file's text alone, so this line changes whenever a function compiled in does; with a stale digest
the kernels compile uncached (correct, slower) and ``tests/test_kernels.py`` says the digest to write."""
_SOURCES = (actions, compiled, dynamics, observation, rewards)
_CACHED = compiled.sources_digest(_SOURCES) == SOURCES_DIGEST
if ENABLED and not _CACHED:
    import warnings

    warnings.warn(
        "darrms_env.kernels.SOURCES_DIGEST is stale: its kernels compile without the disk cache", stacklevel=1
    )

_EGO, _SLOT = observation.EGO_DIM, observation.SLOT_DIM
_V, _THETA, _RADIUS = dynamics.V, dynamics.THETA, actions.RADIUS
_LAYOUT = (*ControlBounds._fields, "dt", "collision_distance", "r_obs", "goal_tolerance", *BaseWeights._fields)
"""The config scalars of the compiled step, in one float array (one argument to unbox, not fourteen)."""
_DT, _CD, _R_OBS, _TOL, _W = (
    _LAYOUT.index(name) for name in ("dt", "collision_distance", "r_obs", "goal_tolerance", "w_progress")
)

if ENABLED:  # numba compiles each kernel at its first call (or loads it from its disk cache)
    from darrms_env.compiled import CompiledMath

    def kernel(fn):  # cached only while SOURCES_DIGEST vouches for what it compiles in
        return compiled.kernel(fn, cache=_CACHED)

    _rhs = jit(dynamics.rhs)
    _rk4 = jit(dynamics.rk4, rhs=_rhs)
    _saturate = jit(dynamics.saturate)
    _base_reward = jit(rewards.base_reward)
    _ego_frame = jit(observation.ego_frame)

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
    def _hold(states, controls, n_steps, bounds, dt_s):
        out = np.empty((n_steps + 1, states.shape[0], 4))
        out[0] = states
        for k in range(n_steps):
            out[k + 1] = _advance(out[k], controls, bounds, dt_s)
        return out

    @kernel
    def _check(old, new, collision_distance):
        g, m = new.shape[0], new.shape[1]
        min_sep = np.full((g, m), np.inf)
        collided = np.zeros((g, m), dtype=np.bool_)
        hits = []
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
                    if d < collision_distance:  # found in (world, i, j) order, as proximity.check's pairs
                        hits.append((w, i, j))
                        collided[w, i] = collided[w, j] = True
        pairs = np.empty((len(hits), 3), dtype=np.int64)
        for p, (w, i, j) in enumerate(hits):
            pairs[p, 0], pairs[p, 1], pairs[p, 2] = w, i, j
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
        for w in range(g):
            for i in range(m):
                x, y, v, th = states[w, i, 0], states[w, i, 1], states[w, i, 2], states[w, i, 3]
                c, s = np.cos(th), np.sin(th)
                ex, ey = _ego_frame(goals[w, i, 0] - x, goals[w, i, 1] - y, c, s)
                gd = np.hypot(ex, ey)
                row = obs[w, i]
                row[0], row[1], row[2], row[3] = v, c, s, gd
                row[4], row[5] = (ex / gd, ey / gd) if gd > 0 else (1.0, ey)
                row[6], row[7] = radii[w, i], r_obs
                # The kk nearest within min(r_att, r_obs), nearest first, ties by index (a stable sort's order).
                limit = min(radii[w, i], r_obs)
                found = 0
                for j in range(m if kk else 0):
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
                    rx, ry = states[w, j, 0] - x, states[w, j, 1] - y
                    vj, thj = states[w, j, 2], states[w, j, 3]
                    rvx, rvy = vj * np.cos(thj) - vc, vj * np.sin(thj) - vs
                    if noise.shape[3]:
                        rx += noise[w, i, q, 0] * scale[0]
                        ry += noise[w, i, q, 1] * scale[1]
                        rvx += noise[w, i, q, 2] * scale[2]
                        rvy += noise[w, i, q, 3] * scale[3]
                    px, py = _ego_frame(rx, ry, c, s)
                    base = _EGO + q * _SLOT
                    row[base] = 1.0
                    row[base + 1], row[base + 2] = px, py
                    row[base + 3], row[base + 4] = _ego_frame(rvx, rvy, c, s)
                    row[base + 5] = np.hypot(px, py)
                    row[base + 6] = 1.0 if noncoop[w, j] else 0.0
                    neighbor_ids[w, i, q] = world_ids[w, j]
                    kin = neighbor_kin[w, i, q]
                    kin[0], kin[1], kin[2], kin[3] = x + rx, y + ry, vc + rvx, vs + rvy
                for f in range(row.shape[0]):  # observation._clip_into, on the float32 row
                    row[f] = min(max(row[f], low[f]), high[f])
        return obs, neighbor_ids, num, neighbor_kin

    @kernel
    def _world_step(before, controls, goals, radii, prev_dist, noncoop, world_ids, noise, p, k, low, high, scale):
        g, m = before.shape[0], before.shape[1]
        bounds = ControlBounds(p[0], p[1], p[2], p[3])
        weights = BaseWeights(p[_W], p[_W + 1], p[_W + 2], p[_W + 3], p[_W + 4], p[_W + 5])
        after = _advance(before.reshape(-1, 4), controls.reshape(-1, 2), bounds, p[_DT]).reshape(g, m, 4)
        min_sep, collided, pairs = _check(before, after, p[_CD])
        goal_dist = np.empty((g, m))
        reached = np.empty((g, m), dtype=np.bool_)
        base = np.empty((g, m))
        for w in range(g):
            for i in range(m):
                d = np.hypot(goals[w, i, 0] - after[w, i, 0], goals[w, i, 1] - after[w, i, 1])
                goal_dist[w, i], reached[w, i] = d, d <= p[_TOL]
                base[w, i] = _base_reward(prev_dist[w, i] - d, reached[w, i], collided[w, i], radii[w, i], weights)
        obs, ids, num, kin = _perceive(after, goals, radii, noncoop, world_ids, noise, scale, k, p[_R_OBS], low, high)
        return after, min_sep, collided, pairs, goal_dist, reached, base, obs, ids, num, kin

    @kernel
    def _actuate(u, up, down, offset, radii, controls):
        for w in range(u.shape[0]):
            for i in range(u.shape[1]):
                for j in range(u.shape[2]):  # actions.to_physical, elementwise
                    x = u[w, i, j]
                    phys = x * (up[j] if x >= 0 else down[j]) + offset[j]
                    if j == _RADIUS:
                        radii[w, i] = phys
                    else:
                        controls[w, i, j] = phys

    @kernel
    def _clip_actions(raw):
        u = np.empty(raw.shape)
        clipped = np.zeros(raw.shape[0], dtype=np.bool_)
        finite = True
        for i in range(raw.shape[0]):
            for j in range(raw.shape[1]):
                x = raw[i, j]
                finite &= np.isfinite(x)
                clipped[i] |= abs(x) > 1.0
                u[i, j] = min(max(x, -1.0), 1.0)
        return u, clipped, finite


class Moved(NamedTuple):
    """One step of ``G`` worlds' ``m`` living agents, before the optional rewards and the ends (:func:`world_step`)."""

    after: np.ndarray  # (G, m, 4) states
    proximity: proximity.Proximity
    goal_dist: np.ndarray  # (G, m) m
    reached: np.ndarray  # (G, m) bool: within goal_tolerance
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
    """Integrate, collide, arrive, reward and perceive ``G`` worlds: one compiled call for dense worlds.

    ``prev_dist`` ``(G, m)`` are the goal distances before the step (progress
    is their decrease). Large worlds, or numba off, run the numpy kernels one
    by one, with the same numbers.
    """
    g, m = before.shape[:2]
    params, bounds, weights, low, high, scale = _packed(cfg)
    noise = observation.draw_noise(cfg, rngs, g, m)
    if ENABLED and m < proximity.KDTREE_MIN_AGENTS:
        out = _world_step(
            before, controls, goals, radii, prev_dist, noncoop, world_ids, noise, params, cfg.k_slots, low, high, scale
        )
        return Moved(out[0], proximity.Proximity(*out[1:4]), *out[4:7], observation.Perception(*out[7:]))
    after = dynamics_step(before, controls, bounds, cfg.dt)
    prox = proximity_check(before[..., XY], after[..., XY], cfg.collision_distance, cfg.v_max * cfg.dt)
    goal_dist = np.hypot(goals[..., X] - after[..., X], goals[..., Y] - after[..., Y])
    reached = goal_dist <= cfg.goal_tolerance
    base = rewards.base_reward(prev_dist - goal_dist, reached, prox.collided, radii, weights)
    p = perceive(cfg, after, goals, radii, noncoop, world_ids, rngs, noise)
    return Moved(after, prox, goal_dist, reached, base, p)


@lru_cache(maxsize=64)
def _packed(cfg: DarrmsConfig) -> tuple[np.ndarray, ControlBounds, BaseWeights, np.ndarray, np.ndarray, np.ndarray]:
    """The config as the step takes it: the :data:`_LAYOUT` scalars, bounds, weights, obs bounds, noise scale."""
    params = np.array([float(getattr(cfg, name)) for name in _LAYOUT])
    params.flags.writeable = False
    low, high = observation.bounds(cfg)
    return params, ControlBounds.from_config(cfg), BaseWeights.from_config(cfg), low, high, observation.noise_scale(cfg)


def actuate(u: np.ndarray, cfg: DarrmsConfig, radii: np.ndarray, controls: np.ndarray) -> None:
    """:func:`darrms_env.actions.to_physical` of ``u`` ``(B, n, 3)``, written into ``radii[:, :n]`` and ``controls[:, :n]``."""
    if ENABLED:
        _actuate(u, *actions.scales(cfg), radii, controls)
        return
    phys = actions.scaled(np.asarray(u, dtype=np.float64), cfg)  # clipped by step already: no second check
    radii[:, : u.shape[1]] = phys[..., _RADIUS]
    controls[:, : u.shape[1]] = phys[..., :_RADIUS]


def clip_actions(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """:func:`darrms_env.actions.clip_actions` of ``(n, 3)`` real actions, and whether they were all finite."""
    raw = np.asarray(raw, dtype=np.float64)  # one compiled version; the reference converts alike
    if ENABLED:
        return _clip_actions(raw)
    return (*actions.clip_actions(raw), bool(np.isfinite(raw).all()))


# --- the kernels one by one, with the numpy kernels' signatures --------------------------------------


def compiled_step(states: np.ndarray, controls: np.ndarray, bounds: ControlBounds, dt_s: float) -> np.ndarray:
    """:func:`darrms_env.dynamics.step` for states ``(..., 4)`` and controls ``(..., 2)``."""
    out = _advance(states.reshape(-1, 4), controls.reshape(-1, 2), bounds, dt_s)
    return out.reshape(states.shape)


def hold_controls(
    states: np.ndarray, controls: np.ndarray, n_steps: int, bounds: ControlBounds, dt_s: float
) -> np.ndarray:
    """``(n_steps + 1, c, 4)`` states of ``c`` agents from ``states`` ``(c, 4)``, each holding its control ``(c, 2)``.

    :func:`darrms_env.dynamics.step` ``n_steps`` times, in one compiled call when numba is on: a policy's
    every-step safety check rolls its candidate controls out with it (20 numpy steps cost ~0.5 ms).
    """
    n_steps, dt_s = checks.integer("n_steps", n_steps, 0), checks.real("dt_s", dt_s, 0.0, open_low=True)
    if not isinstance(bounds, ControlBounds):
        checks.fail_type("bounds", bounds, "a ControlBounds (ControlBounds.from_config(cfg))")
    # Checked: a negative n_steps or a bad shape corrupted the compiled kernel's heap.
    states = np.ascontiguousarray(checks.finite_array("states", states), dtype=np.float64)
    controls = np.ascontiguousarray(checks.finite_array("controls", controls), dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != 4:
        checks.fail("states shape", states.shape, "(c, 4): x, y, v, theta of c agents")
    if controls.shape != (states.shape[0], 2):
        checks.fail("controls shape", controls.shape, f"({states.shape[0]}, 2): one control per agent")
    if ENABLED:
        return _hold(states, controls, n_steps, bounds, dt_s)
    out = np.empty((n_steps + 1, *states.shape))
    out[0] = states
    for k in range(n_steps):
        out[k + 1] = dynamics.step(out[k], controls, bounds, dt_s)
    return out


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
    noise: np.ndarray | None = None,
) -> observation.Perception:
    """:func:`darrms_env.observation.perceive`: compiled for dense worlds, the KD-tree kernel for large ones."""
    g, m = states.shape[:2]
    if m >= proximity.KDTREE_MIN_AGENTS:
        return observation.perceive(cfg, states, goals, radii, noncoop, world_ids, rngs, noise)
    noise = observation.draw_noise(cfg, rngs, g, m) if noise is None else noise
    low, high = observation.bounds(cfg)
    scale = observation.noise_scale(cfg)
    return observation.Perception(
        *_perceive(states, goals, radii, noncoop, world_ids, noise, scale, cfg.k_slots, cfg.r_obs, low, high)
    )


dynamics_step, proximity_check, perceive = (
    (compiled_step, compiled_check, compiled_perceive)
    if ENABLED
    else (dynamics.step, proximity.check, observation.perceive)
)
"""Each kernel on its own (a reset's perception, a world too large for the fused step): compiled if on."""
