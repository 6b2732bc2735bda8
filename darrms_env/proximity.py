"""Collision and separation checks between agents over one step.

The check is swept: each pair's relative motion is taken as linear over the
step and its closest approach is used, so fast agents cannot tunnel through
each other between two samples.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

KDTREE_MIN_AGENTS = 64  # below this a dense distance matrix is faster than a tree

_NO_PAIRS = np.empty((0, 2), dtype=np.int64)
_NO_PAIRS.flags.writeable = False


class Proximity(NamedTuple):
    min_separation: np.ndarray  # (m,) closest approach to any other agent this step, m (inf if alone)
    collided: np.ndarray  # (m,) bool
    pairs: np.ndarray  # (p, 2) colliding index pairs, i < j


def _closest_approach(r0: np.ndarray, r1: np.ndarray) -> np.ndarray:
    """Minimum norm of ``r0 + t (r1 - r0)`` for t in [0, 1], over the last axis."""
    dr = r1 - r0
    den = (dr * dr).sum(axis=-1)
    t = (r0 * dr).sum(axis=-1)
    np.divide(-t, den, out=t, where=den > 0)
    t[den <= 0] = 0.0
    np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
    closest = r0 + t[..., None] * dr
    return np.sqrt((closest * closest).sum(axis=-1))


def check(old_xy: np.ndarray, new_xy: np.ndarray, collision_distance: float, max_step_m: float) -> Proximity:
    """Swept separations of ``m`` agents moving from ``old_xy`` to ``new_xy``."""
    m = len(new_xy)
    if m < 2:
        return Proximity(np.full(m, np.inf), np.zeros(m, dtype=bool), _NO_PAIRS)
    if m < KDTREE_MIN_AGENTS:
        d = _closest_approach(old_xy[None, :, :] - old_xy[:, None, :], new_xy[None, :, :] - new_xy[:, None, :])
        d[np.arange(m), np.arange(m)] = np.inf
        min_sep = d.min(axis=1)
        hit = d < collision_distance
        if hit.any():  # rare: only then build the pair list
            i, j = np.nonzero(np.triu(hit, 1))
            pairs = np.column_stack([i, j])
        else:
            pairs = _NO_PAIRS
    else:
        tree = cKDTree(new_xy)
        nearest, _ = tree.query(new_xy, k=2)
        # Exact yet sparse: no agent farther (at the end) than the nearest one plus both
        # agents' whole step can have come closer during the step than the nearest did.
        reach = np.maximum(nearest[:, 1], collision_distance) + 2 * max_step_m
        lists = tree.query_ball_point(new_xy, reach)
        i = np.repeat(np.arange(m), [len(n) for n in lists])
        j = np.concatenate(lists).astype(np.int64)
        other = i != j
        i, j = i[other], j[other]
        d = _closest_approach(old_xy[j] - old_xy[i], new_xy[j] - new_xy[i])
        min_sep = np.full(m, np.inf)
        np.minimum.at(min_sep, i, d)
        hit = (d < collision_distance) & (i < j)
        pairs = np.column_stack([i[hit], j[hit]]) if hit.any() else _NO_PAIRS
    collided = np.zeros(m, dtype=bool)
    collided[pairs.ravel()] = True
    return Proximity(min_sep, collided, pairs)
