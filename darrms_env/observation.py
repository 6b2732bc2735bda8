"""The observation: layout, space, construction and decoding, from one table.

The layout tables below build the ``Box`` bounds, the :func:`decode` view and
the README's observation table, so documentation and code cannot drift (the
trap MPE fell into, PettingZoo issues #1185 and #1207).

An agent perceives only agents within ``min(r_att, r_obs)``; those fill the
``K`` slots nearest first, the rest are zeros. Neighbour positions and
velocities carry seeded Gaussian sensor noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from scipy.spatial import cKDTree

from darrms_env.checks import fail, fail_type
from darrms_env.config import DarrmsConfig
from darrms_env.dynamics import THETA, XY, V
from darrms_env.proximity import KDTREE_MIN_AGENTS


class Field(NamedTuple):
    name: str
    unit: str
    meaning: str


EGO_FIELDS = (
    Field("speed", "m/s", "own speed v"),
    Field("cos_heading", "-", "cos of own heading theta (world frame)"),
    Field("sin_heading", "-", "sin of own heading theta (world frame)"),
    Field("goal_distance", "m", "distance to the goal, clipped at goal_clip_m"),
    Field("goal_cos", "-", "cos of the goal's bearing from own heading (ego frame; 1 at the goal)"),
    Field("goal_sin", "-", "sin of the goal's bearing, positive to the left"),
    Field("attention_radius", "m", "current attention radius r_att"),
    Field("sensor_range", "m", "fixed sensor range r_obs"),
)
SLOT_FIELDS = (
    Field("present", "-", "1 if the slot holds a perceived agent, else 0 (and the slot is all zeros)"),
    Field("rel_x", "m", "neighbour position relative to self, ego frame x (noisy)"),
    Field("rel_y", "m", "neighbour position relative to self, ego frame y (noisy)"),
    Field("rel_vx", "m/s", "neighbour velocity relative to self, ego frame x (noisy)"),
    Field("rel_vy", "m/s", "neighbour velocity relative to self, ego frame y (noisy)"),
    Field("distance", "m", "norm of (rel_x, rel_y)"),
    Field("noncoop", "-", "1 if the neighbour is non-cooperative"),
)
EGO_DIM = len(EGO_FIELDS)
SLOT_DIM = len(SLOT_FIELDS)
FLOAT_BYTES = np.dtype(np.float32).itemsize


def obs_dim(cfg: DarrmsConfig) -> int:
    if not isinstance(cfg, DarrmsConfig):
        fail_type("cfg", cfg, "a DarrmsConfig (make_config(...), or an env's .config)")
    return EGO_DIM + cfg.k_slots * SLOT_DIM


@lru_cache(maxsize=64)
def bounds(cfg: DarrmsConfig) -> tuple[np.ndarray, np.ndarray]:
    pos = cfg.r_obs + 6 * cfg.pos_noise_std + 1.0
    vel = 2 * cfg.v_max + 6 * cfg.vel_noise_std + 1.0
    # Bounds a normalising wrapper can use as they are: no field spans orders of magnitude more than it takes.
    ego_lo = [0.0, -1.0, -1.0, 0.0, -1.0, -1.0, cfg.r_min, 0.0]
    ego_hi = [cfg.v_max, 1.0, 1.0, cfg.goal_clip_m, 1.0, 1.0, cfg.r_max, cfg.r_obs]
    slot_lo = [0.0, -pos, -pos, -vel, -vel, 0.0, 0.0]
    slot_hi = [1.0, pos, pos, vel, vel, pos * np.sqrt(2), 1.0]
    low = np.array(ego_lo + slot_lo * cfg.k_slots, dtype=np.float32)
    high = np.array(ego_hi + slot_hi * cfg.k_slots, dtype=np.float32)
    low.flags.writeable = high.flags.writeable = False  # cached: shared by every caller
    return low, high


@lru_cache(maxsize=64)
def departed(cfg: DarrmsConfig) -> np.ndarray:
    """The observation the batched adapters give an agent that has left its world: zeros, but inside the space.

    Every field's low bound is 0 or below except the radius's (``r_min``), so it
    is zeros with the radius at ``r_min``: a spec check, a normaliser or a clip
    built from the bounds sees it as any other observation.
    """
    low, high = bounds(cfg)
    out = np.clip(np.zeros_like(low), low, high)
    out.flags.writeable = False
    return out


def observation_space(cfg: DarrmsConfig) -> spaces.Box:
    low, high = bounds(cfg)
    return spaces.Box(low=low, high=high, dtype=np.float32)


class Perception(NamedTuple):
    """What the observers of ``G`` worlds, ``m`` living agents each, perceived this step."""

    obs: np.ndarray  # (G, m, D) float32
    neighbor_ids: np.ndarray  # (G, m, K) world ids, -1 for empty slots
    num_attended: np.ndarray  # (G, m) filled slots
    neighbor_kin: np.ndarray  # (G, m, K, 4) perceived world-frame x, y, vx, vy (noisy); 0 for empty slots


def _nearest_within(positions: np.ndarray, limits: np.ndarray, k: int, r_obs: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(G, m, k)`` and distances of each point's ``k`` nearest others within its limit.

    Missing neighbours have distance ``inf``. Dense matrix for small ``m``, a
    KD-tree per world for large, so the per-agent cost stays close to flat.
    """
    g, m = positions.shape[:2]
    if m < KDTREE_MIN_AGENTS:
        diff = positions[:, None, :, :] - positions[:, :, None, :]
        d = np.hypot(diff[..., 0], diff[..., 1])
        diag = np.arange(m)
        d[:, diag, diag] = np.inf
        np.copyto(d, np.inf, where=d > limits[..., None])
        kk = min(k, m - 1)
        # The sorted distances are the gathered ones: a sort is cheaper than a three-index gather.
        return np.argsort(d, axis=2, kind="stable")[..., :kk], np.sort(d, axis=2)[..., :kk]
    kq = min(k + 1, m)
    idx = np.empty((g, m, kq - 1), dtype=np.int64)
    dist = np.empty((g, m, kq - 1))
    for w in range(g):
        dw, iw = cKDTree(positions[w]).query(positions[w], k=kq, distance_upper_bound=r_obs)
        # Drop each point's own entry (the query returns it, at distance 0).
        own = iw == np.arange(m)[:, None]
        keep = ~own
        keep[own.sum(axis=1) == 0, -1] = False  # no self hit (coincident points): drop the farthest
        idx[w] = iw[keep].reshape(m, kq - 1)
        dist[w] = dw[keep].reshape(m, kq - 1)
    dist[dist > limits[..., None]] = np.inf
    idx[~np.isfinite(dist)] = 0
    return idx, dist


def perceive(
    cfg: DarrmsConfig,
    states: np.ndarray,
    goals: np.ndarray,
    radii: np.ndarray,
    noncoop: np.ndarray,
    world_ids: np.ndarray,
    rngs: Sequence[np.random.Generator],
    noise: np.ndarray | None = None,
) -> Perception:
    """Observations of ``G`` worlds' ``m`` living agents given their states ``(G, m, 4)``.

    The numpy reference of the compiled perception (:mod:`darrms_env.kernels`),
    and the kernel of worlds too large for it. ``noise`` is this step's
    :func:`draw_noise` (drawn here if not given).
    """
    g, m, k = states.shape[0], states.shape[1], cfg.k_slots
    low, high = bounds(cfg)
    obs = np.zeros((g, m, obs_dim(cfg)), dtype=np.float32)
    c, s = np.cos(states[..., THETA]), np.sin(states[..., THETA])
    obs[..., 0] = states[..., V]
    obs[..., 1], obs[..., 2] = c, s
    gx, gy = ego_frame(goals[..., 0] - states[..., 0], goals[..., 1] - states[..., 1], c, s)
    goal_dist = np.hypot(gx, gy)
    obs[..., 3] = goal_dist
    # The bearing as a unit vector; at the goal itself (distance 0) it reads straight ahead.
    away = goal_dist > 0
    safe = np.where(away, goal_dist, 1.0)
    obs[..., 4] = np.where(away, gx / safe, 1.0)
    obs[..., 5] = gy / safe
    obs[..., 6] = radii
    obs[..., 7] = cfg.r_obs
    neighbor_ids = np.full((g, m, k), -1, dtype=np.int64)
    neighbor_kin = np.zeros((g, m, k, 4))
    if k == 0 or m < 2:
        _clip_into(obs, low, high)
        return Perception(obs, neighbor_ids, np.zeros((g, m), dtype=np.int64), neighbor_kin)

    idx, dist = _nearest_within(states[..., XY], np.minimum(radii, cfg.r_obs), k, cfg.r_obs)
    present = np.isfinite(dist)[..., None]
    kk = idx.shape[2]
    kin = np.empty((g, m, 4))
    kin[..., :2] = states[..., XY]
    kin[..., 2] = states[..., V] * c
    kin[..., 3] = states[..., V] * s
    # Gathers through flat indices into the (G * m) rows: one index array instead of two broadcast ones.
    flat = idx if g == 1 else idx + (m * np.arange(g))[:, None, None]
    rel = kin.reshape(g * m, 4)[flat] - kin[:, :, None, :]  # (G, m, kk, 4) world frame
    noise = draw_noise(cfg, rngs, g, m) if noise is None else noise
    if noise.shape[-1]:
        rel += noise * noise_scale(cfg)
    c, s = c[..., None], s[..., None]
    slots = np.empty((g, m, kk, SLOT_DIM))
    slots[..., 0] = 1.0
    slots[..., 1], slots[..., 2] = ego_frame(rel[..., 0], rel[..., 1], c, s)
    slots[..., 3], slots[..., 4] = ego_frame(rel[..., 2], rel[..., 3], c, s)
    slots[..., 5] = np.hypot(slots[..., 1], slots[..., 2])
    slots[..., 6] = noncoop.reshape(g * m)[flat]
    # Empty slots are +0.0 throughout (a product with False would leave -0.0 where a value was negative).
    obs[..., EGO_DIM : EGO_DIM + kk * SLOT_DIM] = np.where(present, slots, 0.0).reshape(g, m, kk * SLOT_DIM)
    _clip_into(obs, low, high)
    neighbor_ids[..., :kk] = np.where(present[..., 0], np.take(world_ids, flat), -1)
    # The same noisy reading in the world frame, for policies that plan there: no rotation back.
    neighbor_kin[..., :kk, :] = np.where(present, kin[:, :, None, :] + rel, 0.0)
    return Perception(obs, neighbor_ids, present[..., 0].sum(axis=2), neighbor_kin)


def ego_frame(dx: Any, dy: Any, c: Any, s: Any) -> tuple[Any, Any]:
    """A world-frame vector seen from an agent heading ``(c, s) = (cos, sin)``: rotated by minus the heading.

    Plain products and sums, for numpy arrays and the compiled perception's
    scalars alike (:mod:`darrms_env.kernels`), so both round the same way.
    """
    return dx * c + dy * s, -dx * s + dy * c


def draw_noise(cfg: DarrmsConfig, rngs: Sequence[np.random.Generator], g: int, m: int) -> np.ndarray:
    """This step's sensor noise ``(G, m, kk, 4)`` (standard normal), one slot row per possible neighbour.

    Each world draws from its own stream ``rngs[g]``, with the shape it would
    draw alone, so a world's numbers never depend on its batch; ``kk =
    min(K, m - 1)``. Exact sensors draw nothing: ``(G, m, kk, 0)``.
    """
    kk = min(cfg.k_slots, m - 1) if m >= 2 else 0
    if not (kk and (cfg.pos_noise_std > 0 or cfg.vel_noise_std > 0)):
        return np.empty((g, m, kk, 0))
    noise = np.empty((g, m, kk, 4))
    for w, r in enumerate(rngs):
        r.standard_normal(out=noise[w])  # the very numbers normal(size=...) would draw
    return noise


def _clip_into(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> None:
    """In-place clip; np.clip's wrapper costs several ufunc calls on small arrays."""
    np.minimum(np.maximum(x, low, out=x), high, out=x)


@lru_cache(maxsize=64)
def noise_scale(cfg: DarrmsConfig) -> np.ndarray:
    scale = np.array([cfg.pos_noise_std] * 2 + [cfg.vel_noise_std] * 2)
    scale.flags.writeable = False
    return scale


def perception_bytes(num_attended: np.ndarray) -> np.ndarray:
    """Bytes an agent really took in: its ego block plus the filled slots."""
    return (EGO_DIM + SLOT_DIM * num_attended) * FLOAT_BYTES


@dataclass(frozen=True)
class DecodedObservation:
    """A named view of one observation (or a batch, with leading axes)."""

    speed: np.ndarray
    heading: np.ndarray  # rad, world frame
    goal_distance: np.ndarray  # m, clipped at goal_clip_m
    goal_bearing: np.ndarray  # rad, ego frame, positive to the left
    attention_radius: np.ndarray
    sensor_range: np.ndarray
    present: np.ndarray  # (..., K) bool
    rel_pos: np.ndarray  # (..., K, 2) m, ego frame
    rel_vel: np.ndarray  # (..., K, 2) m/s, ego frame
    distance: np.ndarray  # (..., K) m
    noncoop: np.ndarray  # (..., K) bool


def decode(obs: np.ndarray) -> DecodedObservation:
    """Structured view of a flat observation; works for one or a batch."""
    if isinstance(obs, dict):
        fail_type("obs", obs, "one agent's observation (or a batch of them), e.g. decode(observations['coop_0'])")
    obs = np.asarray(obs)
    if obs.ndim == 0 or obs.dtype.kind not in "biuf":
        fail_type("obs", obs, "a real array of one agent's observation (or a batch of them)")
    if obs.shape[-1] < EGO_DIM or (obs.shape[-1] - EGO_DIM) % SLOT_DIM:
        fail("observation last dimension", obs.shape[-1], f"{EGO_DIM} + {SLOT_DIM} * K for K >= 0")
    k = (obs.shape[-1] - EGO_DIM) // SLOT_DIM  # not -1: an empty batch has no size to infer it from
    slots = obs[..., EGO_DIM:].reshape(*obs.shape[:-1], k, SLOT_DIM)
    return DecodedObservation(
        speed=obs[..., 0],
        heading=np.arctan2(obs[..., 2], obs[..., 1]),
        goal_distance=obs[..., 3],
        goal_bearing=np.arctan2(obs[..., 5], obs[..., 4]),
        attention_radius=obs[..., 6],
        sensor_range=obs[..., 7],
        present=slots[..., 0] > 0.5,
        rel_pos=slots[..., 1:3],
        rel_vel=slots[..., 3:5],
        distance=slots[..., 5],
        noncoop=slots[..., 6] > 0.5,
    )


def observation_table(cfg: DarrmsConfig | None = None) -> str:
    """The Markdown table of the observation layout, generated from the space itself."""
    cfg = cfg or DarrmsConfig()
    low, high = bounds(cfg)
    rows = ["| index | name | min | max | unit | meaning |", "|---|---|---|---|---|---|"]
    for i, f in enumerate(EGO_FIELDS):
        rows.append(f"| {i} | {f.name} | {low[i]:g} | {high[i]:g} | {f.unit} | {f.meaning} |")
    for j, f in enumerate(SLOT_FIELDS):
        i = EGO_DIM + j
        lo, hi = (low[i], high[i]) if cfg.k_slots else (np.nan, np.nan)
        rows.append(f"| {EGO_DIM} + {SLOT_DIM}k + {j} | slot[k].{f.name} | {lo:g} | {hi:g} | {f.unit} | {f.meaning} |")
    rows.append(
        f"\nSlots k = 0 .. K-1 (K = {cfg.k_slots} for the defaults; `min(n_agents - 1, 16)` unless "
        f"`k_neighbors` is set), nearest first. Total size {obs_dim(cfg)}, float32."
    )
    return "\n".join(rows)
