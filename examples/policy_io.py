"""What both training examples share: a fixed input scale, saving the policy as weights, and the result table.

A trained actor is a plain MLP on the raw observation whose first three outputs
are the deterministic action in [-1, 1]. The examples train on observations
divided by a fixed per-feature scale (the Box bound, capped at twice R_max, so
the 10 km goal bound does not flatten the goal signal) and fold that scale into
the first layer when saving, so the file needs no normaliser.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import darrms_env
from darrms_env.env import STATE_FIELDS

Layers = list[tuple[np.ndarray, np.ndarray]]

NEAR_M = 50.0  # a closing neighbour within this counts as "near"
FAR_M = 100.0  # no one within this counts as "alone"


def input_scale(overrides: dict[str, Any]) -> np.ndarray:
    """Per-feature divisor of the observation: its Box bound, capped at 2 * R_max, never below 1."""
    env = darrms_env.parallel_env(**overrides)
    space = env.observation_space(env.possible_agents[0])
    bound = np.maximum(np.abs(space.low), np.abs(space.high)).astype(np.float64)
    return np.clip(bound, 1.0, 2.0 * env.config.r_max)


def fold_input_scale(layers: Layers, scale: np.ndarray) -> Layers:
    """The same MLP taking the raw observation: ``W0 @ (x / s) == (W0 / s) @ x``."""
    (w0, b0), *rest = layers
    return [(np.asarray(w0, np.float64) / scale[None, :], np.asarray(b0, np.float64)), *rest]


def save_policy(path: str | Path, layers: Layers, activation: str, meta: dict[str, Any]) -> Path:
    """Weights only, through ``policies.learned`` when it is there (else the same ``.npz`` layout)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        from policies.learned import save_mlp
    except ImportError:
        arrays = {}
        for i, (w, b) in enumerate(layers):
            arrays[f"W{i}"], arrays[f"b{i}"] = np.asarray(w, np.float32), np.asarray(b, np.float32)
        np.savez(path, **arrays, meta=json.dumps({**meta, "activation": activation}))
        return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")
    save_mlp(path, layers, activation=activation, meta=meta)
    return path


def load_policy(path: str | Path) -> tuple[Layers, str, dict[str, Any]]:
    """Read a saved policy back (``allow_pickle=False``: weights only)."""
    with np.load(path, allow_pickle=False) as f:
        meta = json.loads(str(f["meta"]))
        n = sum(1 for k in f.files if k.startswith("W"))
        layers = [(f[f"W{i}"].astype(np.float64), f[f"b{i}"].astype(np.float64)) for i in range(n)]
    return layers, meta.get("activation", "tanh"), meta


def act(layers: Layers, activation: str, obs: np.ndarray) -> np.ndarray:
    """Deterministic actions ``(n, 3)`` for observations ``(n, D)``."""
    f = np.tanh if activation == "tanh" else (lambda z: np.maximum(z, 0.0))
    h = np.asarray(obs, np.float64)
    for i, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if i < len(layers) - 1:
            h = f(h)
    return np.clip(h[:, : darrms_env.ACTION_DIM], -1.0, 1.0).astype(np.float32)


def _near_far(state: np.ndarray, coop: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """For each coop agent: a closing live agent within NEAR_M; no live agent within FAR_M."""
    s = state.reshape(-1, len(STATE_FIELDS))
    col = {k: i for i, k in enumerate(STATE_FIELDS)}
    pos = s[:, [col["x"], col["y"]]]
    vel = s[:, [col["v"]]] * s[:, [col["cos_heading"], col["sin_heading"]]]
    alive = s[:, col["alive"]] > 0.5
    near, far = np.zeros(len(coop), bool), np.zeros(len(coop), bool)
    for k, i in enumerate(coop):
        others = alive.copy()
        others[i] = False
        dp, dv = pos[others] - pos[i], vel[others] - vel[i]
        dist = np.linalg.norm(dp, axis=1)
        closing = np.einsum("ij,ij->i", dp, dv) < 0.0
        near[k] = bool(np.any((dist < NEAR_M) & closing))
        far[k] = not np.any(dist < FAR_M)
    return near, far


def evaluate(path: str | Path, overrides: dict[str, Any], episodes: int = 20, seed: int = 10_000) -> dict[str, float]:
    """The saved policy, deterministic, on ``episodes`` seeded worlds: the table's numbers."""
    layers, activation, _ = load_policy(path)
    env = darrms_env.parallel_env(**overrides)
    cfg = env.config
    returns, reached, collided, r_near, r_far = [], [], [], [], []
    for ep in range(episodes):
        obs, infos = env.reset(seed=seed + ep)
        total = dict.fromkeys(env.agents, 0.0)
        last = dict(infos)
        index = {a: i for i, a in enumerate(env.possible_agents)}
        while env.agents:
            agents = list(env.agents)
            u = act(layers, activation, np.stack([obs[a] for a in agents]))
            near, far = _near_far(env.state(), [index[a] for a in agents])
            radius = darrms_env.to_physical(u, cfg)[:, 2]
            r_near += radius[near].tolist()
            r_far += radius[far].tolist()
            obs, rew, _, _, infos = env.step(dict(zip(agents, u, strict=True)))
            for a in agents:
                total[a] += rew.get(a, 0.0)
            last.update(infos)
        returns += list(total.values())
        reached += [bool(last[a]["reached_goal"]) for a in total]
        collided += [bool(last[a]["collided"]) for a in total]
    mean = lambda x: float(np.mean(x)) if len(x) else float("nan")  # noqa: E731
    return {
        "episodes": episodes,
        "return": mean(returns),
        "reach_rate": mean(reached),
        "collision_rate": mean(collided),
        "radius_near_m": mean(r_near),
        "radius_alone_m": mean(r_far),
        "near_steps": len(r_near),
        "alone_steps": len(r_far),
    }


def print_table(row: dict[str, float], title: str) -> None:
    """A small markdown table of :func:`evaluate`'s numbers."""
    keys = ["return", "reach_rate", "collision_rate", "radius_near_m", "radius_alone_m", "near_steps", "alone_steps"]
    print(f"\n{title} ({row['episodes']} episodes, deterministic policy)")
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    print("| " + " | ".join(f"{row[k]:.3f}" if isinstance(row[k], float) else str(row[k]) for k in keys) + " |")
    near, far = row["radius_near_m"], row["radius_alone_m"]
    if np.isfinite(near) and np.isfinite(far) and far > 0:
        print(f"radius near / alone = {near / far:.2f}")
