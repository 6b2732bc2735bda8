"""One follower's trajectory problem in the Stackelberg game (DESIGN.md §4, step 5).

A follower plans ``N`` knots of ``knot_dt_s`` ahead. It tracks its goal with
little control effort, and keeps clear of every earlier player's trajectory:
the leader (the non-cooperative agent's prediction, with its per-knot
uncertainty ``sigma``) and the followers that played before it.

The NLP, in stage order (so that fatrop can detect the OCP structure)::

    w = [x_0, u_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N]

    min  sum_k  w_goal * huber(p_k - goal) + w_accel * a_k^2 + w_turn * omega_k^2
                + w_speed * (v_k - v_max)^2 + slack_weight * sum_j s_kj
         + w_terminal * huber(p_N - goal)
    s.t. x_0 = x0,  x_{k+1} = rk4(x_k, u_k, knot_dt)           (darrms_env.dynamics)
         (||p_k - o_jk||^2 - r_jk^2) / (2 r_jk) + s_kj >= 0,   r_jk = d_safe + kappa * sigma_jk
         a_min <= a <= a_max,  |omega| <= omega_max,  0 <= v <= v_max,  s >= 0

for every active obstacle j (inactive ones are dropped; there is one compiled
solver per obstacle count). Dividing the squared-distance row by ``2 r`` leaves
its feasible set alone but gives it unit slope at the boundary, so the slack is
in metres; with the raw squared row the multipliers near ``slack_weight`` made
the Lagrangian so indefinite that IPOPT stalled for 100 iterations on
colliding initial guesses.

``huber`` is the pseudo-Huber distance ``sqrt(|e|^2 + delta^2) - delta``: it is
smooth at the goal and grows linearly far from it, so a goal 300 m away does
not swamp the safety terms the way a squared error would. The L1 slack keeps
every problem feasible (an exact penalty once ``slack_weight`` exceeds the
constraint multipliers); a plan that needed slack reports it through
``max_slack`` and a negative ``min_margin_m``.

The dynamics come from :func:`darrms_env.dynamics.rk4`, the same code the
simulator runs; the step length, bounds and weights are NLP parameters, so
one compiled solver per ``(n_knots, number of obstacles, backend, max_iter,
tol, jit)`` serves every follower, config and episode.

Initial guesses matter more than the backend: every solve starts from the
cheapest (by the true penalised cost) of eleven goal-seeking rollouts aimed
off to either side of the goal, at two speeds or braking, and of the warm
plans given. A single goal-seeking guess through an obstacle left 10-20 % of
random crossing solves in slack-paying local minima or at the iteration cap.

Backends (benchmarks/planner_latency.py): fatrop is the default, the fastest
(about 1-2 ms for a warm solve) and, with IPOPT, the most robust (no fallback
in 430 search-tree solves, where sqpmethod fell back 8 times). fatrop's
``structure_detection="auto"`` needs the decision vector in stage order, each
stage's gap row ``x_{k+1} - F(x_k, u_k)`` (that sign; the other one only
fails at solve time) before its path rows, and an ``equality`` flag per row;
slacks ride along as stage controls. It ignores dual warm starts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from darrms_env import (
    CONTROL_DIM,
    STATE_DIM,
    ControlBounds,
    DarrmsConfig,
    casadi_law,
    casadi_math,
    goal_seeking_control,
    rk4,
    saturate,
)

BACKENDS = ("ipopt", "fatrop", "sqpmethod")
DUAL_WARM_START = frozenset({"ipopt", "sqpmethod"})
"""Backends that start from given multipliers; fatrop ignores them, so they are neither kept nor sent."""


# --------------------------------------------------------------------------
# configuration and results
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerConfig:
    """Every knob of the follower planner, with its unit.

    Attributes:
        n_knots: control intervals N over the horizon.
        knot_dt_s: length of one interval (N * knot_dt_s is the horizon, 5 s).
        d_safe_m: required centre distance to another player (2 * body radius
            of 2 m plus a 2 m margin).
        kappa: inflation of the required distance per metre of the leader's
            prediction sigma: ``d_safe_m + kappa * sigma``.
        max_obstacles: most earlier players one problem may avoid; more
            raise ``ValueError``. A solver is compiled per count of active
            obstacles 0..max_obstacles, so empty slots cost nothing.
        w_goal: weight per knot on the pseudo-Huber distance to the goal [1/m].
        w_terminal: extra weight on the last knot's distance to the goal [1/m].
        goal_delta_m: pseudo-Huber smoothing length.
        w_accel: weight on a^2 per knot [s^4/m^2].
        w_turn: weight on omega^2 per knot [s^2].
        w_speed: weight on (v - v_max)^2 per knot, a nudge against dawdling.
        slack_weight: L1 penalty per metre (per knot and slot) of safety
            slack. It must exceed the safety multipliers for the penalty to be
            exact; 1000 is far above the ~1-25 seen on crossing cases.
        backend: ``fatrop`` (default: fastest, and as robust as IPOPT on
            the random crossing cases of benchmarks/planner_latency.py),
            ``ipopt`` or ``sqpmethod`` (with qrqp).
        max_iter: iteration cap of the NLP solver.
        tol: convergence tolerance of the NLP solver.
        jit: compile the NLP's functions to C (needs a C compiler; a few
            seconds per problem shape, once per process).
    """

    n_knots: int = 20
    knot_dt_s: float = 0.25
    d_safe_m: float = 6.0
    kappa: float = 1.0
    max_obstacles: int = 4
    w_goal: float = 1.0
    w_terminal: float = 5.0
    goal_delta_m: float = 5.0
    w_accel: float = 0.05
    w_turn: float = 0.5
    w_speed: float = 0.01
    slack_weight: float = 300.0
    backend: str = "fatrop"
    max_iter: int = 100
    tol: float = 1.0e-6
    jit: bool = False

    def __post_init__(self) -> None:
        _check_int("n_knots", self.n_knots, 2, 500)
        _check_int("max_obstacles", self.max_obstacles, 0, 64)
        _check_int("max_iter", self.max_iter, 1, 100_000)
        for name, low in (
            ("knot_dt_s", 1e-3),
            ("d_safe_m", 0.0),
            ("kappa", 0.0),
            ("w_goal", 0.0),
            ("w_terminal", 0.0),
            ("goal_delta_m", 1e-3),
            ("w_accel", 0.0),
            ("w_turn", 0.0),
            ("w_speed", 0.0),
            ("slack_weight", 0.0),
            ("tol", 1e-12),
        ):
            _check_real(name, getattr(self, name), low)
        if not isinstance(self.jit, bool):
            raise ValueError(f"planner parameter 'jit' = {self.jit!r} is not allowed; allowed: True or False")
        if self.backend not in BACKENDS:
            raise ValueError(
                f"planner parameter 'backend' = {self.backend!r} is not allowed; allowed: {list(BACKENDS)}"
            )

    @property
    def horizon_s(self) -> float:
        return self.n_knots * self.knot_dt_s

    def replace(self, **changes: Any) -> PlannerConfig:
        return dataclasses.replace(self, **changes)


@dataclass
class Plan:
    """A follower's planned trajectory over the horizon.

    ``states`` is ``(N+1, 4)`` with ``states[0] = x0`` and unwrapped heading;
    ``controls`` is ``(N, 2)``. ``min_clearance_m`` is the smallest centre
    distance to an active obstacle over knots 1..N (``inf`` without any);
    ``min_margin_m`` is that distance minus the required one (negative means
    the safety distance is violated, which only a slacked or fallback plan
    can do).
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

    @property
    def n_knots(self) -> int:
        return int(self.controls.shape[0])


@dataclass
class ObstacleSet:
    """Trajectories of earlier players, as the planner avoids them.

    ``positions`` is ``(M, N+1, 2)``, ``sigma`` is ``(M, N+1)`` metres of
    position uncertainty per knot (0 for a teammate's plan), ``active`` is
    ``(M,)`` booleans; inactive trajectories are ignored.
    """

    positions: np.ndarray
    sigma: np.ndarray
    active: np.ndarray

    @classmethod
    def empty(cls, n_knots: int) -> ObstacleSet:
        return cls(np.zeros((0, n_knots + 1, 2)), np.zeros((0, n_knots + 1)), np.zeros(0, dtype=bool))

    @classmethod
    def from_trajectories(cls, trajectories: list[tuple[np.ndarray, np.ndarray | None]], n_knots: int) -> ObstacleSet:
        """Stack ``(positions (N+1, 2), sigma (N+1,) or None)`` pairs; ``None`` means sigma 0."""
        if not trajectories:
            return cls.empty(n_knots)
        pos = np.stack([np.asarray(p, dtype=float) for p, _ in trajectories])
        sig = np.stack([np.zeros(pos.shape[1]) if s is None else np.asarray(s, dtype=float) for _, s in trajectories])
        return cls(pos, sig, np.ones(len(trajectories), dtype=bool))

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])


@dataclass
class PlannerStats:
    """Deterministic counters of what the planner really did (DESIGN.md §5)."""

    solves: int = 0
    solver_iterations: int = 0
    fallbacks: int = 0
    bytes_processed: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------
# the cheap strategy gamma_opt, also the blind initial guess
# --------------------------------------------------------------------------
def rollout(x0: np.ndarray, controls: np.ndarray, bounds: ControlBounds, dt_s: float) -> np.ndarray:
    """Roll controls out through the shared model; saturated, heading NOT wrapped.

    Returns ``(len(controls)+1, 4)`` states. Heading stays continuous so the
    result is consistent with the planner's smooth dynamics constraints.
    """
    states = np.empty((len(controls) + 1, STATE_DIM))
    states[0] = x0
    for k, u in enumerate(controls):
        states[k + 1] = _step_one(states[k], u, bounds, dt_s)
    return states


def _step_one(state: np.ndarray, control: np.ndarray, bounds: ControlBounds, dt_s: float) -> np.ndarray:
    """One saturated step of the shared model for a single ``(4,)`` state, heading unwrapped."""
    s = np.asarray(state, dtype=float)
    nxt = np.asarray(rk4(s, saturate(s, np.asarray(control, dtype=float), bounds, dt_s), dt_s), dtype=float)
    nxt[2] = min(max(nxt[2], 0.0), bounds.v_max)  # as dynamics.step: rounding only
    return nxt


def rollout_goal_seeking(
    x0: np.ndarray, goal_xy: np.ndarray, bounds: ControlBounds, dt_s: float, n_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Follow :func:`goal_seeking_control` for ``n_steps``: ``(states (n+1, 4), controls (n, 2))``.

    The controls returned are the saturated ones actually applied, so the pair
    satisfies the planner's unsaturated dynamics exactly.
    """
    x0 = np.asarray(x0, dtype=float)
    goal_xy = np.asarray(goal_xy, dtype=float)
    states = np.empty((n_steps + 1, STATE_DIM))
    controls = np.empty((n_steps, CONTROL_DIM))
    states[0] = x0
    for k in range(n_steps):
        a, w = goal_seeking_control(states[k], goal_xy, bounds)
        controls[k] = saturate(states[k], np.array([a, w]), bounds, dt_s)
        states[k + 1] = _step_one(states[k], controls[k], bounds, dt_s)
    return states, controls


def shift_plan(plan: Plan, steps: int) -> Plan:
    """The plan advanced by ``steps`` knots (one replanning period), as a warm start.

    The tail coasts (zero acceleration and turn rate, so the speed stays in
    bounds), rolled out through the shared model. Multipliers, when the plan
    has them, are shifted stage by stage too; a solver that can use them
    (sqpmethod, IPOPT in warm-start mode) then starts near the old active set.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ValueError(f"shift_plan parameter 'steps' = {steps!r} is not allowed; allowed: integer >= 0")
    n = plan.n_knots
    steps = int(min(steps, n))
    controls = np.zeros_like(plan.controls)
    controls[: n - steps] = plan.controls[steps:]
    states = np.empty_like(plan.states)
    states[: n + 1 - steps] = plan.states[steps:]
    for k in range(n - steps, n):
        states[k + 1] = rk4(states[k], controls[k], plan.knot_dt_s)
    lam_x = lam_g = None
    if plan.lam_x is not None and plan.lam_g is not None:
        lay = _layout_for(n, plan.lam_x.size)
        if lay is not None and plan.lam_g.size == lay.n_g:
            lam_x, lam_g = lay.shift_multipliers(plan.lam_x, plan.lam_g, steps)
    return dataclasses.replace(plan, states=states, controls=controls, lam_g=lam_g, lam_x=lam_x)


# --------------------------------------------------------------------------
# the compiled NLP
# --------------------------------------------------------------------------
SCALARS = (
    "knot_dt_s",
    "v_max",
    "a_min",
    "a_max",
    "omega_max",
    "w_goal",
    "w_terminal",
    "goal_delta_m",
    "w_accel",
    "w_turn",
    "w_speed",
    "slack_weight",
)
"""Scalar NLP parameters, in order, after ``x0`` (4) and ``goal`` (2)."""

SEED_HEADING_OFFSETS = (0.0, 0.5, -0.5, 1.0, -1.0)
SEED_SPEED_FRACS = (1.0, 0.5)
"""Seed candidates: the goal-seeking law aimed off to either side, at two speeds, plus a hard brake."""


@dataclass(frozen=True)
class _Layout:
    """Index maps of the stage-ordered decision, constraint and parameter vectors.

    Decision: ``[x_0, u_0, x_1, u_1, s_1, ..., x_N, s_N]``. Constraints:
    ``[gap_0, x0 row, gap_1, safety_1, ..., gap_{N-1}, safety_{N-1}, safety_N]``.
    Parameters: ``[x0 (4), goal (2), SCALARS, obstacle positions (M*(N+1)*2,
    slot-major then knot then xy), required r^2 (M*(N+1)), row scale (M*(N+1))]``.
    """

    n_knots: int
    n_obs: int
    x_idx: np.ndarray  # (N+1, 4)
    u_idx: np.ndarray  # (N, 2)
    s_idx: np.ndarray  # (N, M), slack of knots 1..N
    gap_rows: np.ndarray  # (N, 4)
    x0_rows: np.ndarray  # (4,)
    safety_rows: np.ndarray  # (N, M), knots 1..N
    n_w: int
    n_g: int
    n_p: int

    @classmethod
    def build(cls, n_knots: int, n_obs: int) -> _Layout:
        def blocks(sizes: list[tuple[str, int]]) -> dict[str, list[np.ndarray]]:
            out: dict[str, list[np.ndarray]] = {}
            i = 0
            for name, size in sizes:
                out.setdefault(name, []).append(np.arange(i, i + size))
                i += size
            out["_total"] = [np.array([i])]
            return out

        w_sizes, g_sizes = [], []
        for k in range(n_knots + 1):
            w_sizes.append(("x", STATE_DIM))
            if k < n_knots:
                w_sizes.append(("u", CONTROL_DIM))
                g_sizes.append(("gap", STATE_DIM))
            if k == 0:
                g_sizes.append(("x0", STATE_DIM))
            else:
                w_sizes.append(("s", n_obs))
                g_sizes.append(("safety", n_obs))
        wb, gb = blocks(w_sizes), blocks(g_sizes)
        n_p = STATE_DIM + 2 + len(SCALARS) + n_obs * (n_knots + 1) * 4
        return cls(
            n_knots,
            n_obs,
            np.array(wb["x"]),
            np.array(wb["u"]),
            np.array(wb["s"]).reshape(n_knots, n_obs),
            np.array(gb["gap"]),
            gb["x0"][0],
            np.array(gb["safety"]).reshape(n_knots, n_obs),
            int(wb["_total"][0][0]),
            int(gb["_total"][0][0]),
            n_p,
        )

    def shift_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Multipliers of stage ``k + steps`` moved to stage ``k``; the tail starts at 0."""
        out_x, out_g = np.zeros_like(lam_x), np.zeros_like(lam_g)
        for idx in (self.x_idx, self.u_idx, self.s_idx):
            out_x[idx[: len(idx) - steps]] = lam_x[idx[steps:]]
        for idx in (self.gap_rows, self.safety_rows):
            out_g[idx[: len(idx) - steps]] = lam_g[idx[steps:]]
        # The new x0 row plays the part of the old gap row that fixed x_steps.
        out_g[self.x0_rows] = lam_g[self.gap_rows[steps - 1]] if steps > 0 else lam_g[self.x0_rows]
        return out_x, out_g


@functools.lru_cache(maxsize=64)
def _layout(n_knots: int, n_obs: int) -> _Layout:
    return _Layout.build(n_knots, n_obs)


def _layout_for(n_knots: int, n_w: int) -> _Layout | None:
    """The layout whose decision vector has ``n_w`` entries, if any."""
    n_obs, rem = divmod(n_w - STATE_DIM * (n_knots + 1) - CONTROL_DIM * n_knots, n_knots)
    return _layout(n_knots, n_obs) if rem == 0 and n_obs >= 0 else None


class _Symbols:
    """The parameter vector ``p`` unpacked into named CasADi symbols."""

    def __init__(self, p: Any, lay: _Layout) -> None:
        import casadi as ca

        n = lay.n_obs * (lay.n_knots + 1)
        self.x0, self.goal = p[0:4], p[4:6]
        for i, name in enumerate(SCALARS):
            setattr(self, name, p[6 + i])
        off = 6 + len(SCALARS)
        self.obs = ca.reshape(p[off : off + 2 * n], 2, n)  # column j*(N+1)+k: slot j, knot k
        self.r2 = p[off + 2 * n : off + 3 * n]
        self.row_scale = p[off + 3 * n : off + 4 * n]
        self.bounds = SimpleNamespace(a_min=self.a_min, a_max=self.a_max, omega_max=self.omega_max, v_max=self.v_max)


class _Compiled:
    """One built solver plus the cost and seed functions of the same problem shape."""

    def __init__(self, n_knots: int, n_obs: int, backend: str, max_iter: int, tol: float, jit: bool = False) -> None:
        import casadi as ca

        self.backend = backend
        self.layout = lay = _layout(n_knots, n_obs)
        w = ca.SX.sym("w", lay.n_w)
        p = ca.SX.sym("p", lay.n_p)
        sym = _Symbols(p, lay)
        J, g, lbg, ubg = self._nlp(w, sym)
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        if self.lbg.size != lay.n_g:
            raise RuntimeError(f"constraint rows {self.lbg.size} do not match the layout's {lay.n_g}")
        opts = _solver_options(backend, max_iter, tol)
        if jit:
            # C code of the NLP's functions, compiled once per shape (a few seconds, needs a C compiler).
            opts.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"], "verbose": False}})
        if backend == "fatrop":
            opts["equality"] = [bool(lo == hi) for lo, hi in zip(lbg, ubg, strict=True)]
        self.solver = ca.nlpsol("follower", backend, {"x": w, "p": p, "f": J, "g": g}, opts)
        self.cost_fn = ca.Function("follower_cost", [w, p], [J])
        self.g_fn = ca.Function("follower_g", [w, p], [g])
        self.seed_fn = self._seed_function(p, sym, self.cost_fn)

    def _nlp(self, w: Any, sym: _Symbols) -> tuple[Any, Any, list[float], list[float]]:
        """Cost and constraints, rows in fatrop's stage order and form:
        gap ``x_{k+1} - F(x_k, u_k)`` of stage k first, then stage k's path rows."""
        import casadi as ca

        lay, m = self.layout, casadi_math()
        n = lay.n_knots
        xk = [w[lay.x_idx[k].tolist()] for k in range(n + 1)]
        J = 0
        g, lbg, ubg = [], [], []

        def add(expr: Any, lo: float, hi: float) -> None:
            g.append(expr)
            lbg.extend([lo] * expr.numel())
            ubg.extend([hi] * expr.numel())

        def huber(e: Any) -> Any:
            return ca.sqrt(ca.sumsqr(e) + sym.goal_delta_m**2) - sym.goal_delta_m

        for k in range(n + 1):
            x = xk[k]
            if k < n:
                u = w[lay.u_idx[k].tolist()]
                add(xk[k + 1] - rk4(x, u, sym.knot_dt_s, m), 0.0, 0.0)
                J += sym.w_accel * u[0] ** 2 + sym.w_turn * u[1] ** 2
            if k == 0:
                add(x - sym.x0, 0.0, 0.0)
                continue
            s = w[lay.s_idx[k - 1].tolist()]
            for j in range(lay.n_obs):
                col = j * (n + 1) + k
                d2 = ca.sumsqr(x[0:2] - sym.obs[:, col])
                add((d2 - sym.r2[col]) * sym.row_scale[col] + s[j], 0.0, ca.inf)
            if lay.n_obs:
                J += sym.slack_weight * ca.sum1(s)
            J += sym.w_goal * huber(x[0:2] - sym.goal) + sym.w_speed * (x[2] - sym.v_max) ** 2
        J += sym.w_terminal * huber(xk[n][0:2] - sym.goal)
        return J, ca.vertcat(*g), lbg, ubg

    def _seed_function(self, p: Any, sym: _Symbols, cost_fn: Any) -> Any:
        """``p -> (W (n_w, K), J (1, K))``: candidate initial guesses and their costs.

        Every candidate is a closed-loop rollout of :func:`goal_seeking_control`
        through the shared model, with the slack that makes it satisfy the
        safety rows, so its cost is the true penalised NLP cost.
        """
        import casadi as ca

        lay, m, law = self.layout, casadi_math(), casadi_law()
        variants = [(o, f) for f in SEED_SPEED_FRACS for o in SEED_HEADING_OFFSETS] + [(0.0, 0.0)]
        cols, costs = [], []
        for offset, frac in variants:
            parts = []
            x = sym.x0
            states = [x]
            for _ in range(lay.n_knots):
                a, om = goal_seeking_control(x, sym.goal, sym.bounds, law, offset, frac)
                u = saturate(x, ca.vertcat(a, om), sym.bounds, sym.knot_dt_s, m)
                parts.append((u[0], u[1]))
                x = rk4(x, u, sym.knot_dt_s, m)
                states.append(x)
            wc = [None] * lay.n_w
            for k, st in enumerate(states):
                for i in range(STATE_DIM):
                    wc[lay.x_idx[k, i]] = st[i]
                if k < lay.n_knots:
                    wc[lay.u_idx[k, 0]], wc[lay.u_idx[k, 1]] = parts[k]
                if k >= 1:
                    for j in range(lay.n_obs):
                        col = j * (lay.n_knots + 1) + k
                        d2 = (st[0] - sym.obs[0, col]) ** 2 + (st[1] - sym.obs[1, col]) ** 2
                        need = (sym.r2[col] - d2) * sym.row_scale[col]
                        wc[lay.s_idx[k - 1, j]] = ca.fmax(need, 0.0)
            wcol = ca.vertcat(*wc)
            cols.append(wcol)
            costs.append(cost_fn(wcol, p))
        return ca.Function("follower_seeds", [p], [ca.horzcat(*cols), ca.horzcat(*costs)])


def _solver_options(backend: str, max_iter: int, tol: float) -> dict[str, Any]:
    """Silent options per backend, tuned on random crossing cases (benchmarks/planner_latency.py).

    IPOPT runs in warm-start mode with a small initial barrier: the guess is
    always a good rollout or a shifted plan, and this cuts warm solves from
    about 11 to 6 iterations. sqpmethod needs a convexified Hessian (the
    safety rows make the Lagrangian indefinite); ``eigen-clip`` was robust
    where ``regularize`` stalled, and qrqp's active set is warm-started from
    the shifted multipliers.
    """
    common = {"print_time": False, "calc_lam_p": False}  # lam_p costs an extra gradient per solve
    if backend == "ipopt":
        return {
            **common,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.tol": tol,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
            "ipopt.warm_start_bound_push": 1e-4,
            "ipopt.warm_start_mult_bound_push": 1e-4,
            "ipopt.warm_start_slack_bound_push": 1e-4,
        }
    if backend == "fatrop":
        return {
            **common,
            "structure_detection": "auto",
            "expand": True,
            "fatrop.print_level": 0,
            "fatrop.max_iter": max_iter,
            "fatrop.tol": tol,
        }
    return {
        **common,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False},
        "convexify_strategy": "eigen-clip",
        "max_iter": max_iter,
        "tol_pr": tol,
        "tol_du": tol,
        "error_on_fail": False,
    }


_CACHE: dict[tuple, _Compiled] = {}


def compiled_problem(
    n_knots: int, n_obstacles: int, backend: str, max_iter: int, tol: float, jit: bool = False
) -> _Compiled:
    """The solver for one problem shape, built on first use and cached for the process."""
    key = (n_knots, n_obstacles, backend, max_iter, tol, jit)
    if key not in _CACHE:
        _CACHE[key] = _Compiled(*key)
    return _CACHE[key]


@dataclass(frozen=True)
class _Shape:
    """A compiled problem with this planner's bound vectors."""

    problem: _Compiled
    lbx: np.ndarray
    ubx: np.ndarray

    @property
    def layout(self) -> _Layout:
        return self.problem.layout


# --------------------------------------------------------------------------
# the planner
# --------------------------------------------------------------------------
class FollowerPlanner:
    """Solves one follower's trajectory problem against earlier players' trajectories.

    One compiled solver per number of active obstacles (0 to
    ``cfg.max_obstacles``), built on first use and shared by every planner of
    the same ``(n_knots, backend, max_iter, tol, jit)``: a blind solve does not
    carry the rows and slacks of four empty slots (27 % faster with one
    obstacle than with four padded slots).
    """

    def __init__(self, env_cfg: DarrmsConfig, cfg: PlannerConfig | None = None) -> None:
        if not isinstance(env_cfg, DarrmsConfig):
            raise ValueError(f"planner parameter 'env_cfg' is a {type(env_cfg).__name__}; allowed: DarrmsConfig")
        self.env_cfg = env_cfg
        self.cfg = cfg if cfg is not None else PlannerConfig()
        self.bounds = ControlBounds.from_config(env_cfg)
        self.stats = PlannerStats()
        self._shapes: dict[int, _Shape] = {}

    @property
    def n_knots(self) -> int:
        return self.cfg.n_knots

    def empty_obstacles(self) -> ObstacleSet:
        return ObstacleSet.empty(self.cfg.n_knots)

    def shape(self, n_obstacles: int) -> _Shape:
        """The compiled problem for ``n_obstacles`` active obstacles (built on first use)."""
        if n_obstacles not in self._shapes:
            c = self.cfg
            problem = compiled_problem(c.n_knots, n_obstacles, c.backend, c.max_iter, c.tol, c.jit)
            lay = problem.layout
            lbx, ubx = np.full(lay.n_w, -np.inf), np.full(lay.n_w, np.inf)
            lbx[lay.x_idx[1:, 2]], ubx[lay.x_idx[1:, 2]] = 0.0, self.bounds.v_max
            lbx[lay.u_idx[:, 0]], ubx[lay.u_idx[:, 0]] = self.bounds.a_min, self.bounds.a_max
            lbx[lay.u_idx[:, 1]], ubx[lay.u_idx[:, 1]] = -self.bounds.omega_max, self.bounds.omega_max
            lbx[lay.s_idx.ravel()] = 0.0
            self._shapes[n_obstacles] = _Shape(problem, lbx, ubx)
        return self._shapes[n_obstacles]

    def warm_up(self) -> None:
        """Build every shape now rather than on first use (e.g. before timing)."""
        for m in range(self.cfg.max_obstacles + 1):
            self.shape(m)

    # --- public ----------------------------------------------------------
    def solve(
        self,
        x0: np.ndarray,
        goal_xy: np.ndarray,
        obstacles: ObstacleSet | None = None,
        warm: Plan | Sequence[Plan] | None = None,
        n_starts: int = 1,
    ) -> Plan:
        """Plan from ``x0`` toward ``goal_xy`` around ``obstacles``.

        ``warm`` is a plan (typically the previous one through
        :func:`shift_plan`) or several; the solver starts from the cheapest of
        them and of its own goal-seeking seeds. ``n_starts > 1`` solves from
        that many of the cheapest starts and keeps the best plan, a guard
        against local optima (each start is one counted solve).

        Raises ``ValueError`` for bad inputs (NaN, wrong shapes, too many
        obstacles). A solver failure or exception never raises: it returns a
        flagged fallback plan (``fallback=True``) and counts it.
        """
        _check_int("n_starts", n_starts, 1, 64)
        x0 = self._check_vector("x0", x0, STATE_DIM)
        goal_xy = self._check_vector("goal_xy", goal_xy, 2)
        obstacles = obstacles if obstacles is not None else self.empty_obstacles()
        obs_pos, r2 = self._check_obstacles(obstacles)
        sh = self.shape(obs_pos.shape[0])
        p = self._parameters(x0, goal_xy, obs_pos, r2)
        best: Plan | None = None
        failure, failed_iters = "", 0
        for guess, duals in self._starts(sh, x0, warm, obs_pos, r2, p)[:n_starts]:
            plan, failure_now, iters = self._solve_from(sh, guess, duals, p, obs_pos, r2)
            if plan is None:
                failure, failed_iters = failure_now, failed_iters + iters
            elif best is None or plan.cost < best.cost:
                best = plan
        if best is None:
            return self._fallback(sh, x0, obs_pos, r2, p, failure, failed_iters)
        return best

    def dynamics_residual(self, states: np.ndarray, controls: np.ndarray) -> float:
        """Largest ``|x_{k+1} - rk4(x_k, u_k)|`` of the planner's own dynamics rows on a trajectory."""
        sh = self.shape(0)
        lay = sh.layout
        w = np.zeros(lay.n_w)
        w[lay.x_idx] = states
        w[lay.u_idx] = controls
        empty = self._check_obstacles(self.empty_obstacles())
        p = self._parameters(np.asarray(states[0], dtype=float), np.zeros(2), *empty)
        g = np.asarray(sh.problem.g_fn(w, p)).ravel()
        return float(np.abs(g[lay.gap_rows]).max())

    # --- internals -------------------------------------------------------
    def _solve_from(
        self,
        sh: _Shape,
        guess: np.ndarray,
        duals: tuple[np.ndarray, np.ndarray] | None,
        p: np.ndarray,
        obs_pos: np.ndarray,
        r2: np.ndarray,
    ) -> tuple[Plan | None, str, int]:
        """One counted solve: the plan, or ``None`` with the reason and iterations spent."""
        self.stats.solves += 1
        try:
            out, solver_stats = self._call(sh, guess, p, duals)
        except Exception as exc:  # noqa: BLE001 - a solver crash must not end the episode
            return None, f"exception: {type(exc).__name__}: {exc}", 0
        w_opt = out["x"]
        iters = int(solver_stats.get("iter_count", 0))
        self.stats.solver_iterations += iters
        status = str(solver_stats.get("return_status", ""))
        unified = str(solver_stats.get("unified_return_status", ""))
        if unified and not status.isalpha():  # fatrop reports an integer flag
            status = f"{status} ({unified})"
        if not solver_stats.get("success", False) or not np.all(np.isfinite(w_opt)):
            return None, f"solver failed: {status}", iters
        plan = self._plan_from(sh, w_opt, float(out["f"]), obs_pos, r2, iters, status)
        plan.lam_x, plan.lam_g = out.get("lam_x"), out.get("lam_g")
        return plan, "", iters

    def _call(
        self, sh: _Shape, guess: np.ndarray, p: np.ndarray, duals: tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """One solver call; counts the bytes of every vector passed in and kept from it.

        Counted: the parameter vector, the primal guess, the dual guesses when
        warm-started, and the primal solution and, for backends that warm-start
        from them, the multipliers returned (kept on the plan as the next warm
        start). The constant bound templates are not.
        """
        args = {"x0": guess, "p": p, "lbx": sh.lbx, "ubx": sh.ubx, "lbg": sh.problem.lbg, "ubg": sh.problem.ubg}
        sent = [guess, p]
        keep = ("x", "lam_x", "lam_g") if self.cfg.backend in DUAL_WARM_START else ("x",)
        if duals is not None and self.cfg.backend in DUAL_WARM_START:
            args["lam_x0"], args["lam_g0"] = duals
            sent += list(duals)
        self.stats.bytes_processed += sum(a.nbytes for a in sent)
        sol = sh.problem.solver(**args)
        out: dict[str, Any] = {key: np.asarray(sol[key], dtype=float).ravel() for key in keep}
        out["f"] = float(sol["f"])
        self.stats.bytes_processed += sum(out[key].nbytes for key in keep)
        return out, sh.problem.solver.stats()

    def _starts(
        self,
        sh: _Shape,
        x0: np.ndarray,
        warm: Plan | Sequence[Plan] | None,
        obs_pos: np.ndarray,
        r2: np.ndarray,
        p: np.ndarray,
    ) -> list[tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]]:
        """Seed candidates and warm plans, cheapest first by the true penalised cost.

        A goal-seeking guess that runs through an obstacle leaves the solver in
        a slack-paying local minimum; seeds aimed off to either side let it
        start in the cheaper homotopy class. A warm plan wins ties (it usually
        sits next to a solution) and brings its multipliers along when they fit.
        """
        lay = sh.layout
        seeds, seed_costs = sh.problem.seed_fn(p)
        seeds, seed_costs = np.asarray(seeds), np.asarray(seed_costs).ravel()
        ranked: list[tuple[float, int, int, np.ndarray, tuple[np.ndarray, np.ndarray] | None]] = [
            (float(c), 1, i, seeds[:, i], None) for i, c in enumerate(seed_costs)
        ]
        for i, plan in enumerate(_as_plans(warm)):
            w = self._warm_vector(sh, x0, plan, obs_pos, r2)
            if w is None:
                continue
            duals = None
            lam_x, lam_g = plan.lam_x, plan.lam_g
            if lam_x is not None and lam_g is not None and lam_x.shape == (lay.n_w,) and lam_g.shape == (lay.n_g,):
                duals = (lam_x, lam_g)
            ranked.append((float(sh.problem.cost_fn(w, p)), 0, i, w, duals))
        ranked.sort(key=lambda r: r[:3])
        return [(w, duals) for _, _, _, w, duals in ranked]

    def _warm_vector(
        self, sh: _Shape, x0: np.ndarray, plan: Plan, obs_pos: np.ndarray, r2: np.ndarray
    ) -> np.ndarray | None:
        """A warm plan as a decision vector starting at ``x0``; ``None`` if it holds NaN."""
        n, lay = self.cfg.n_knots, sh.layout
        if plan.states.shape != (n + 1, STATE_DIM) or plan.controls.shape != (n, CONTROL_DIM):
            raise ValueError(
                f"planner parameter 'warm' has states {plan.states.shape} and controls {plan.controls.shape}; "
                f"allowed: ({n + 1}, 4) and ({n}, 2)"
            )
        if not (np.all(np.isfinite(plan.states)) and np.all(np.isfinite(plan.controls))):
            return None
        w = np.zeros(lay.n_w)
        states = plan.states.copy()
        states[0] = x0
        w[lay.x_idx] = states
        w[lay.u_idx] = np.clip(plan.controls, sh.lbx[lay.u_idx], sh.ubx[lay.u_idx])
        w[lay.s_idx] = _needed_slack(states, obs_pos, r2).T
        return w

    def _parameters(self, x0: np.ndarray, goal_xy: np.ndarray, obs_pos: np.ndarray, r2: np.ndarray) -> np.ndarray:
        c, b = self.cfg, self.bounds
        values = {"v_max": b.v_max, "a_min": b.a_min, "a_max": b.a_max, "omega_max": b.omega_max}
        scalars = [values[name] if name in values else getattr(c, name) for name in SCALARS]
        return np.concatenate([x0, goal_xy, scalars, obs_pos.reshape(-1), r2.reshape(-1), _row_scale(r2).reshape(-1)])

    def _check_vector(self, name: str, value: Any, size: int) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (size,):
            raise ValueError(f"planner parameter {name!r} has shape {arr.shape}; allowed: ({size},)")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"planner parameter {name!r} = {arr.tolist()} is not finite; allowed: finite numbers")
        return arr

    def _check_obstacles(self, obstacles: ObstacleSet) -> tuple[np.ndarray, np.ndarray]:
        """The active obstacles' ``(M, N+1, 2)`` positions and ``(M, N+1)`` required squared distances."""
        n1 = self.cfg.n_knots + 1
        m_max = self.cfg.max_obstacles
        pos = np.asarray(obstacles.positions, dtype=float)
        sig = np.asarray(obstacles.sigma, dtype=float)
        act = np.asarray(obstacles.active, dtype=bool)
        m = act.shape[0] if act.ndim == 1 else -1
        if m < 0 or pos.shape != (m, n1, 2) or sig.shape != (m, n1):
            raise ValueError(
                f"planner parameter 'obstacles' has positions {pos.shape}, sigma {sig.shape}, active {act.shape}; "
                f"allowed: (M, {n1}, 2), (M, {n1}), (M,)"
            )
        if m > m_max:
            raise ValueError(
                f"planner parameter 'obstacles' holds {m} trajectories; allowed: at most max_obstacles = {m_max}"
            )
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(sig))) or np.any(sig < 0):
            raise ValueError(
                "planner parameter 'obstacles' has non-finite positions or sigma; allowed: finite, sigma >= 0"
            )
        return pos[act], (self.cfg.d_safe_m + self.cfg.kappa * sig[act]) ** 2

    def _plan_from(
        self, sh: _Shape, w: np.ndarray, cost: float, obs_pos: np.ndarray, r2: np.ndarray, iters: int, status: str
    ) -> Plan:
        lay = sh.layout
        states = w[lay.x_idx]
        # Interior-point bound relaxation leaves controls ~1e-8 outside; the env would clip them anyway.
        controls = np.clip(w[lay.u_idx], sh.lbx[lay.u_idx], sh.ubx[lay.u_idx])
        return self._plan(states, controls, w[lay.s_idx], cost, obs_pos, r2, iters, status, fallback=False)

    def _fallback(
        self,
        sh: _Shape,
        x0: np.ndarray,
        obs_pos: np.ndarray,
        r2: np.ndarray,
        p: np.ndarray,
        status: str,
        iters: int = 0,
    ) -> Plan:
        """Brake at a_min and turn away from the nearest obstacle, through the shared model."""
        self.stats.fallbacks += 1
        n, dt = self.cfg.n_knots, self.cfg.knot_dt_s
        states = np.empty((n + 1, STATE_DIM))
        controls = np.empty((n, CONTROL_DIM))
        states[0] = x0
        for k in range(n):
            omega = 0.0
            if obs_pos.shape[0]:
                rel = obs_pos[:, k, :] - states[k, :2]
                j = int(np.argmin(np.einsum("ij,ij->i", rel, rel)))
                bearing = math.atan2(rel[j, 1], rel[j, 0]) - states[k, 3]
                bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
                omega = -self.bounds.omega_max if bearing >= 0 else self.bounds.omega_max
            controls[k] = saturate(states[k], np.array([self.bounds.a_min, omega]), self.bounds, dt)
            states[k + 1] = _step_one(states[k], controls[k], self.bounds, dt)
        lay = sh.layout
        w = np.zeros(lay.n_w)
        w[lay.x_idx] = states
        w[lay.u_idx] = controls
        w[lay.s_idx] = _needed_slack(states, obs_pos, r2).T
        cost = float(sh.problem.cost_fn(w, p))
        return self._plan(states, controls, w[lay.s_idx], cost, obs_pos, r2, iters, status, fallback=True)

    def _plan(
        self,
        states: np.ndarray,
        controls: np.ndarray,
        slack: np.ndarray,
        cost: float,
        obs_pos: np.ndarray,
        r2: np.ndarray,
        iters: int,
        status: str,
        fallback: bool,
    ) -> Plan:
        """A solved or fallback plan with its clearance figures."""
        clearance, margin = _clearance(states, obs_pos, r2)
        return Plan(
            states=states,
            controls=controls,
            knot_dt_s=self.cfg.knot_dt_s,
            cost=cost,
            success=not fallback,
            fallback=fallback,
            iterations=iters,
            min_clearance_m=clearance,
            min_margin_m=margin,
            max_slack=float(slack.max()) if slack.size else 0.0,
            status=status,
        )


def _as_plans(warm: Plan | Sequence[Plan] | None) -> list[Plan]:
    if warm is None:
        return []
    if isinstance(warm, Plan):
        return [warm]
    plans = list(warm)
    for plan in plans:
        if not isinstance(plan, Plan):
            raise ValueError(f"planner parameter 'warm' holds a {type(plan).__name__}; allowed: Plan objects or None")
    return plans


def _needed_slack(states: np.ndarray, obs_pos: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """``(M, N)`` smallest slack that satisfies each safety row at knots 1..N."""
    d2 = ((states[None, 1:, :2] - obs_pos[:, 1:, :]) ** 2).sum(axis=2)
    need = (r2[:, 1:] - d2) * _row_scale(r2[:, 1:])
    return np.maximum(need, 0.0)


def _row_scale(r2: np.ndarray) -> np.ndarray:
    """``1 / (2 r)`` per safety row, so the squared-distance row has unit slope at the boundary.

    Its slack is then in metres and its curvature ``1/r`` stays small next to
    the L1 weight: a raw squared row, with multipliers near ``slack_weight``,
    made the Lagrangian so indefinite that IPOPT stalled. A row with r = 0
    (``d_safe_m = 0`` and no sigma) asks for nothing; it gets the scale of a
    1 km requirement, which keeps it strictly satisfied with an O(1) gradient
    rather than degenerate (a zero scale would copy the slack's own bound).
    """
    r = np.sqrt(r2)
    return np.divide(0.5, r, out=np.full_like(r, 0.5e-3), where=r > 0)


def _clearance(states: np.ndarray, obs_pos: np.ndarray, r2: np.ndarray) -> tuple[float, float]:
    """Smallest distance and smallest margin to the obstacles over knots 1..N."""
    if obs_pos.shape[0] == 0:
        return math.inf, math.inf
    d = np.sqrt(((states[None, 1:, :2] - obs_pos[:, 1:, :]) ** 2).sum(axis=2))
    margin = d - np.sqrt(r2[:, 1:])
    return float(d.min()), float(margin.min())


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
        raise ValueError(f"planner parameter {name!r} = {value!r} is not allowed; allowed: integer in [{low}, {high}]")


def _check_real(name: str, value: Any, low: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < low:
        raise ValueError(f"planner parameter {name!r} = {value!r} is not allowed; allowed: finite number >= {low}")
