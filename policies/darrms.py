"""The DARRMS team policy (paper Algorithm 1, DESIGN §4) and its fixed-radius twins.

Every replanning period ``T`` (and at once when an agent starts attending
someone new) the team:

1. observes, each agent within its own radius;
2. predicts each attended non-cooperative agent with filterpy;
3. measures sigma from the predicted covariance;
4. builds the interaction set from the attention graph;
5.-6. plays the Stackelberg game over the interacting followers in the order
   of play chosen by exhaustive search or branch and bound;
7. re-optimises every agent's radius by projected gradient descent.

Agents outside the interaction set follow gamma_opt (goal seeking, no solve).
A safety check runs every step and overrides a plan that would bring the agent
within the collision distance of anyone it perceives; overrides are counted.

Information: an agent uses its own pose and goal (its info), its radius-
limited observation, and what attended teammates send (their goal and plan).
Interaction components relay those messages along attention edges. The policy
never reads the env's hidden state, so an agent outside every radius cannot
change any decision (``tests/test_darrms.py`` checks this).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, decode, from_physical, goal_seeking_controls, step
from policies.base import Actions, ComputeAccounting, Infos, Observations, coop_agents, own_states
from policies.ordering import FollowerSpec, LeaderPrediction, OrderCache, choose_order
from policies.prediction import PREDICTOR_KINDS, Prediction, Predictor, make_predictor
from policies.radius import RadiusWeights, choose_radius
from policies.stackelberg import FollowerPlanner, Plan, PlannerConfig, PlannerStats, shift_plan

RADIUS_MODES = ("adaptive", "fixed", "sensor")


@dataclass(frozen=True)
class DarrmsParams:
    """Knobs of the team policy; the defaults are the benchmark's."""

    replan_period: int = 10  # T, steps (1 s at dt = 0.1 s)
    radius_mode: str = "adaptive"  # 'fixed': baseline_radius; 'sensor': r_obs
    fixed_radius_m: float | None = None  # for 'fixed'; None means the config's baseline_radius
    predictor: str = "cv"
    # 20 knots of 0.2 s: a 4 s horizon whose knots fall on env steps (dt = 0.1 s).
    planner: PlannerConfig = field(default_factory=lambda: PlannerConfig(knot_dt_s=0.2))
    # While interacting an agent attends as far as it plans: the planner's horizon.
    radius: RadiusWeights = field(default_factory=lambda: RadiusWeights(horizon_star_s=4.0))
    exhaustive_max: int = 3
    node_cap: int = 64
    safety_horizon_s: float = 2.0
    safety_margin_m: float = 1.0

    def __post_init__(self) -> None:
        if self.radius_mode not in RADIUS_MODES:
            _bad("radius_mode", self.radius_mode, f"one of {list(RADIUS_MODES)}")
        if self.predictor not in PREDICTOR_KINDS:
            _bad("predictor", self.predictor, f"one of {list(PREDICTOR_KINDS)}")
        for name, low in (("replan_period", 1), ("exhaustive_max", 0), ("node_cap", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                _bad(name, value, f"an integer >= {low}")
        for name in ("safety_horizon_s", "safety_margin_m"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value >= 0)
            ):
                _bad(name, value, "a finite number >= 0")
        r = self.fixed_radius_m
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0):
            _bad("fixed_radius_m", r, "None or a finite radius > 0 m (checked against [r_min, r_max] at reset)")


def _bad(name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"DarrmsParams {name!r} = {value!r} is not allowed; allowed: {allowed}")


@dataclass
class _Neighbour:
    """One perceived agent, in the world frame, from an agent's own observation."""

    id: int
    pos: np.ndarray
    vel: np.ndarray
    noncoop: bool


@dataclass
class _Track:
    predictor: Predictor
    last_step: int


class DarrmsPolicy:
    """Adaptive attention radius + Stackelberg planning for the cooperative team."""

    name = "darrms"

    def __init__(self, params: DarrmsParams | None = None) -> None:
        self.params = params or DarrmsParams()
        self.accounting = ComputeAccounting()
        self._cfg: DarrmsConfig | None = None
        self._planner: FollowerPlanner | None = None

    # --- episode ----------------------------------------------------------------
    def reset(self, env_config: DarrmsConfig, seed: int | None = None) -> None:
        del seed  # the policy is deterministic given its observations
        r = self.params.fixed_radius_m
        if r is not None and not env_config.r_min <= r <= env_config.r_max:
            _bad("fixed_radius_m", r, f"[r_min, r_max] = [{env_config.r_min}, {env_config.r_max}] m")
        if self._planner is None or self._cfg != env_config:
            self._planner = FollowerPlanner(env_config, self.params.planner)
            self._planner.warm_up()  # build the solvers here, outside any timed act()
        self._cfg = env_config
        self._bounds = ControlBounds.from_config(env_config)
        self.accounting = ComputeAccounting()
        self._planner.stats = PlannerStats()  # counts restart with the episode
        self._step = 0
        self._radius: dict[str, float] = {}
        self._plans: dict[str, tuple[Plan, int]] = {}
        self._tracks: dict[tuple[str, int], _Track] = {}
        self._partners: dict[str, frozenset[int]] = {}
        self._interacting: set[str] = set()
        self._names: dict[int, str] = {}
        self._ids: dict[str, int] = {}
        self._replan_next: set[str] = set()  # agents whose component replans next step
        self._predictions: dict[tuple[str, int], Prediction] = {}
        self._order_cache = OrderCache()

    def act(self, observations: Observations, infos: Infos) -> Actions:
        cfg = self._require_reset()
        agents = coop_agents(observations, infos)
        if not agents:
            self._step += 1
            return {}
        states, goals = own_states(agents, infos)
        pose, goal = dict(zip(agents, states, strict=True)), dict(zip(agents, goals, strict=True))
        self._ids = {a: int(infos[a]["agent_id"]) for a in agents}
        self._names = {i: a for a, i in self._ids.items()}
        seen = {a: self._perceive(observations[a], infos[a]) for a in agents}
        for a in agents:
            self._radius.setdefault(a, self._initial_radius())
            self.accounting.perception_bytes += infos[a]["perception_bytes"]
        self._predictions = {}
        self._update_tracks(agents, seen)

        tick = self._step % self.params.replan_period == 0
        # Off the period, only components with news replan: someone newly attended, or an override.
        news = {a for a in agents if frozenset(n.id for n in seen[a]) - self._partners.get(a, frozenset())}
        triggered = set(agents) if tick else (news | self._replan_next) & set(agents)
        if triggered:
            self._replan(agents, pose, goal, seen, triggered)
        if tick:
            self._update_radii(agents, pose, seen)

        actions = {}
        self._replan_next = set()
        for a in agents:
            u = self._control(a, pose[a], goal[a])
            evasive = self._safety_check(a, pose[a], u, seen[a])
            if evasive is not None:
                u = evasive
                self.accounting.safety_overrides += 1
                self._replan_next.add(a)
            actions[a] = from_physical(u[0], u[1], self._radius[a], cfg)
        self.accounting.agent_steps += len(agents)
        self.accounting.interacting_agent_steps += sum(a in self._interacting for a in agents)
        self._step += 1
        return actions

    # --- 1. observe ---------------------------------------------------------------
    def _perceive(self, obs: np.ndarray, info: dict[str, Any]) -> list[_Neighbour]:
        """The agent's perceived neighbours, in the world frame the env's info already gives."""
        view = decode(obs)
        ids, pos, vel = info["neighbor_ids"], info["neighbor_pos"], info["neighbor_vel"]
        return [
            _Neighbour(id=int(ids[k]), pos=pos[k], vel=vel[k], noncoop=bool(view.noncoop[k]))
            for k in np.flatnonzero(view.present)
        ]

    # --- 2.-3. predict and measure uncertainty -------------------------------------
    def _update_tracks(self, agents: list[str], seen: dict[str, list[_Neighbour]]) -> None:
        cfg = self._require_reset()
        for a in agents:
            for n in seen[a]:
                if not n.noncoop:
                    continue
                key = (a, n.id)
                track = self._tracks.get(key)
                if track is None:
                    track = _Track(make_predictor(self.params.predictor, meas_std_m=max(cfg.pos_noise_std, 1e-3)), -1)
                    self._tracks[key] = track
                    track.predictor.update(n.pos, cfg.dt, velocity_xy=n.vel)
                else:
                    track.predictor.update(n.pos, (self._step - track.last_step) * cfg.dt)
                track.last_step = self._step
                self.accounting.prediction_bytes += track.predictor.state_nbytes + n.pos.nbytes

    def _prediction(self, agent: str, target: int) -> Prediction | None:
        """``agent``'s prediction of ``target`` this step (made once, counted once), if it tracks it now."""
        key = (agent, target)
        track = self._tracks.get(key)
        if track is None or track.last_step != self._step:
            return None
        if key not in self._predictions:
            pcfg = self.params.planner
            pred = track.predictor.predict(pcfg.n_knots, pcfg.knot_dt_s)
            self.accounting.prediction_bytes += pred.nbytes
            self._predictions[key] = pred
        return self._predictions[key]

    def _leader(self, members: list[str], leader_id: int) -> LeaderPrediction | None:
        """The leader's trajectory as the first member attending it predicts it.

        Members are cooperatively connected, so the prediction reaches the rest
        of the component as a message.
        """
        for a in members:
            pred = self._prediction(a, leader_id)
            if pred is not None:
                knot = self.params.planner.knot_dt_s
                start = pred.mean[0] - pred.velocity * knot  # back to "now" from the first knot
                positions = np.vstack([start, pred.mean])
                sigma = np.concatenate([[pred.sigma_per_step[0]], pred.sigma_per_step])
                return LeaderPrediction(positions, sigma)
        return None

    # --- 4.-6. interaction set, order of play, Stackelberg solves --------------------
    def _replan(
        self,
        agents: list[str],
        pose: dict[str, np.ndarray],
        goal: dict[str, np.ndarray],
        seen: dict[str, list[_Neighbour]],
        triggered: set[str],
    ) -> None:
        """Replan every component holding a triggered agent; the others keep their plans."""
        assert self._planner is not None
        if triggered.issuperset(agents):
            self._interacting = set()  # a full replan re-derives who interacts
        keys = set()
        for members, leader_ids in _components(agents, self._ids, seen):
            key = (frozenset(self._ids[a] for a in members), tuple(leader_ids))
            keys.add(key)
            if not triggered.intersection(members):
                continue
            if not leader_ids and len(members) < 2:
                self._interacting.discard(members[0])
                self._plans.pop(members[0], None)  # gamma_opt: no solve
                continue
            self._interacting.update(members)
            leaders = [lead for lead in (self._leader(members, j) for j in leader_ids) if lead is not None]
            leaders = leaders[: self._planner.cfg.max_obstacles]
            self._play(members, pose, goal, leaders, key[1])
        for a in triggered:
            self._partners[a] = frozenset(n.id for n in seen[a])
        self._order_cache.retain(keys)

    def _play(
        self,
        members: list[str],
        pose: dict[str, np.ndarray],
        goal: dict[str, np.ndarray],
        leaders: list[LeaderPrediction],
        context: tuple[int, ...],
    ) -> None:
        planner = self._planner
        assert planner is not None
        specs, warm = [], {}
        for i, a in enumerate(members):
            specs.append(FollowerSpec(id=self._ids[a], x0=_unwrapped(pose[a], self._plans.get(a)), goal=goal[a]))
            if a in self._plans:
                plan, start = self._plans[a]
                warm[i] = shift_plan(plan, self._knots_since(start))
        before = dataclasses.replace(planner.stats)
        result = choose_order(
            planner,
            specs,
            leaders,
            warm=warm,
            exhaustive_max=self.params.exhaustive_max,
            node_cap=self.params.node_cap,
            cache=self._order_cache,
            context=context,
        )
        after = planner.stats
        self.accounting.solves += after.solves - before.solves
        self.accounting.solver_iterations += after.solver_iterations - before.solver_iterations
        self.accounting.fallbacks += after.fallbacks - before.fallbacks
        self.accounting.planner_bytes += after.bytes_processed - before.bytes_processed
        # Messages inside the component: every member receives every other member's goal and
        # plan, and the leaders' predictions from the member that made them.
        sent = {members[i]: goal[members[i]].nbytes + plan.positions().nbytes for i, plan in result.plans.items()}
        self.accounting.message_bytes += sum(sent.values()) * (len(members) - 1)
        for lead in leaders:
            self.accounting.message_bytes += (lead.positions.nbytes + lead.sigma.nbytes) * (len(members) - 1)
        for i, plan in result.plans.items():
            self._plans[members[i]] = (plan, self._step)

    def _knots_since(self, start_step: int) -> int:
        cfg = self._require_reset()
        return int(round((self._step - start_step) * cfg.dt / self.params.planner.knot_dt_s))

    # --- 7. the radius ---------------------------------------------------------------
    def _initial_radius(self) -> float:
        cfg = self._require_reset()
        mode = self.params.radius_mode
        if mode == "fixed":
            return float(self.params.fixed_radius_m if self.params.fixed_radius_m is not None else cfg.baseline_radius)
        if mode == "sensor":
            return float(min(cfg.r_obs, cfg.r_max))
        return float(cfg.r_max)  # DARRMS starts wide and shrinks once it has looked around

    def _update_radii(self, agents: list[str], pose: dict[str, np.ndarray], seen: dict[str, list[_Neighbour]]) -> None:
        if self.params.radius_mode != "adaptive":
            return
        cfg = self._require_reset()
        for a in agents:
            v_close = max((_closing_speed(pose[a], n) for n in seen[a]), default=0.0)
            preds = [self._prediction(a, n.id) for n in seen[a] if n.noncoop]
            sigmas = [p.sigma for p in preds if p is not None]
            result = choose_radius(
                self.params.radius,
                v_close=max(v_close, 0.0),
                sigma=max(sigmas, default=0.0),
                n=1 + len(seen[a]),
                interacting=a in self._interacting,
                v_self=float(pose[a][2]),
                v_max=cfg.v_max,
                r_min=cfg.r_min,
                r_max=cfg.r_max,
                r_prev=self._radius[a],
            )
            self._radius[a] = result.radius_m

    # --- acting and the safety check ---------------------------------------------------
    def _control(self, agent: str, pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
        cfg = self._require_reset()
        entry = self._plans.get(agent)
        if entry is not None:
            plan, start = entry
            k = int((self._step - start) * cfg.dt / plan.knot_dt_s + 1e-9)
            if k < plan.n_knots:  # a fallback plan (brake, steer away) is flown like any other
                return plan.controls[k]
        return goal_seeking_controls(pose[None], goal[None], cfg.v_max, self._bounds)[0]

    def _safety_check(self, agent: str, pose: np.ndarray, u: np.ndarray, seen: list[_Neighbour]) -> np.ndarray | None:
        """``None`` if the agent's path keeps clear of everyone it perceives; else the best evasive control.

        Its own path and attended teammates' come from their plans (messages),
        others' from constant velocity, over the safety horizon. When the
        path comes within the collision distance plus a margin, the constant
        control among {brake, hold, accelerate} x {left, straight, right} that
        keeps the largest clearance takes over; braking alone would leave the
        agent in the way of a non-cooperative agent that drives at it.
        """
        if not seen or self.params.safety_horizon_s == 0:
            return None
        cfg = self._require_reset()
        steps = max(1, int(round(self.params.safety_horizon_s / cfg.dt)))
        t = np.arange(1, steps + 1) * cfg.dt
        others = np.stack([self._expected_path(n, t) for n in seen])  # (m, steps, 2)
        limit = cfg.collision_distance + self.params.safety_margin_m
        mine = self._planned(agent, t)
        if mine is None:
            mine = _constant_control_paths(pose, u[None], self._bounds, cfg.dt, steps)[0]
        if _min_gap(mine, others) >= limit:
            return None
        candidates = np.array(
            [[a, w] for a in (cfg.a_min, 0.0, cfg.a_max) for w in (-cfg.omega_max, 0.0, cfg.omega_max)]
        )
        clear = [_min_gap(p, others) for p in _constant_control_paths(pose, candidates, self._bounds, cfg.dt, steps)]
        return candidates[int(np.argmax(clear))]

    def _expected_path(self, n: _Neighbour, t: np.ndarray) -> np.ndarray:
        mate = self._names.get(n.id)
        planned = self._planned(mate, t) if mate is not None else None
        return planned if planned is not None else n.pos + t[:, None] * n.vel

    def _planned(self, agent: str | None, t: np.ndarray) -> np.ndarray | None:
        """An agent's planned positions ``t`` seconds from now, or ``None`` without a live plan."""
        entry = self._plans.get(agent) if agent is not None else None
        if entry is None:
            return None
        cfg = self._require_reset()
        plan, start = entry
        knots = np.arange(plan.n_knots + 1) * plan.knot_dt_s
        when = (self._step - start) * cfg.dt + t
        if when[-1] > knots[-1]:
            return None
        pos = plan.positions()
        return np.column_stack([np.interp(when, knots, pos[:, 0]), np.interp(when, knots, pos[:, 1])])

    def _require_reset(self) -> DarrmsConfig:
        if self._cfg is None:
            raise RuntimeError(f"{type(self).__name__}.act() called before reset(env_config)")
        return self._cfg


def _constant_control_paths(
    pose: np.ndarray, controls: np.ndarray, bounds: ControlBounds, dt_s: float, steps: int
) -> np.ndarray:
    """``(c, steps, 2)`` positions holding each of ``c`` controls, through the shared dynamics."""
    states = np.repeat(pose[None], len(controls), axis=0)
    out = np.empty((len(controls), steps, 2))
    for k in range(steps):
        states = step(states, controls, bounds, dt_s)
        out[:, k] = states[:, :2]
    return out


def _min_gap(path: np.ndarray, others: np.ndarray) -> float:
    """Smallest distance between ``path`` ``(steps, 2)`` and any of ``others`` ``(m, steps, 2)``."""
    return float(np.min(np.linalg.norm(others - path[None], axis=-1)))


def _unwrapped(pose: np.ndarray, entry: tuple[Plan, int] | None) -> np.ndarray:
    """The pose with its heading unwrapped near the previous plan's, so warm starts stay close."""
    if entry is None:
        return pose
    ref = entry[0].states[0, 3]
    out = pose.copy()
    out[3] = ref + math.remainder(pose[3] - ref, 2 * math.pi)
    return out


def _closing_speed(pose: np.ndarray, n: _Neighbour) -> float:
    d = n.pos - pose[:2]
    dist = float(np.linalg.norm(d))
    own_vel = pose[2] * np.array([math.cos(pose[3]), math.sin(pose[3])])
    return 0.0 if dist == 0 else float(-(n.vel - own_vel) @ d / dist)


def _components(
    agents: list[str], ids: dict[str, int], seen: dict[str, list[_Neighbour]]
) -> list[tuple[list[str], list[int]]]:
    """Interaction components: (cooperative members, ids of the non-cooperative agents they attend).

    Members are joined only by cooperative attention edges, along which
    messages can travel; two agents that merely attend the same
    non-cooperative agent are separate components, each playing against it.
    """
    parent = {a: a for a in agents}
    by_id = {ids[a]: a for a in agents}

    def find(a: str) -> str:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in agents:
        for n in seen[a]:
            if not n.noncoop and n.id in by_id:
                parent[find(by_id[n.id])] = find(a)
    groups: dict[str, tuple[list[str], set[int]]] = {}
    for a in agents:
        members, leaders = groups.setdefault(find(a), ([], set()))
        members.append(a)
        leaders.update(n.id for n in seen[a] if n.noncoop)
    return [(members, sorted(leaders)) for members, leaders in groups.values()]


class FixedRadiusPolicy(DarrmsPolicy):
    """The paper's baseline: the same planner at a fixed 100 m radius (the config's ``baseline_radius``)."""

    name = "fixed"

    def __init__(self, params: DarrmsParams | None = None) -> None:
        super().__init__(_with_mode(params, "fixed"))


class FullAttentionPolicy(DarrmsPolicy):
    """The same planner attending everything the sensor sees (r = r_obs)."""

    name = "full_attention"

    def __init__(self, params: DarrmsParams | None = None) -> None:
        super().__init__(_with_mode(params, "sensor"))


def _with_mode(params: DarrmsParams | None, mode: str) -> DarrmsParams:
    return dataclasses.replace(params or DarrmsParams(), radius_mode=mode)
