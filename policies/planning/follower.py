"""One follower's trajectory problem in the Stackelberg game (DESIGN.md §4, step 5), solved at run time.

A follower plans ``N`` knots of ``knot_dt_s`` ahead (:mod:`policies.planning.nlp`
has the problem). It tracks its goal with little control effort, and keeps
clear of every earlier player's trajectory: the leader (the non-cooperative
agent's prediction, with its per-knot uncertainty ``sigma``) and the
followers that played before it. A plan that needed slack reports it through
``max_slack`` and a negative ``min_margin_m``.

Initial guesses matter more than the backend: every solve starts from the
cheapest (by the true penalised cost) of eleven goal-seeking rollouts aimed
off to either side of the goal, at two speeds or braking, and of the warm
plans given. A single goal-seeking guess through an obstacle left 10-20 % of
random crossing solves in slack-paying local minima or at the iteration cap.

The planner writes what it does (solves, iterations, fallbacks, bytes) straight
into its :class:`~policies.base.ComputeAccounting`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from darrms_env import CONTROL_DIM, STATE_DIM, THETA, ControlBounds, DarrmsConfig, V, goal_seeking_controls
from darrms_env.checks import fail, fail_type, finite_array, integer
from policies.base import ComputeAccounting
from policies.planning import backends
from policies.planning.budget import solve_work
from policies.planning.config import PlannerConfig
from policies.planning.nlp import SCALARS, Compiled, Layout, ObstacleRows, compiled_problem, prepare_compiled
from policies.planning.plan import Plan, Trajectory, keeps_clear, model_step, rollout

Duals = tuple[np.ndarray, np.ndarray]

REUSE_CLEARANCE_M = 1e-3
"""How far outside its band an obstacle must stay for its row to count as inactive (:meth:`FollowerPlanner.reuse`)."""


@dataclass(frozen=True)
class _Shape:
    """A compiled problem with this planner's bound vectors."""

    problem: Compiled
    lbx: np.ndarray
    ubx: np.ndarray

    @property
    def layout(self) -> Layout:
        return self.problem.layout

    def clip_controls(self, controls: np.ndarray) -> np.ndarray:
        lay = self.layout
        return np.clip(controls, self.lbx[lay.u_idx], self.ubx[lay.u_idx])


@dataclass(frozen=True)
class Problem:
    """One solve's problem: its compiled shape, start, obstacles (as NLP rows), filled parameter vector and goal."""

    shape: _Shape
    x0: np.ndarray
    obstacles: ObstacleRows
    p: np.ndarray
    goal: np.ndarray

    def decision(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """A trajectory as a decision vector, with the slack that makes it satisfy the safety rows."""
        return self.shape.layout.decision(states, controls, self.obstacles.needed_slack(states))

    def cost(self, w: np.ndarray) -> float:
        return float(self.shape.problem.run_cost(w=w, p=self.p)["J"][0])


class FollowerPlanner:
    """Solves one follower's trajectory problem against earlier players' trajectories.

    One compiled solver per number of active obstacles (0 to
    ``cfg.max_obstacles``), built on first use and shared by every planner of
    the same ``(n_knots, backend, max_iter, tol, jit)``: a blind solve does not
    carry the rows and slacks of four empty slots (27 % faster with one
    obstacle than with four padded slots). ``accounting`` may be replaced by
    the caller's (a policy's), so the planner counts into it directly.
    """

    def __init__(
        self, env_cfg: DarrmsConfig, cfg: PlannerConfig | None = None, accounting: ComputeAccounting | None = None
    ) -> None:
        if not isinstance(env_cfg, DarrmsConfig):
            fail_type("env_cfg", env_cfg, "a DarrmsConfig")
        self.env_cfg = env_cfg
        self.cfg = cfg if cfg is not None else PlannerConfig()
        self.bounds = ControlBounds.from_config(env_cfg)
        self.accounting = accounting if accounting is not None else ComputeAccounting()
        self.work = 0
        """Solver work done, in :func:`~policies.planning.budget.solve_work` iteration-rows (what budgets spend)."""
        self._shapes: dict[int, _Shape] = {}

    @property
    def n_knots(self) -> int:
        return self.cfg.n_knots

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
        """Build every shape now rather than on first use (e.g. before timing); missing compiled solvers
        are compiled side by side first (:mod:`~policies.planning.solver_cache`)."""
        c = self.cfg
        counts = range(c.max_obstacles + 1)
        if c.jit:
            prepare_compiled([(c.n_knots, m, c.backend, c.max_iter, c.tol) for m in counts])
        for m in counts:
            self.shape(m)

    @property
    def compiled(self) -> bool:
        """Whether the solvers built so far run compiled C rather than CasADi's interpreter."""
        return bool(self._shapes) and all(sh.problem.jit for sh in self._shapes.values())

    # --- public ----------------------------------------------------------
    def solve(
        self,
        x0: np.ndarray,
        goal_xy: np.ndarray,
        obstacles: Sequence[Trajectory] = (),
        warm: Plan | Sequence[Plan] | None = None,
        n_starts: int = 1,
    ) -> Plan:
        """Plan from ``x0`` toward ``goal_xy`` around ``obstacles`` (earlier players' trajectories).

        ``warm`` is a plan (typically the previous one through
        :func:`~policies.planning.plan.shift_plan`) or several; the solver starts
        from the cheapest of them and of its own goal-seeking seeds.
        ``n_starts > 1`` solves from that many of the cheapest starts and keeps
        the best plan, a guard against passing an obstacle on its dearer side
        (each start is one counted solve). A plan without slack that keeps
        clear of every obstacle's band has no side to choose: the later
        starts are skipped (the check is counted).

        Raises ``ValueError`` for bad inputs (NaN, wrong shapes, too many
        obstacles). A solver failure or exception never raises: it returns a
        flagged fallback plan (``fallback=True``) and counts it.
        """
        n_starts = integer("n_starts", n_starts, 1, 64)
        inst = self.problem(x0, goal_xy, obstacles)
        best: Plan | None = None
        failure, failed_iters = "", 0
        starts = self._starts(inst, warm)[:n_starts]
        for k, (guess, duals) in enumerate(starts):
            plan, failure_now, iters = self._solve_from(inst, guess, duals)
            if plan is None:
                failure, failed_iters = failure_now, failed_iters + iters
                continue
            if best is None or plan.cost < best.cost:
                best = plan
            if k + 1 < len(starts) and plan.max_slack <= 1e-6 and self._inactive(plan, obstacles):
                self.accounting.starts_skipped += len(starts) - k - 1
                break  # no obstacle binds: no side of one to choose, so another start finds nothing cheaper
        if best is None:
            return self._fallback(inst, failure, failed_iters)
        return best

    def fallback(
        self, x0: np.ndarray, goal_xy: np.ndarray, obstacles: Sequence[Trajectory] = (), status: str = ""
    ) -> Plan:
        """The counted fallback plan without a solve: for a caller whose solve raised."""
        return self._fallback(self.problem(x0, goal_xy, obstacles), status)

    def cost_floor(self, x0: np.ndarray, goal_xy: np.ndarray) -> float:
        """A lower bound on the cost of any plan from ``x0``, with or without obstacles, in closed form (no solve).

        No plan gets nearer the goal by knot ``k`` than the distance it could
        cover by then at full acceleration up to ``v_max`` (the model's RK4
        step moves a unicycle at most the trapezoid of its knot speeds), nor
        keeps its speed nearer ``v_max`` than that; effort and slack cost at
        least nothing. So a calm set proves, for free, that no reorder can win.
        """
        c, b, n = self.cfg, self.bounds, self.cfg.n_knots
        t = np.arange(n + 1) * c.knot_dt_s
        v0 = max(float(x0[V]), 0.0)
        v = np.minimum(b.v_max, v0 + b.a_max * t)
        v[0] = v0  # the start is not bound by v_max
        covered = np.concatenate([[0.0], np.cumsum((v[:-1] + v[1:]) * 0.5 * c.knot_dt_s)])
        gap = np.maximum(float(np.hypot(*(np.asarray(goal_xy) - x0[:2]))) - covered[1:], 0.0)
        huber = np.sqrt(gap**2 + c.goal_delta_m**2) - c.goal_delta_m
        return float(c.w_goal * huber.sum() + c.w_terminal * huber[-1] + c.w_speed * ((b.v_max - v[1:]) ** 2).sum())

    def keeps_clear(self, plan: Plan, obstacles: Sequence[Trajectory], by_m: float, first_knot: int = 0) -> bool:
        """Whether ``plan`` stays more than ``by_m`` outside each obstacle's band (``d_safe_m + kappa*sigma``)
        at every knot from ``first_knot`` on; the bytes read are counted (``check_bytes``, see
        :func:`~policies.planning.plan.keeps_clear`)."""
        c = self.cfg
        clear, nbytes = keeps_clear(plan.trajectory(), obstacles, c.d_safe_m + by_m, c.kappa, first_knot)
        self.accounting.check_bytes += nbytes
        return clear

    def reuse(self, plan: Plan, obstacles: Sequence[Trajectory], changed: Sequence[Trajectory]) -> Plan | None:
        """``plan`` as the solution against ``obstacles``, if it keeps strictly clear of every ``changed`` one.

        ``changed`` are the obstacles that ``plan``'s own problem and this one
        do not share. Clear of them by ``REUSE_CLEARANCE_M`` at every knot,
        their rows are inactive, so ``plan`` meets this problem's optimality
        conditions with the same cost: no solve is needed. Returns it with its
        clearance figures against ``obstacles``, or ``None``. The check is
        counted (``plan_checks``, ``check_bytes``; ``nodes_reused`` on success).
        """
        if not self._inactive(plan, changed):
            return None
        self.accounting.nodes_reused += 1
        clearance, margin = self._obstacle_rows(obstacles).clearance(plan.states)
        return dataclasses.replace(plan, min_clearance_m=clearance, min_margin_m=margin)

    def _inactive(self, plan: Plan, obstacles: Sequence[Trajectory]) -> bool:
        """Whether ``plan`` keeps strictly clear (``REUSE_CLEARANCE_M``) of every obstacle's band: their rows are
        inactive. The check is counted (``plan_checks``, ``check_bytes``)."""
        self.accounting.plan_checks += 1
        return self.keeps_clear(plan, obstacles, REUSE_CLEARANCE_M, first_knot=1)

    def problem(self, x0: np.ndarray, goal_xy: np.ndarray, obstacles: Sequence[Trajectory] = ()) -> Problem:
        """The checked problem of one solve (its parameter vector filled by name)."""
        x0 = finite_array("x0", x0, (STATE_DIM,))
        goal_xy = finite_array("goal_xy", goal_xy, (2,))
        rows = self._obstacle_rows(obstacles)
        sh = self.shape(rows.count)
        c, b = self.cfg, self.bounds
        bounds = {"v_max": b.v_max, "a_min": b.a_min, "a_max": b.a_max, "omega_max": b.omega_max}
        values: dict[str, Any] = {name: bounds[name] if name in bounds else getattr(c, name) for name in SCALARS}
        values.update(x0=x0, goal=goal_xy, obs=rows.positions, r2=rows.r2, row_scale=rows.scale)
        return Problem(sh, x0, rows, sh.layout.params.fill(values), goal_xy)

    def cost(self, inst: Problem, states: np.ndarray, controls: np.ndarray) -> float:
        """The true penalised NLP cost of a trajectory (with the slack it needs)."""
        return inst.cost(inst.decision(states, controls))

    def dynamics_residual(self, states: np.ndarray, controls: np.ndarray) -> float:
        """Largest ``|x_{k+1} - rk4(x_k, u_k)|`` of the planner's own dynamics rows on a trajectory."""
        inst = self.problem(np.asarray(states[0], dtype=float), np.zeros(2))
        lay = inst.shape.layout
        g = np.asarray(inst.shape.problem.g_fn(lay.decision(states, controls), inst.p)).ravel()
        return float(np.abs(g[lay.gap_rows]).max())

    # --- internals -------------------------------------------------------
    def _solve_from(self, inst: Problem, guess: np.ndarray, duals: Duals | None) -> tuple[Plan | None, str, int]:
        """One counted solve: the plan, or ``None`` with the reason and iterations spent."""
        self.accounting.solves += 1
        try:
            out, solver_stats = self._call(inst, guess, duals)
        except Exception as exc:  # noqa: BLE001 - a solver crash must not end the episode
            self.work += solve_work(0, inst.shape.layout.n_obs)
            return None, f"exception: {type(exc).__name__}: {exc}", 0
        ok, status, iters = backends.status(solver_stats)
        self.accounting.solver_iterations += iters
        self.work += solve_work(iters, inst.shape.layout.n_obs)
        w = out["x"]
        if not ok or not np.all(np.isfinite(w)):
            return None, f"solver failed: {status}", iters
        lay = inst.shape.layout
        # Interior-point bound relaxation leaves controls ~1e-8 outside; the env would clip them anyway.
        controls = inst.shape.clip_controls(w[lay.u_idx])
        plan = self._plan(inst, w[lay.x_idx], controls, w[lay.s_idx], float(out["f"]), iters, status, False, out)
        return plan, "", iters

    def _call(self, inst: Problem, guess: np.ndarray, duals: Duals | None) -> tuple[dict[str, Any], dict[str, Any]]:
        """One solver call; counts the bytes of every vector passed in and kept from it.

        Counted: the parameter vector, the primal guess, the dual guesses when
        warm-started, and the primal solution and, for backends that warm-start
        from them, the multipliers returned (kept on the plan as the next warm
        start). The constant bound templates are not.
        """
        sh, backend = inst.shape, self.cfg.backend
        args = {"x0": guess, "p": inst.p, "lbx": sh.lbx, "ubx": sh.ubx, "lbg": sh.problem.lbg, "ubg": sh.problem.ubg}
        sent = [guess, inst.p]
        keep = backends.kept_outputs(backend)
        if duals is not None and backends.takes_duals(backend):
            args["lam_x0"], args["lam_g0"] = duals
            sent += list(duals)
        self.accounting.planner_bytes += sum(a.nbytes for a in sent)
        run = sh.problem.run_solver
        sol = run(**args)
        out: dict[str, Any] = {key: sol[key] for key in keep}
        out["f"] = float(sol["f"][0])
        self.accounting.planner_bytes += sum(out[key].nbytes for key in keep)
        return out, run.stats()

    def _starts(self, inst: Problem, warm: Plan | Sequence[Plan] | None) -> list[tuple[np.ndarray, Duals | None]]:
        """Seed candidates and warm plans, cheapest first by the true penalised cost.

        A goal-seeking guess that runs through an obstacle leaves the solver in
        a slack-paying local minimum; seeds aimed off to either side let it
        start in the cheaper homotopy class. A warm plan wins ties (it usually
        sits next to a solution) and brings its multipliers along when they fit.
        """
        lay = inst.shape.layout
        out = inst.shape.problem.run_seeds(p=inst.p)
        seed_costs = out["J"]
        seeds = out["W"].reshape(lay.n_w, seed_costs.size, order="F")
        ranked: list[tuple[float, int, int, np.ndarray, Duals | None]] = [
            (float(c), 1, i, seeds[:, i], None) for i, c in enumerate(seed_costs)
        ]
        for i, plan in enumerate(_as_plans(warm)):
            w = self._warm_vector(inst, plan)
            if w is None:
                continue
            duals = None
            lam_x, lam_g = plan.lam_x, plan.lam_g
            if lam_x is not None and lam_g is not None and lam_x.shape == (lay.n_w,) and lam_g.shape == (lay.n_g,):
                duals = (lam_x, lam_g)
            ranked.append((inst.cost(w), 0, i, w, duals))
        ranked.sort(key=lambda r: r[:3])
        return [(w, duals) for _, _, _, w, duals in ranked]

    def _warm_vector(self, inst: Problem, plan: Plan) -> np.ndarray | None:
        """A warm plan as a decision vector starting at ``x0``; ``None`` if it holds NaN."""
        n = self.cfg.n_knots
        if plan.states.shape != (n + 1, STATE_DIM) or plan.controls.shape != (n, CONTROL_DIM):
            fail("warm plan shape", (plan.states.shape, plan.controls.shape), f"states ({n + 1}, 4), controls ({n}, 2)")
        if not (np.all(np.isfinite(plan.states)) and np.all(np.isfinite(plan.controls))):
            return None
        states = plan.states.copy()
        states[0] = inst.x0
        return inst.decision(states, inst.shape.clip_controls(plan.controls))

    def _obstacle_rows(self, obstacles: Sequence[Trajectory]) -> ObstacleRows:
        """The earlier players' trajectories as the NLP's rows (the one conversion at the boundary)."""
        trajs = [obstacles] if isinstance(obstacles, Trajectory) else list(obstacles)  # one, as choose_order takes
        n1, m_max = self.cfg.n_knots + 1, self.cfg.max_obstacles
        for t in trajs:
            if not isinstance(t, Trajectory):
                fail_type("obstacles", t, "Trajectory objects")
            if t.positions.shape[0] != n1:
                fail("obstacle knots", t.positions.shape[0], f"the planner's n_knots + 1 = {n1}")
        if len(trajs) > m_max:
            fail("obstacles", f"{len(trajs)} trajectories", f"at most max_obstacles = {m_max}")
        if not trajs:
            return ObstacleRows.build(np.zeros((0, n1, 2)), np.zeros((0, n1)))
        pos = np.stack([t.positions for t in trajs])
        sig = np.stack([t.sigma for t in trajs])
        return ObstacleRows.build(pos, (self.cfg.d_safe_m + self.cfg.kappa * sig) ** 2)

    def _fallback(self, inst: Problem, status: str, iters: int = 0) -> Plan:
        """Goal seeking while every obstacle keeps its distance; else brake at a_min and turn away from the
        nearest, through the shared model.

        An obstacle is too near when, at any knot until the agent could have stopped, it comes inside its
        band (``d_safe_m + kappa*sigma``) plus the braking distance of where the agent is now. Goal seeking
        when clear keeps agents progressing (and arriving) when every solve fails; braking for ever left
        them all truncated.
        """
        self.accounting.fallbacks += 1
        obs_pos, band, b, dt = inst.obstacles.positions, inst.obstacles.r, self.bounds, self.cfg.knot_dt_s

        def law(k: int, s: np.ndarray) -> np.ndarray:
            if obs_pos.shape[0]:
                rel = obs_pos[:, k, :] - s[:2]
                j = int(np.argmin(np.einsum("ij,ij->i", rel, rel)))
                stopping_s = s[V] / -b.a_min
                ahead = slice(k, min(k + int(math.ceil(stopping_s / dt)) + 2, obs_pos.shape[1]))
                gap = np.linalg.norm(obs_pos[:, ahead, :] - s[:2], axis=-1)
                if np.any(gap < band[:, ahead] + s[V] * stopping_s / 2.0):
                    bearing = math.atan2(rel[j, 1], rel[j, 0]) - s[THETA]
                    bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
                    return np.array([b.a_min, -b.omega_max if bearing >= 0 else b.omega_max])
            return goal_seeking_controls(s[None], inst.goal[None], b.v_max, b)[0]

        states, controls = rollout(inst.x0, law, self.cfg.n_knots, model_step(b, self.cfg.knot_dt_s))
        w = inst.decision(states, controls)
        slack = w[inst.shape.layout.s_idx]
        return self._plan(inst, states, controls, slack, inst.cost(w), iters, status, True, {})

    def _plan(
        self,
        inst: Problem,
        states: np.ndarray,
        controls: np.ndarray,
        slack: np.ndarray,
        cost: float,
        iters: int,
        status: str,
        fallback: bool,
        duals: dict[str, Any],
    ) -> Plan:
        """A solved or fallback plan with its clearance figures."""
        clearance, margin = inst.obstacles.clearance(states)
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
            lam_g=duals.get("lam_g"),
            lam_x=duals.get("lam_x"),
        )


def _as_plans(warm: Plan | Sequence[Plan] | None) -> list[Plan]:
    if warm is None:
        return []
    if isinstance(warm, Plan):
        return [warm]
    plans = list(warm)
    for plan in plans:
        if not isinstance(plan, Plan):
            fail_type("warm", plan, "Plan objects or None")
    return plans
