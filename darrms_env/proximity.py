"""Collision and separation checks between agents over one step, for a stack of worlds.

The check is swept: each pair's relative motion is taken as linear over the
step and its closest approach is used, so fast agents cannot tunnel through
each other between two samples.

Arrays carry a leading world axis ``(G, m, ...)``: ``G`` worlds with ``m``
living agents each, checked at once (the single env is ``G = 1``). Each
world's numbers are exactly those it would get alone: every operation is
elementwise or reduces within one world.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

KDTREE_MIN_AGENTS = 64  # below this a dense distance matrix is faster than a tree

_NO_PAIRS = np.empty((0, 3), dtype=np.int64)
_NO_PAIRS.flags.writeable = False


class Proximity(NamedTuple):
    min_separation: np.ndarray  # (G, m) closest approach to any other agent this step, m (inf if alone)
    collided: np.ndarray  # (G, m) bool
    pairs: np.ndarray  # (p, 3) colliding (world row g, i, j), i < j, ordered by g then i then j


def closest_approach(r0: np.ndarray, r1: np.ndarray) -> np.ndarray:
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
    """Swept separations of ``G`` worlds' ``m`` agents moving from ``old_xy`` to ``new_xy`` ``(G, m, 2)``."""
    g, m = new_xy.shape[:2]
    if m < 2:
        return Proximity(np.full((g, m), np.inf), np.zeros((g, m), dtype=bool), _NO_PAIRS)
    if m >= KDTREE_MIN_AGENTS:
        return _tree_check(old_xy, new_xy, collision_distance, max_step_m)
    d = closest_approach(old_xy[:, None, :, :] - old_xy[:, :, None, :], new_xy[:, None, :, :] - new_xy[:, :, None, :])
    diag = np.arange(m)
    d[:, diag, diag] = np.inf
    min_sep = d.min(axis=2)
    hit = d < collision_distance
    collided = np.zeros((g, m), dtype=bool)
    if not hit.any():  # the common case: no pair list
        return Proximity(min_sep, collided, _NO_PAIRS)
    pairs = np.column_stack(np.nonzero(np.triu(hit, 1)))
    collided[pairs[:, 0], pairs[:, 1]] = True
    collided[pairs[:, 0], pairs[:, 2]] = True
    return Proximity(min_sep, collided, pairs)


def _tree_check(old_xy: np.ndarray, new_xy: np.ndarray, collision_distance: float, max_step_m: float) -> Proximity:
    """The sparse check of large worlds, one world at a time (a tree per world)."""
    g, m = new_xy.shape[:2]
    min_sep = np.full((g, m), np.inf)
    collided = np.zeros((g, m), dtype=bool)
    found = []
    for w in range(g):
        old, new = old_xy[w], new_xy[w]
        tree = cKDTree(new)
        nearest, _ = tree.query(new, k=2)
        # Exact yet sparse: no agent farther (at the end) than the nearest one plus both
        # agents' whole step can have come closer during the step than the nearest did.
        reach = np.maximum(nearest[:, 1], collision_distance) + 2 * max_step_m
        lists = tree.query_ball_point(new, reach)
        i = np.repeat(np.arange(m), [len(n) for n in lists])
        j = np.concatenate(lists).astype(np.int64)
        other = i != j
        i, j = i[other], j[other]
        d = closest_approach(old[j] - old[i], new[j] - new[i])
        np.minimum.at(min_sep[w], i, d)
        hit = (d < collision_distance) & (i < j)
        if hit.any():
            i, j = i[hit], j[hit]
            order = np.lexsort((j, i))
            found.append(np.column_stack([np.full(len(i), w), i[order], j[order]]))
    if not found:
        return Proximity(min_sep, collided, _NO_PAIRS)
    pairs = np.concatenate(found)
    collided[pairs[:, 0], pairs[:, 1]] = True
    collided[pairs[:, 0], pairs[:, 2]] = True
    return Proximity(min_sep, collided, pairs)
