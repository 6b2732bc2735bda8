"""Seeded planner cases, shared by the latency benchmark and the tests.

The cases are seeded crossings: followers start 25 m from a common centre,
heading for the antipode, so their plans (4 s, as the DARRMS policy runs the
planner) meet; the leader (the non-cooperative agent's prediction, with sigma
growing along the horizon) crosses between them.
"""

from __future__ import annotations

import numpy as np

from darrms_env import DarrmsConfig
from policies.darrms import DarrmsParams
from policies.planning import FollowerSpec, Plan, Trajectory, shift_plan

POLICY = DarrmsParams()
PLANNER = POLICY.planner
"""The planner exactly as the DARRMS policy runs it (20 knots of 0.2 s)."""
KNOT_DT_S = PLANNER.knot_dt_s
REPLAN_KNOTS = round(POLICY.replan_period * DarrmsConfig().dt / KNOT_DT_S)
"""One replanning period (10 env steps = 1 s) in knots: 5 knots of 0.2 s."""


def crossing_case(
    rng: np.random.Generator,
    n_followers: int,
    n_knots: int = PLANNER.n_knots,
    knot_dt_s: float = KNOT_DT_S,
    with_leader: bool = True,
    radius_m: float = 25.0,
) -> tuple[list[FollowerSpec], Trajectory | None]:
    """Followers on a circle heading across it, and a leader crossing between them."""
    base = rng.uniform(0.0, 2.0 * np.pi)
    angles = base + np.arange(n_followers) * 2.0 * np.pi / max(n_followers, 1) + rng.normal(0.0, 0.25, n_followers)
    followers = []
    for i, a in enumerate(angles):
        x0 = np.array(
            [radius_m * np.cos(a), radius_m * np.sin(a), rng.uniform(6.0, 10.0), a + np.pi + rng.normal(0, 0.1)]
        )
        followers.append(FollowerSpec(i, x0, -2.5 * x0[:2] + rng.normal(0.0, 3.0, 2)))
    leader = None
    if with_leader:
        b = base + np.pi / max(n_followers, 1) + rng.normal(0.0, 0.3)
        start = 1.2 * radius_m * np.array([np.cos(b), np.sin(b)])
        heading = -start / np.linalg.norm(start)
        t = knot_dt_s * np.arange(n_knots + 1)
        pos = start + rng.uniform(6.0, 10.0) * t[:, None] * heading
        leader = Trajectory(pos, 0.5 + 0.4 * t)
    return followers, leader


def advance(obstacles: list[Trajectory], steps: int) -> list[Trajectory]:
    """Constant-velocity obstacles ``steps`` knots later (the last velocity extrapolated, sigma held)."""
    out = []
    for t in obstacles:
        vel = t.positions[-1] - t.positions[-2]
        tail = t.positions[-1] + vel * np.arange(1, steps + 1)[:, None]
        sig_tail = np.repeat(t.sigma[-1:], steps)
        out.append(
            Trajectory(
                np.concatenate([t.positions[steps:], tail]),
                np.concatenate([t.sigma[steps:], sig_tail]),
            )
        )
    return out


def single_cases(
    rng: np.random.Generator, count: int, n_obstacles: int, n_knots: int = PLANNER.n_knots, knot_dt_s: float = KNOT_DT_S
) -> list[tuple[np.ndarray, np.ndarray, list[Trajectory]]]:
    """``count`` (x0, goal, obstacles) problems: follower 0 of a crossing, leader + other followers' paths."""
    cases = []
    for _ in range(count):
        followers, leader = crossing_case(rng, n_obstacles + 1, n_knots, knot_dt_s)
        trajs: list[Trajectory] = []
        if n_obstacles >= 1 and leader is not None:
            trajs.append(leader)
        for f in followers[1:n_obstacles]:
            # Another follower driving straight at its current speed and heading.
            t = knot_dt_s * np.arange(n_knots + 1)[:, None]
            trajs.append(Trajectory.certain(f.x0[:2] + f.x0[2] * t * np.array([np.cos(f.x0[3]), np.sin(f.x0[3])])))
        me = followers[0]
        cases.append((me.x0, me.goal, trajs))
    return cases


def one_period_later(
    followers: list[FollowerSpec], plans: dict[int, Plan], leader: Trajectory | None
) -> tuple[list[FollowerSpec], dict[int, Plan], Trajectory | None]:
    """The same followers one replanning period on: each at its plan's state then (or driven straight
    without a plan), its plan shifted as the warm start, and the leader advanced."""
    later, warm = [], {}
    for i, f in enumerate(followers):
        if i in plans:
            x0 = plans[i].states[REPLAN_KNOTS].copy()
            warm[i] = shift_plan(plans[i], REPLAN_KNOTS)
        else:
            t = REPLAN_KNOTS * KNOT_DT_S
            x0 = f.x0 + np.array([f.x0[2] * t * np.cos(f.x0[3]), f.x0[2] * t * np.sin(f.x0[3]), 0.0, 0.0])
        later.append(FollowerSpec(f.id, x0, f.goal))
    return later, warm, advance([leader], REPLAN_KNOTS)[0] if leader is not None else None
