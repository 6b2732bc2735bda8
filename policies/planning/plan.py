"""Plans and trajectories: the one trajectory type from the prediction to the NLP, the one rollout, shifting.

A :class:`Trajectory` (positions ``(N+1, 2)`` and per-knot sigma ``(N+1,)``) is
what a follower avoids: a leader's prediction or an earlier follower's plan
(sigma 0). It is built once at the boundary and reaches the NLP unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from darrms_env import CONTROL_DIM, ControlBounds, V, goal_seeking_control, rk4, saturate
from darrms_env.checks import fail, finite_array, integer
from policies.planning.nlp import layout_for


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Positions ``(N+1, 2)`` and per-knot position sigma ``(N+1,)`` in metres, read-only."""

    positions: np.ndarray
    sigma: np.ndarray

    def __post_init__(self) -> None:
        pos = finite_array("trajectory positions", self.positions, (None, 2)).copy()
        sig = finite_array("trajectory sigma", self.sigma, (pos.shape[0],)).copy()
        if pos.shape[0] < 2:
            fail("trajectory positions shape", pos.shape, "(N+1, 2) with N >= 1")
        if np.any(sig < 0):
            fail("trajectory sigma", sig, "sigma >= 0")
        for arr in (pos, sig):
            arr.flags.writeable = False
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "sigma", sig)

    @classmethod
    def certain(cls, positions: np.ndarray) -> Trajectory:
        """A trajectory known exactly (a teammate's plan): sigma 0."""
        return cls(positions, np.zeros(np.shape(positions)[0]))

    @property
    def n_knots(self) -> int:
        return int(self.positions.shape[0]) - 1

    @property
    def nbytes(self) -> int:
        return int(self.positions.nbytes + self.sigma.nbytes)

    @cached_property
    def boxes(self) -> np.ndarray:
        """``(S, 5)``: lowest x, y, highest x, y and largest sigma of each run of ``RUN_KNOTS`` knots.

        Built once (a trajectory never changes): :func:`keeps_clear` reads
        these instead of the knots of runs that stay far apart."""
        starts = np.arange(0, self.positions.shape[0], RUN_KNOTS)  # the last run may be shorter
        out = np.empty((starts.size, 5))
        out[:, :2] = np.minimum.reduceat(self.positions, starts)
        out[:, 2:4] = np.maximum.reduceat(self.positions, starts)
        out[:, 4] = np.maximum.reduceat(self.sigma, starts)
        out.flags.writeable = False
        return out


RUN_KNOTS = 7
"""Knots per box of :func:`keeps_clear`'s broad phase. On four 16+2 crossings (seed 0), runs of 7 knots let
81 % of the runs of the order-repair checks be settled by their boxes alone; one box per trajectory, 33 %."""


def keeps_clear(
    path: Trajectory, others: Sequence[Trajectory], margin_m: float, kappa: float, first_knot: int = 0
) -> tuple[bool, int]:
    """Whether ``path`` stays farther than ``margin_m + kappa * sigma`` from each of ``others`` at every knot
    from ``first_knot`` on, and the bytes read to tell.

    A dense set checks each standing plan against every earlier player's.
    Most of those pairs never come near: the distance between two runs'
    boxes is a lower bound of every knot distance in the run, so a run
    whose boxes are farther apart than its widest band is clear without
    reading its knots. Only the runs that come closer are compared knot by
    knot, so the answer is exact.

    Counted as distinct data read: a trajectory whose boxes are not built
    yet is read whole once (its boxes come from that read); one already
    boxed costs its boxes and the knots compared. ``path``'s sigma is not
    needed.
    """
    n = path.positions.shape[0]
    boxes, path_boxed = _boxes(path)
    read = np.zeros(n, dtype=bool)  # path's knots compared so far
    nbytes, clear = 0, True
    for other in others:
        if other.positions.shape[0] != n:
            fail("trajectory knots", other.positions.shape[0], f"the checked path's {n}")
        theirs, other_boxed = _boxes(other)
        near = _box_distance(boxes, theirs) <= margin_m + kappa * theirs[:, 4]
        if not near.any():  # most pairs of a dense set: settled by the boxes alone
            nbytes += theirs.nbytes if other_boxed else other.nbytes
            continue
        knots = np.flatnonzero(np.repeat(near, RUN_KNOTS)[:n])
        knots = knots[knots >= first_knot]
        read[knots] = True
        per_knot = other.positions.itemsize * 2 + other.sigma.itemsize
        nbytes += (theirs.nbytes + knots.size * per_knot) if other_boxed else other.nbytes
        dist = np.linalg.norm(path.positions[knots] - other.positions[knots], axis=1)
        if np.any(dist <= margin_m + kappa * other.sigma[knots]):
            clear = False
            break
    if path_boxed:
        nbytes += boxes[:, :4].nbytes + int(read.sum()) * path.positions.itemsize * 2
    else:
        nbytes += path.positions.nbytes
    return clear, nbytes


def nearest(ref: Trajectory, others: Sequence[Trajectory], kappa: float, count: int) -> tuple[list[int], int]:
    """The indices, ascending, of the ``count`` of ``others`` whose bands come nearest ``ref``, and the bytes read.

    Nearness is ``min_k |p_k - r_k| - kappa * sigma_k`` over the knots, ties to
    the lower index: the game tree keeps these as a player's obstacles when
    there are more earlier players than slots. Each run's boxes bound the
    nearness of its knots from below. Reading the runs whose bound is below
    the ``count``-th nearest candidate's gives gaps whose ``count``-th
    smallest, ``u``, is an upper bound of the answer's; once every run below
    ``u`` is read too, no unread run can bring a candidate within ``u``, so
    the answer is that of reading everything. Counted as :func:`keeps_clear`
    counts: a trajectory not boxed yet is read whole, a boxed one costs its
    boxes and the runs read; ``ref``'s knots count once.
    """
    n, m = ref.positions.shape[0], len(others)
    if m <= count:
        return list(range(m)), 0
    for other in others:
        if other.positions.shape[0] != n:
            fail("trajectory knots", other.positions.shape[0], f"the reference's {n}")
    ref_boxes, ref_boxed = _boxes(ref)
    built = [_boxes(t) for t in others]
    boxes = np.stack([b for b, _ in built])
    bounds = _box_distance(ref_boxes, boxes) - kappa * boxes[..., 4]  # (m, runs)
    exact = np.full(m, np.inf)
    read = np.zeros(n, dtype=bool)  # ref's knots compared so far
    nbytes = 0
    whole = [i for i, (_, was_boxed) in enumerate(built) if not was_boxed]
    if whole:  # read whole (their boxes come from this read): every run at once
        bounds[whole] = -np.inf
    per_knot = 3 * ref.positions.itemsize  # a candidate knot's position and sigma

    def read_runs(below: float) -> None:
        nonlocal nbytes
        for i in np.flatnonzero((bounds <= below).any(axis=1)).tolist():
            knots = np.repeat(bounds[i] <= below, RUN_KNOTS)[:n]
            other = others[i]
            near = np.linalg.norm(other.positions[knots] - ref.positions[knots], axis=-1) - kappa * other.sigma[knots]
            exact[i] = min(exact[i], float(near.min()))
            nbytes += int(knots.sum()) * per_knot
            read[knots] = True
            bounds[i, bounds[i] <= below] = np.inf  # read

    read_runs(-np.inf)  # the trajectories read whole
    nbytes += sum(boxes[i].nbytes for i, (_, was_boxed) in enumerate(built) if was_boxed)
    read_runs(float(np.partition(np.minimum(bounds.min(axis=1), exact), count - 1)[count - 1]))
    u = float(np.partition(exact, count - 1)[count - 1])
    read_runs(u)
    known = np.flatnonzero(exact <= u)
    picked = sorted(known[np.lexsort((known, exact[known]))][:count].tolist())
    nbytes += (
        ref_boxes[:, :4].nbytes + int(read.sum()) * ref.positions.itemsize * 2 if ref_boxed else ref.positions.nbytes
    )
    return picked, nbytes


def _box_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Run by run, the distance between boxes ``a`` and ``b`` (lowest x, y, highest x, y first): 0 where they
    overlap, and never more than any knot distance of the two runs."""
    gap = np.maximum(np.maximum(a[..., :2] - b[..., 2:4], b[..., :2] - a[..., 2:4]), 0.0)
    return np.hypot(gap[..., 0], gap[..., 1])


def _boxes(t: Trajectory) -> tuple[np.ndarray, bool]:
    """``t``'s boxes, and whether they were built before (then reading them is enough; else they come from
    one read of its knots, which the caller counts)."""
    built = "boxes" in vars(t)
    return t.boxes, built


@dataclass(frozen=True)
class Plan:
    """A follower's planned trajectory over the horizon; never changed once built.

    ``states`` is ``(N+1, 4)`` with ``states[0] = x0`` and unwrapped heading;
    ``controls`` is ``(N, 2)``. ``min_clearance_m`` is the smallest centre
    distance to an active obstacle over knots 1..N (``inf`` without any);
    ``min_margin_m`` is that distance minus the required one (negative means
    the safety distance is violated, which only a slacked or fallback plan
    can do). ``lam_x``/``lam_g`` are the solver's multipliers, kept for
    backends that warm-start from them.
    """

    states: np.ndarray
    controls: np.ndarray
    knot_dt_s: float
    cost: float
    success: bool
    fallback: bool = False
    iterations: int = 0
    min_clearance_m: float = math.inf
    min_margin_m: float = math.inf
    max_slack: float = 0.0
    status: str = ""
    lam_g: np.ndarray | None = field(default=None, repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)

    def positions(self) -> np.ndarray:
        """``(N+1, 2)`` planned positions, the trajectory later players avoid."""
        return self.states[:, :2]

    def trajectory(self) -> Trajectory:
        """The plan as an obstacle for later players (sigma 0), built once: a plan never changes, and a
        dense set's decision asks for each earlier player's trajectory at every later node."""
        return self._trajectory

    @cached_property
    def _trajectory(self) -> Trajectory:
        return Trajectory.certain(self.positions())

    @property
    def n_knots(self) -> int:
        return int(self.controls.shape[0])


# --------------------------------------------------------------------------
# the one rollout
# --------------------------------------------------------------------------
Law = Callable[[int, np.ndarray], np.ndarray]
"""``(k, state) -> control`` at knot ``k``."""
Advance = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``(state, control) -> (control applied, next state)``."""


def rollout(x0: np.ndarray, law: Law, n_steps: int, advance: Advance) -> tuple[np.ndarray, np.ndarray]:
    """The one rollout loop: ``law`` picks each knot's control, ``advance`` applies it.

    Returns ``(states (n+1, *x0.shape), controls applied (n, ...))``. Every
    numpy rollout of the package (seeds' twins, fallbacks, shifted tails,
    the safety check's candidate paths) is this loop with its own law and step.
    """
    x0 = np.asarray(x0, dtype=float)
    states = np.empty((n_steps + 1, *x0.shape))
    controls: np.ndarray | None = None
    states[0] = x0
    for k in range(n_steps):
        u, states[k + 1] = advance(states[k], law(k, states[k]))
        if controls is None:
            controls = np.empty((n_steps, *np.shape(u)))
        controls[k] = u
    if controls is None:
        controls = np.empty((0, CONTROL_DIM))
    return states, controls


def model_step(bounds: ControlBounds, dt_s: float) -> Advance:
    """One saturated step of the shared model for a single ``(4,)`` state, heading NOT wrapped.

    Heading stays continuous so trajectories are consistent with the
    planner's smooth dynamics constraints.
    """

    def advance(state: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = saturate(state, np.asarray(control, dtype=float), bounds, dt_s)
        nxt = np.asarray(rk4(state, u, dt_s), dtype=float)
        nxt[V] = min(max(nxt[V], 0.0), bounds.v_max)  # as dynamics.step: rounding only
        return u, nxt

    return advance


def coast_step(dt_s: float) -> Advance:
    """The raw model, unsaturated: a shifted plan's tail, whose speed the solver may leave a hair out of bounds."""

    def advance(state: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return control, rk4(state, control, dt_s)

    return advance


def replay(x0: np.ndarray, controls: np.ndarray, bounds: ControlBounds, dt_s: float) -> np.ndarray:
    """Roll controls out through the shared model (saturated, heading unwrapped): ``(len+1, 4)`` states."""
    controls = np.asarray(controls, dtype=float)
    return rollout(x0, lambda k, _s: controls[k], len(controls), model_step(bounds, dt_s))[0]


def rollout_goal_seeking(
    x0: np.ndarray, goal_xy: np.ndarray, bounds: ControlBounds, dt_s: float, n_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Follow :func:`goal_seeking_control` for ``n_steps``: ``(states (n+1, 4), controls (n, 2))``.

    The controls returned are the saturated ones actually applied, so the pair
    satisfies the planner's unsaturated dynamics exactly.
    """
    goal_xy = np.asarray(goal_xy, dtype=float)

    def law(_k: int, s: np.ndarray) -> np.ndarray:
        return np.array(goal_seeking_control(s, goal_xy, bounds))

    return rollout(x0, law, n_steps, model_step(bounds, dt_s))


def shift_plan(plan: Plan, steps: int) -> Plan:
    """The plan advanced by ``steps`` knots (one replanning period), as a warm start.

    The tail coasts (zero acceleration and turn rate, so the speed stays in
    bounds), rolled out through the shared model. Multipliers, when the plan
    has them, are shifted stage by stage too; a solver that can use them
    (sqpmethod, IPOPT in warm-start mode) then starts near the old active set.
    """
    steps = integer("shift_plan steps", steps, 0)
    n = plan.n_knots
    steps = min(steps, n)
    controls = np.zeros_like(plan.controls)
    controls[: n - steps] = plan.controls[steps:]
    states = np.empty_like(plan.states)
    states[: n + 1 - steps] = plan.states[steps:]
    tail, _ = rollout(states[n - steps], lambda k, _s: controls[n - steps + k], steps, coast_step(plan.knot_dt_s))
    states[n - steps :] = tail
    lam_x = lam_g = None
    if plan.lam_x is not None and plan.lam_g is not None:
        lay = layout_for(n, plan.lam_x.size)
        if lay is not None and plan.lam_g.size == lay.n_g:
            lam_x, lam_g = lay.shift_multipliers(plan.lam_x, plan.lam_g, steps)
    return dataclasses.replace(plan, states=states, controls=controls, lam_g=lam_g, lam_x=lam_x)


def advance_plan(plan: Plan, elapsed_s: float) -> Plan:
    """The plan as seen ``elapsed_s`` after it started: knot ``k`` at ``elapsed_s + k * knot_dt_s``.

    Whole knots are :func:`shift_plan`; the rest of a knot is integrated
    through the model under each knot's control, so an odd number of 0.1 s
    steps into 0.2 s knots does not leave the plan half a knot (1.2 m at
    12 m/s) off where the agent flying it will be. Rounding the shift to whole
    knots did, and a standing plan re-stored from it drifted by that much at
    every repair. The controls (a warm start's guess) are those of the knot
    that covers most of each new interval.
    """
    knots = max(float(elapsed_s), 0.0) / plan.knot_dt_s
    whole = int(math.floor(knots + 1e-9))
    frac = knots - whole
    lo = shift_plan(plan, whole)
    if frac < 1e-9 or whole >= plan.n_knots:
        return lo
    tau = frac * plan.knot_dt_s
    coast = np.vstack([lo.controls, np.zeros((1, CONTROL_DIM))])  # the last knot coasts, as shift_plan's tail
    states = np.asarray(rk4(lo.states.T, coast.T, tau), dtype=float).T
    controls = coast[1:] if frac >= 0.5 else lo.controls  # the next knot's controls, coasting at the end
    return dataclasses.replace(lo, states=states, controls=controls)


__all__ = [
    "advance_plan",
    "Plan",
    "Trajectory",
    "coast_step",
    "keeps_clear",
    "model_step",
    "replay",
    "rollout",
    "rollout_goal_seeking",
    "shift_plan",
]
