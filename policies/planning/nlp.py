"""The follower's NLP: the layout of its vectors, its symbols, cost and constraints, compiled once per shape.

The NLP, in stage order (so that fatrop can detect the OCP structure)::

    w = [x_0, u_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N]

    min  sum_k  w_goal * huber(p_k - goal) + w_accel * a_k^2 + w_turn * omega_k^2
                + w_speed * (v_k - v_max)^2 + slack_weight * sum_j s_kj
         + w_terminal * huber(p_N - goal)
    s.t. x_0 = x0,  x_{k+1} = rk4(x_k, u_k, knot_dt)           (darrms_env.dynamics)
         safety_margin(||p_k - o_jk||^2, r_jk^2) + s_kj >= 0,   r_jk = d_safe + kappa * sigma_jk
         a_min <= a <= a_max,  |omega| <= omega_max,  0 <= v <= v_max,  s >= 0

for every active obstacle j (inactive ones are dropped; there is one compiled
solver per obstacle count). :func:`safety_margin` is the safety row, written
once for the NLP, the seeds and the numpy checks: dividing the squared-distance
row by ``2 r`` leaves its feasible set alone but gives it unit slope at the
boundary, so the slack is in metres; with the raw squared row the multipliers
near ``slack_weight`` made the Lagrangian so indefinite that IPOPT stalled for
100 iterations on colliding initial guesses.

``huber`` is the pseudo-Huber distance ``sqrt(|e|^2 + delta^2) - delta``: it is
smooth at the goal and grows linearly far from it, so a goal 300 m away does
not swamp the safety terms the way a squared error would. The L1 slack keeps
every problem feasible (an exact penalty once ``slack_weight`` exceeds the
constraint multipliers).

The dynamics come from :func:`darrms_env.rk4`, the same code the simulator
runs; the step length, bounds and weights are NLP parameters, so one compiled
solver per ``(n_knots, number of obstacles, backend, max_iter, tol, jit)``
serves every follower, config and episode. The parameter vector is a named
layout (:class:`ParamLayout`, as do-mpc's ``struct_symSX``): it is filled and
read by entry name, never by hand-kept offsets.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from darrms_env import CONTROL_DIM, STATE_DIM, casadi_law, casadi_math, goal_seeking_control, rk4, saturate
from policies.planning import solver_cache
from policies.planning.backends import kept_outputs, solver_options
from policies.planning.buffered import Buffered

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


# --------------------------------------------------------------------------
# the safety row, written once
# --------------------------------------------------------------------------
def safety_margin(d2: Any, r2: Any, row_scale: Any) -> Any:
    """The safety row ``(d^2 - r^2) / (2 r)``: metres of clearance (negative inside), numpy or CasADi.

    ``row_scale`` is :func:`row_scale` of ``r2``. The NLP asks ``margin + s >= 0``;
    the slack a trajectory needs is ``max(-margin, 0)``.
    """
    return (d2 - r2) * row_scale


def row_scale(r: np.ndarray) -> np.ndarray:
    """``1 / (2 r)`` per safety row, so the squared-distance row has unit slope at the boundary.

    Its slack is then in metres and its curvature ``1/r`` stays small next to
    the L1 weight. A row with r = 0 (``d_safe_m = 0`` and no sigma) asks for
    nothing; it gets the scale of a 1 km requirement, which keeps it strictly
    satisfied with an O(1) gradient rather than degenerate (a zero scale would
    copy the slack's own bound).
    """
    return np.divide(0.5, r, out=np.full_like(r, 0.5e-3), where=r > 0)


@dataclass(frozen=True)
class ObstacleRows:
    """The active obstacles as the NLP sees them: positions and required distances per knot.

    ``positions`` ``(M, N+1, 2)``; ``r2`` the required squared distance
    ``(d_safe + kappa * sigma)^2``, ``r`` its root and ``scale`` the row
    scale, all ``(M, N+1)``. Built once per solve at the planner's boundary.
    """

    positions: np.ndarray
    r2: np.ndarray
    r: np.ndarray
    scale: np.ndarray

    @classmethod
    def build(cls, positions: np.ndarray, r2: np.ndarray) -> ObstacleRows:
        r = np.sqrt(r2)
        return cls(positions, r2, r, row_scale(r))

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])

    def margins(self, states: np.ndarray) -> np.ndarray:
        """``(M, N)`` safety rows of a trajectory's knots 1..N."""
        return safety_margin(self._d2(states), self.r2[:, 1:], self.scale[:, 1:])

    def needed_slack(self, states: np.ndarray) -> np.ndarray:
        """``(M, N)`` smallest slack that satisfies each safety row at knots 1..N."""
        return np.maximum(-self.margins(states), 0.0)

    def clearance(self, states: np.ndarray) -> tuple[float, float]:
        """Smallest distance and smallest margin (distance minus required) over knots 1..N."""
        if self.count == 0:
            return math.inf, math.inf
        d = np.sqrt(self._d2(states))
        return float(d.min()), float((d - self.r[:, 1:]).min())

    def _d2(self, states: np.ndarray) -> np.ndarray:
        return ((states[None, 1:, :2] - self.positions[:, 1:, :]) ** 2).sum(axis=2)


# --------------------------------------------------------------------------
# layouts
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class ParamLayout:
    """Named slices of the parameter vector ``p``: ``x0 (4), goal (2), SCALARS, obs, r2, row_scale``.

    ``obs`` is the obstacle positions ``M*(N+1)*2`` (slot-major, then knot,
    then xy); ``r2`` and ``row_scale`` are ``M*(N+1)`` each.
    """

    slices: dict[str, slice]
    size: int

    @classmethod
    def build(cls, n_knots: int, n_obs: int) -> ParamLayout:
        n = n_obs * (n_knots + 1)
        entries = [("x0", STATE_DIM), ("goal", 2), *((name, 1) for name in SCALARS)]
        entries += [("obs", 2 * n), ("r2", n), ("row_scale", n)]
        slices, i = {}, 0
        for name, size in entries:
            slices[name] = slice(i, i + size)
            i += size
        return cls(slices, i)

    def fill(self, values: dict[str, Any]) -> np.ndarray:
        """The numeric ``p`` from every entry's value, by name."""
        p = np.empty(self.size)
        for name, sl in self.slices.items():
            p[sl] = np.reshape(values[name], -1)
        return p

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]


@dataclass(frozen=True)
class Layout:
    """Index maps of the stage-ordered decision and constraint vectors, and the parameter layout.

    Decision: ``[x_0, u_0, x_1, u_1, s_1, ..., x_N, s_N]``. Constraints:
    ``[gap_0, x0 row, gap_1, safety_1, ..., gap_{N-1}, safety_{N-1}, safety_N]``.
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
    params: ParamLayout

    @property
    def n_p(self) -> int:
        return self.params.size

    @classmethod
    def build(cls, n_knots: int, n_obs: int) -> Layout:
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
        (wb, n_w), (gb, n_g) = _blocks(w_sizes), _blocks(g_sizes)
        return cls(
            n_knots,
            n_obs,
            np.array(wb["x"]),
            np.array(wb["u"]),
            np.array(wb["s"]).reshape(n_knots, n_obs),
            np.array(gb["gap"]),
            gb["x0"][0],
            np.array(gb["safety"]).reshape(n_knots, n_obs),
            n_w,
            n_g,
            ParamLayout.build(n_knots, n_obs),
        )

    def decision(self, states: np.ndarray, controls: np.ndarray, slack: np.ndarray | None = None) -> np.ndarray:
        """The decision vector of a trajectory (slack 0 unless given, ``(M, N)``)."""
        w = np.zeros(self.n_w)
        w[self.x_idx] = states
        w[self.u_idx] = controls
        if slack is not None:
            w[self.s_idx] = slack.T
        return w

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


def _blocks(sizes: list[tuple[str, int]]) -> tuple[dict[str, list[np.ndarray]], int]:
    out: dict[str, list[np.ndarray]] = {}
    i = 0
    for name, size in sizes:
        out.setdefault(name, []).append(np.arange(i, i + size))
        i += size
    return out, i


@functools.lru_cache(maxsize=64)
def layout(n_knots: int, n_obs: int) -> Layout:
    return Layout.build(n_knots, n_obs)


def layout_for(n_knots: int, n_w: int) -> Layout | None:
    """The layout whose decision vector has ``n_w`` entries, if any."""
    n_obs, rem = divmod(n_w - STATE_DIM * (n_knots + 1) - CONTROL_DIM * n_knots, n_knots)
    return layout(n_knots, n_obs) if rem == 0 and n_obs >= 0 else None


# --------------------------------------------------------------------------
# symbols, cost, constraints
# --------------------------------------------------------------------------
class Symbols:
    """The parameter vector ``p`` read into named CasADi symbols through its :class:`ParamLayout`."""

    def __init__(self, p: Any, lay: Layout) -> None:
        import casadi as ca

        pl = lay.params
        self.x0, self.goal = p[pl["x0"]], p[pl["goal"]]
        for name in SCALARS:
            setattr(self, name, p[pl[name].start])
        self.obs = ca.reshape(p[pl["obs"]], 2, lay.n_obs * (lay.n_knots + 1))  # column j*(N+1)+k: slot j, knot k
        self.r2 = p[pl["r2"]]
        self.row_scale = p[pl["row_scale"]]
        self.bounds = SimpleNamespace(a_min=self.a_min, a_max=self.a_max, omega_max=self.omega_max, v_max=self.v_max)

    def margin(self, xy: Any, j: int, k: int, n_knots: int) -> Any:
        """The safety row of position ``xy`` against obstacle ``j`` at knot ``k``."""
        import casadi as ca

        col = j * (n_knots + 1) + k
        return safety_margin(ca.sumsqr(xy - self.obs[:, col]), self.r2[col], self.row_scale[col])


@dataclass(frozen=True, eq=False)
class Definition:
    """One problem shape's symbolic NLP and solver options: what :class:`Compiled` builds and the cache keys on."""

    layout: Layout
    w: Any
    p: Any
    sym: Symbols
    J: Any
    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    opts: dict[str, Any]
    spec: Spec

    @classmethod
    @functools.lru_cache(maxsize=64)
    def of(cls, n_knots: int, n_obs: int, backend: str, max_iter: int, tol: float) -> Definition:
        """Built once per shape and process: a warm-up's digests (:func:`prepare_compiled`) and the shapes'
        builds (:class:`Compiled`) share it."""
        import casadi as ca

        lay = layout(n_knots, n_obs)
        w, p = ca.SX.sym("w", lay.n_w), ca.SX.sym("p", lay.n_p)
        sym = Symbols(p, lay)
        J, g, lbg, ubg = _nlp(w, sym, lay)
        if len(lbg) != lay.n_g:
            raise RuntimeError(f"constraint rows {len(lbg)} do not match the layout's {lay.n_g}")
        opts = solver_options(backend, max_iter, tol, [bool(lo == hi) for lo, hi in zip(lbg, ubg, strict=True)])
        return cls(lay, w, p, sym, J, g, np.array(lbg), np.array(ubg), opts, (n_knots, n_obs, backend, max_iter, tol))

    @property
    def nlp(self) -> dict[str, Any]:
        return {"x": self.w, "p": self.p, "f": self.J, "g": self.g}

    @property
    def key(self) -> str:
        """The digest its compiled solver is stored under (:func:`.solver_cache.digest`)."""
        return solver_cache.digest(self.nlp, self.opts)


def _nlp(w: Any, sym: Symbols, lay: Layout) -> tuple[Any, Any, list[float], list[float]]:
    """Cost and constraints, rows in fatrop's stage order and form:
    gap ``x_{k+1} - F(x_k, u_k)`` of stage k first, then stage k's path rows."""
    import casadi as ca

    m = casadi_math()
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
            add(sym.margin(x[0:2], j, k, n) + s[j], 0.0, ca.inf)
        if lay.n_obs:
            J += sym.slack_weight * ca.sum1(s)
        J += sym.w_goal * huber(x[0:2] - sym.goal) + sym.w_speed * (x[2] - sym.v_max) ** 2
    J += sym.w_terminal * huber(xk[n][0:2] - sym.goal)
    return J, ca.vertcat(*g), lbg, ubg


class Compiled:
    """One built solver plus the cost and seed functions of the same problem shape."""

    def __init__(self, n_knots: int, n_obs: int, backend: str, max_iter: int, tol: float, jit: bool = False) -> None:
        import casadi as ca

        self.backend = backend
        d = Definition.of(n_knots, n_obs, backend, max_iter, tol)
        self.layout, self.lbg, self.ubg = d.layout, d.lbg, d.ubg
        self.solver = _compiled_solver(d) if jit else None
        self.jit = self.solver is not None
        """Whether the solver runs compiled C (:mod:`.solver_cache`), not CasADi's interpreter."""
        if self.solver is None:
            self.solver = ca.nlpsol("follower", backend, d.nlp, d.opts)
        self.cost_fn = ca.Function("follower_cost", [d.w, d.p], [d.J], ["w", "p"], ["J"])
        self.g_fn = ca.Function("follower_g", [d.w, d.p], [d.g])
        self.seed_fn = self._seed_function(d.p, d.sym, self.cost_fn)
        # What every solve calls, on numpy arrays (module buffered: the same results, no DM conversions).
        self.run_solver = Buffered(self.solver, (*kept_outputs(backend), "f"))
        self.run_seeds = Buffered(self.seed_fn, ("W", "J"))
        self.run_cost = Buffered(self.cost_fn, ("J",))

    def _seed_function(self, p: Any, sym: Symbols, cost_fn: Any) -> Any:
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
                        wc[lay.s_idx[k - 1, j]] = ca.fmax(-sym.margin(st[0:2], j, k, lay.n_knots), 0.0)
            wcol = ca.vertcat(*wc)
            cols.append(wcol)
            costs.append(cost_fn(wcol, p))
        return ca.Function("follower_seeds", [p], [ca.horzcat(*cols), ca.horzcat(*costs)], ["p"], ["W", "J"])


_CACHE: dict[tuple, Compiled] = {}


def compiled_problem(
    n_knots: int, n_obstacles: int, backend: str, max_iter: int, tol: float, jit: bool = False
) -> Compiled:
    """The solver for one problem shape, built on first use and cached for the process."""
    key = (n_knots, n_obstacles, backend, max_iter, tol, jit)
    if key not in _CACHE:
        _CACHE[key] = Compiled(*key)
    return _CACHE[key]


Spec = tuple[int, int, str, int, float]
"""A problem shape: ``(n_knots, n_obstacles, backend, max_iter, tol)``."""


def _build_job(d: Definition) -> tuple[str, list[str]]:
    """The shape's digest and the child command that compiles its solver (:func:`_main`)."""
    n_knots, n_obs, backend, max_iter, tol = d.spec
    args = [str(n_knots), str(n_obs), backend, str(max_iter), repr(float(tol)), d.key]
    return d.key, [sys.executable, "-m", __name__, *args]


def _compiled_solver(d: Definition) -> Any | None:
    """The shape's jit solver from the disk cache, compiled first if missing; ``None``: use the interpreter."""
    if not solver_cache.enabled():
        return None
    key = d.key
    solver = solver_cache.load(key)
    if solver is None:
        solver_cache.build([_build_job(d)])
        solver = solver_cache.load(key)
    return solver


def prepare_compiled(specs: Sequence[Spec]) -> None:
    """Compile the missing jit solvers of these shapes side by side, before any is first used (a warm-up)."""
    if not solver_cache.enabled():
        return
    todo = [spec for spec in specs if (*spec, True) not in _CACHE]
    solver_cache.build([_build_job(Definition.of(*spec)) for spec in todo])


def _main(argv: list[str]) -> None:
    """``python -m policies.planning.nlp N_KNOTS N_OBS BACKEND MAX_ITER TOL DIGEST``: compile and store one solver.

    ``DIGEST`` is the parent's: a child whose code defines another problem
    fails loudly, where its solver would be stored under a name the parent
    never loads.
    """
    n_knots, n_obs, backend, max_iter, tol = int(argv[0]), int(argv[1]), argv[2], int(argv[3]), float(argv[4])
    d = Definition.of(n_knots, n_obs, backend, max_iter, tol)
    if d.key != argv[5]:
        sys.exit(f"this build's solver digest {d.key} is not the {argv[5]} asked for: it runs {__file__}")
    solver_cache.compile_and_store(d.key, "follower", backend, d.nlp, d.opts)


if __name__ == "__main__":
    _main(sys.argv[1:])
