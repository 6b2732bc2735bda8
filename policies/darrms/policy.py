"""The DARRMS team policy (paper Algorithm 1, DESIGN §4) and its fixed-radius twins.

Every replanning period ``T`` (and at once when an agent starts attending
someone new) the team:

1. observes, each agent within its own radius (:mod:`.perception`);
2. predicts each attended non-cooperative agent with filterpy (:mod:`.tracks`);
3. measures sigma from the predicted covariance;
4. builds the interaction set from the attention graph (:mod:`.interaction`);
5.-6. plays the Stackelberg game over the interacting followers in the order
   of play chosen by exhaustive search or branch and bound (:mod:`policies.planning`);
7. re-optimises every agent's radius (:mod:`.radius_strategy`).

Agents outside the interaction set follow gamma_opt (goal seeking, no solve).
A safety check (:mod:`.safety`) runs every step and overrides a plan that
would bring the agent within the collision distance of anyone it perceives;
overrides are counted.

Information: an agent uses its own pose and goal (its info), its radius-
limited observation, and what attended teammates send (their goal and plan).
Interaction components relay those messages along attention edges. An agent
whose observation slots are all taken is also told of the agents within its
radius that they left out (:func:`.perception.beyond_slots`). The policy
never reads the env's hidden state, so an agent outside every radius cannot
change any decision (``tests/test_darrms.py`` checks this).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, from_physical, goal_seeking_controls, obs_dim
from darrms_env.checks import fail, fail_type
from policies.base import (
    Actions,
    ComputeAccounting,
    Infos,
    Observations,
    brake,
    checked_reset,
    coop_agents,
    own_states,
    refuse_unreadable,
    sound_rows,
)
from policies.darrms.interaction import InteractionState, LinkRule, components
from policies.darrms.params import DarrmsParams
from policies.darrms.perception import Neighbour, Roster, beyond_slots, perceive_team
from policies.darrms.plans import KeepRule, TeamPlans
from policies.darrms.radius_strategy import RADIUS_STRATEGIES, RadiusStrategy
from policies.darrms.safety import SafetyCheck
from policies.darrms.tracks import Tracks
from policies.planning import (
    FollowerPlanner,
    FollowerSpec,
    OrderResult,
    SolveBudget,
    Trajectory,
    choose_order,
    repair_order,
)

Poses = dict[str, np.ndarray]
Seen = dict[str, list[Neighbour]]

OBSERVE_INFO_KEYS = ("agent_id", "neighbor_ids", "neighbor_pos", "neighbor_vel", "perception_bytes", "attention_radius")
"""What perception reads from a cooperative agent's info, beyond its own state."""


class DarrmsPolicy:
    """Adaptive attention radius + Stackelberg planning for the cooperative team.

    Episode state lives in cohesive objects made at :meth:`reset`: ``tracks``
    (predictors), ``plans`` (live plans), ``interaction`` (partners, who
    interacts, cached orders) and ``radius`` (the radius strategy and radii).
    """

    name = "darrms"

    def __init__(self, params: DarrmsParams | None = None) -> None:
        self.params = _checked(params)
        self.accounting = ComputeAccounting()
        self._cfg: DarrmsConfig | None = None
        self._planner: FollowerPlanner | None = None

    # --- episode ----------------------------------------------------------------
    def check(self, env_config: DarrmsConfig) -> None:
        """Raise ``ValueError`` for parameters this world refuses (``fixed_radius_m`` beyond its radii), building nothing.

        :meth:`reset` would refuse them too, but only once an episode runs: a
        benchmark asks here first, before any episode does.
        """
        _check_world(env_config, self.params)
        RADIUS_STRATEGIES[self.params.radius_mode](env_config, self.params)

    def reset(self, env_config: DarrmsConfig, seed: int | None = None) -> None:
        env_config = checked_reset(env_config, seed)  # the policy is deterministic given its observations
        _check_world(env_config, self.params)
        p = self.params
        self.radius: RadiusStrategy = RADIUS_STRATEGIES[p.radius_mode](env_config, p)
        if self._planner is None or self._cfg != env_config:
            self._planner = FollowerPlanner(env_config, p.planner)
            self._planner.warm_up()  # build the solvers here, outside any timed act()
        self._cfg = env_config
        self._bounds = ControlBounds.from_config(env_config)
        self.accounting = ComputeAccounting()
        self._planner.accounting = self.accounting  # the planner counts straight into the policy's accounting
        self._step = 0
        self.plans = TeamPlans(env_config.dt)
        meas_std_m = max(env_config.pos_noise_std, 1e-3)
        horizon = (p.planner.n_knots, p.planner.knot_dt_s)
        self.tracks = Tracks(
            p.predictor, meas_std_m, env_config.dt, horizon, self.accounting, vel_std_m_s=env_config.vel_noise_std
        )
        self.interaction = InteractionState()
        self.interaction.orders.memory = round(p.order_memory_s / env_config.dt)
        self._safety = SafetyCheck(env_config, p.safety_horizon_s, p.safety_margin_m)
        self._safety.warm_up()
        self._roster = Roster({}, {})
        self._deferred: set[str] = set()
        self._evading: dict[str, np.ndarray] = {}  # this step's evasive paths, by agent
        self._futile: dict[tuple, tuple[int, float]] = {}  # set -> (step, slack) of a freeing that did not help
        d_safe = p.planner.d_safe_m
        self._link_rule = LinkRule(p.join_margin_m, d_safe + p.recede_margin_m)
        self._keep_rule = KeepRule(p.keep_horizon_s, p.keep_drift_m, d_safe, p.planner.kappa, p.keep_tolerance_m)

    def act(self, observations: Observations, infos: Infos) -> Actions:
        cfg = self._require_reset()
        agents = coop_agents(observations, infos, cfg)
        if not agents:
            self._step += 1
            return {}
        states, goals = own_states(agents, infos)
        sound = sound_rows(states, goals)
        actions = {}
        if not sound.all():  # an agent that cannot trust its own pose or goal brakes, out of the game this step
            unsound = np.array(agents)[~sound].tolist()
            actions, _ = self._actions(unsound, np.tile(brake(self._bounds), (len(unsound), 1)), cfg)
            self.accounting.input_faults += len(unsound)
            self.accounting.agent_steps += len(actions)
            agents, states, goals = [a for a, ok in zip(agents, sound, strict=True) if ok], states[sound], goals[sound]
            if not agents:
                self._step += 1
                return actions
        pose, goal = dict(zip(agents, states, strict=True)), dict(zip(agents, goals, strict=True))
        seen = self._observe(agents, observations, infos, pose, cfg)
        self.tracks.update(self._step, agents, seen)
        tick = self._step % self.params.replan_period == 0
        linked = self._links(agents, pose, seen, filtered=False)
        urgent = self.interaction.news(agents, linked, seen)
        triggered = set(agents) if tick else urgent
        if triggered:
            self._replan(agents, pose, goal, seen, triggered, urgent)
        if tick:
            self._update_radii(agents, pose, seen)
        # An overridden player whose set was deferred stays overridden until its set is decided.
        inter = self.interaction
        inter.replan_next, inter.overridden = self._deferred, inter.overridden & self._deferred
        self._evading = {}
        planned = self._controls(agents, states, goals)
        controls = {a: self._checked_control(a, pose[a], planned[a], seen[a]) for a in agents}
        controls.update(self._re_evade(pose, seen))
        team, mended = self._actions(agents, np.array([controls[a] for a in agents], dtype=float), cfg)
        actions.update(team)
        self.accounting.input_faults += mended
        self.accounting.agent_steps += len(agents)
        self.accounting.interacting_agent_steps += sum(a in self.interaction.interacting for a in agents)
        self._step += 1
        return actions

    def _actions(self, agents: list[str], u: np.ndarray, cfg: DarrmsConfig) -> tuple[Actions, int]:
        """The env's actions for ``agents``' controls ``u`` ``(n, 2)`` and radii, in one conversion for the team,
        and how many rows were mended. Never hand the env a NaN: a non-finite control brakes; a non-finite radius
        brakes too (who was within it is unknown) and looks as far as allowed. Checked here, converted unchecked."""
        radii = np.array([self.radius.radius(a) for a in agents])
        bad_r = ~np.isfinite(radii)
        bad = bad_r | ~np.isfinite(u).all(axis=1)
        u[bad], radii[bad_r] = brake(self._bounds), cfg.r_max
        out = from_physical(u[:, 0], u[:, 1], radii, cfg, checked=False)
        return dict(zip(agents, out, strict=True)), int(bad.sum())

    # --- 1. observe ---------------------------------------------------------------
    def _observe(
        self, agents: list[str], observations: Observations, infos: Infos, pose: Poses, cfg: DarrmsConfig
    ) -> Seen:
        shapes = sorted({np.shape(observations[a]) for a in agents})
        if shapes != [(obs_dim(cfg),)]:  # another world's slots would be read as this one's
            fail(
                "observations",
                f"shape {' and '.join(map(str, shapes))}",
                f"({obs_dim(cfg)},) per agent, as the world reset() was given makes them (k_neighbors = {cfg.k_slots})",
            )
        try:
            self._roster = Roster.of(agents, infos)
            seen, dropped, full = perceive_team(agents, observations, infos)
            perceived_bytes = sum(infos[a]["perception_bytes"] for a in agents)
            if cfg.k_slots >= cfg.n_agents - 1:  # with a slot for every other agent, none is left out
                full = set()
            reach = {a: min(float(infos[a]["attention_radius"]), cfg.r_obs) for a in full}  # the env's radius
        except (KeyError, TypeError, IndexError, ValueError) as e:  # shapes are checked above: no refusal of ours
            refuse_unreadable(dict.fromkeys(agents), infos, OBSERVE_INFO_KEYS, e)
            raise
        self.accounting.input_faults += dropped
        self.accounting.perception_bytes += perceived_bytes
        for a in agents:
            self.radius.radius(a)
        if full:
            seen, nbytes = beyond_slots(seen, full, pose, reach, self._roster)
            self.accounting.message_bytes += nbytes
        return seen

    # --- 4.-6. interaction set, order of play, Stackelberg solves --------------------
    def _links(self, agents: list[str], pose: Poses, seen: Seen, filtered: bool) -> Seen:
        """Whom each agent interacts with (:class:`LinkRule`); ``filtered``: judge leaders by their tracks' velocity."""
        partners = self.interaction.partners
        out = {}
        for a in agents:
            view = [self._tracked(a, n) for n in seen[a]] if filtered else seen[a]
            out[a] = self._link_rule.links(pose[a], self.radius.radius(a), view, partners.get(a, frozenset()))
        return out

    def _tracked(self, agent: str, n: Neighbour) -> Neighbour:
        """A non-cooperative neighbour with its track's filtered velocity, when tracked (no prediction made)."""
        est = self.tracks.filtered(agent, n.id) if n.noncoop else None
        return n if est is None else Neighbour(n.id, n.pos, est[1], True)

    def _replan(
        self, agents: list[str], pose: Poses, goal: Poses, seen: Seen, triggered: set[str], urgent: set[str]
    ) -> None:
        """Replan every component holding a triggered agent, urgent ones first, within the step's budget."""
        planner, p = self._require_planner(), self.params
        inter, ids = self.interaction, self._roster.ids
        linked = self._links(agents, pose, seen, filtered=True)
        if triggered.issuperset(agents):
            inter.interacting = set()  # a full replan re-derives who interacts
        budget = SolveBudget(planner, p.decision_budget_solves, p.decision_budget_ms, p.decision_budget_work)
        keys, done = set(), set()
        self._deferred = set()
        # Sets holding deferred or overridden players first, so a deferral is not deferred again behind news.
        parts = sorted(
            components(agents, ids, linked),
            key=lambda c: (not inter.replan_next.intersection(c[0]), not urgent.intersection(c[0])),
        )
        for members, leader_ids in parts:
            key = (frozenset(ids[a] for a in members), tuple(leader_ids))
            keys.add(key)
            if not triggered.intersection(members):
                continue
            if not leader_ids and len(members) < 2:
                inter.interacting.discard(members[0])
                self.plans.drop(members[0])  # gamma_opt: no solve
                done.update(members)
                continue
            inter.interacting.update(members)
            if budget.exhausted:
                self._deferred.update(members)  # keep flying the standing plans; decide next step
                self.accounting.decision_overruns += 1
                continue
            leaders = [lead for lead in (self.tracks.leader(members, j) for j in leader_ids) if lead is not None]
            leaders = leaders[: planner.cfg.max_obstacles]
            done.update(members)
            # News inside an unchanged, settled set changes nothing in its game: check, maybe keep;
            # an agent whose plan was overridden re-solves alone, in its place in the order.
            forced = self.interaction.overridden.intersection(members)
            if forced or not self._keep(members, pose, leaders, key):
                self._play(members, pose, goal, leaders, key[1], budget, forced)
        inter.settle(done, linked, seen, keys, self._step)

    def _keep(self, members: list[str], pose: Poses, leaders: list[Trajectory], key: tuple) -> bool:
        """Event-triggered re-solve: a settled set whose standing plans keep their margin is not re-solved."""
        if self._keep_rule.horizon_s <= 0.0 or not self.interaction.orders.settled(*key):
            return False
        kept, nbytes = self.plans.keeps_margin(members, pose, leaders, self._step, self._keep_rule)
        self.accounting.plan_checks += len(members)
        self.accounting.check_bytes += nbytes
        self.accounting.plans_kept += len(members) * kept
        return kept

    def _play(
        self,
        members: list[str],
        pose: Poses,
        goal: Poses,
        leaders: list[Trajectory],
        context: tuple[int, ...],
        budget: SolveBudget,
        forced: set[str] = frozenset(),
    ) -> None:
        """One component's game: order of play and plans; counts the messages it takes."""
        specs, warm = [], {}
        for i, a in enumerate(members):
            specs.append(FollowerSpec(id=self._roster.ids[a], x0=self.plans.start_state(a, pose[a]), goal=goal[a]))
            shifted = self.plans.warm(a, self._step)
            if shifted is not None:
                warm[i] = shifted
        p, planner, cache = self.params, self._require_planner(), self.interaction.orders
        # Event-triggered per player: each keeps its standing plan while it still clears everyone
        # before it and covers keep_horizon_s; overridden players re-solve. With keeps off
        # (keep_horizon_s = 0), a repair after overrides keeps the players before the first of them.
        keeps = p.keep_horizon_s > 0.0
        standing = {
            i: plan
            for i, plan in warm.items()
            if members[i] not in forced and self.plans.remaining_s(members[i], self._step) >= p.keep_horizon_s - 1e-9
        }
        order = cache.get(specs, context) if not keeps and forced and len(forced) < len(members) else None
        try:
            if order is not None:
                result = repair_order(planner, specs, order, standing, leaders, warm)
            else:
                decide = partial(
                    choose_order,
                    planner,
                    specs,
                    leaders,
                    warm=warm,
                    exhaustive_max=p.exhaustive_max,
                    node_cap=p.node_cap,
                    cache=cache,
                    context=context,
                    budget=budget,
                    min_gain=p.reorder_min_gain,
                )
                result = decide(standing=standing if keeps else None, keep_tolerance_m=p.keep_tolerance_m)
                if keeps and _slacked_around_kept(result.plans, warm) and budget.remaining_solves >= len(specs):
                    # A re-solve boxed in by kept plans had to slack: let every player move instead,
                    # when the budget can pay for it, unless freeing them did not help this set a step
                    # ago and its squeeze is no tighter now (the kept plans are that freeing's plans).
                    result = self._free_boxed(result, warm, (frozenset(members), context), decide)
        except Exception as exc:  # noqa: BLE001 - a solve that raises must not end the episode
            status = f"exception: {type(exc).__name__}: {exc}"
            for a, spec in zip(members, specs, strict=True):
                self.plans.store(a, planner.fallback(spec.x0, spec.goal, leaders, status), self._step)
            return
        if result.capped and budget.exhausted and not cache.settled(frozenset(s.id for s in specs), context):
            self._deferred.update(members)  # the search goes on next step, from the best order found
        self._deferred.update(members[i] for i in result.deferred)  # re-decided next step
        # A standing plan kept in its place is not stored again: it keeps the step it started at.
        new = {i: q for i, q in result.plans.items() if q is not warm.get(i)}
        self._count_messages(members, goal, leaders, new)
        for i, plan in new.items():
            self.plans.store(members[i], plan, self._step)

    def _free_boxed(self, boxed: OrderResult, warm: dict, key: tuple, decide: Callable[[], OrderResult]) -> OrderResult:
        """The decision re-solved with every player free, or ``boxed`` while freeing is futile for ``key``."""
        slack = _max_new_slack(boxed.plans, warm)
        self._futile = {k: v for k, v in self._futile.items() if v[0] >= self._step - 1}  # older: never asked again
        futile = self._futile.get(key)
        if futile is not None and futile[0] == self._step - 1 and slack <= futile[1] + 1e-3:
            self._futile[key] = (self._step, futile[1])
            return boxed
        freed = decide()
        if _max_new_slack(freed.plans, warm) >= slack - 1e-3:
            self._futile[key] = (self._step, slack)
        return freed

    def _count_messages(self, members: list[str], goal: Poses, leaders: list[Trajectory], new: dict) -> None:
        """Every member receives each new plan (with its sender's goal); the leaders' predictions go from
        the member that made them to the others, or, in a repair, to the members that re-solved."""
        sent = sum(goal[members[i]].nbytes + plan.positions().nbytes for i, plan in new.items())
        self.accounting.message_bytes += sent * (len(members) - 1)
        receivers = len(members) - 1 if len(new) == len(members) else len(new)
        self.accounting.message_bytes += sum(lead.nbytes for lead in leaders) * receivers

    # --- 7. the radius ---------------------------------------------------------------
    def _update_radii(self, agents: list[str], pose: Poses, seen: Seen) -> None:
        if not self.radius.adapts:
            return
        for a in agents:
            sigmas = [s for s in (self.tracks.sigma(a, n.id) for n in seen[a] if n.noncoop) if s is not None]
            self.accounting.planner_bytes += self.radius.update(
                a, pose[a], seen[a], sigmas, a in self.interaction.interacting
            )

    # --- acting and the safety check ---------------------------------------------------
    def _controls(self, agents: list[str], states: np.ndarray, goals: np.ndarray) -> dict[str, np.ndarray]:
        """This step's planned control of each agent, goal seeking (gamma_opt) for those without a plan, in
        one vectorised call for the team (one call per agent was a tenth of DARRMS's act() under cProfile, paper scenario)."""
        planned = {a: self.plans.control(a, self._step) for a in agents}
        free = [i for i, a in enumerate(agents) if planned[a] is None]
        if free:
            u = goal_seeking_controls(states[free], goals[free], self._require_reset().v_max, self._bounds)
            planned.update((agents[i], row) for i, row in zip(free, u, strict=True))
        return planned

    def _checked_control(self, agent: str, pose: np.ndarray, u: np.ndarray, seen: list[Neighbour]) -> np.ndarray:
        """``agent``'s control ``u`` (:meth:`_controls`), unless the safety check overrides it."""
        if not seen or not self._safety.enabled:
            return u
        others = self._others(agent, seen)
        evasive = self._safety.override(pose, u, self.plans.positions(agent, self._step, self._safety.t), others)
        if evasive is None:
            return u
        self.accounting.safety_overrides += 1
        self.interaction.replan_next.add(agent)
        self.interaction.overridden.add(agent)
        # Teammates checked after this one avoid the evasive path, not the plan it leaves: two
        # neighbours overriding at once, each against the other's abandoned plan, turned into each
        # other in dense crowds. The path reaches them as a message.
        self._evading[agent] = self._safety.paths(pose, evasive[None])[0]
        return evasive

    def _re_evade(self, pose: Poses, seen: Seen) -> dict[str, np.ndarray]:
        """One more round for the agents that overrode: each answers the evasive paths of those after it too.

        In the first round an agent only knew the evasions decided before its
        own (by agent id); a neighbour evading after it could turn into it.
        Two evading teammates whose evasions still meet choose their controls
        together (:meth:`SafetyCheck.joint`): answering each other in turn, a
        pair in a 32-agent crossing mirrored each other's swerves into contact.
        """
        out: dict[str, np.ndarray] = {}
        for a in list(self._evading):
            if a in out:
                continue
            b = self._partner(a, seen[a], out)
            if b is None:
                del self._evading[a]  # not its own obstacle
                out[a] = self._safety.evasive(pose[a], self._others(a, seen[a]))
            else:
                del self._evading[a], self._evading[b]
                ids = {self._roster.ids[a], self._roster.ids[b]}
                others = [self._others(x, [n for n in seen[x] if n.id not in ids]) for x in (a, b)]
                out[a], out[b] = self._safety.joint(pose[a], others[0], pose[b], others[1])
                self.accounting.message_bytes += 2 * self._safety.candidate_paths_nbytes  # the pair's candidate paths
                self._evading[b] = self._safety.paths(pose[b], out[b][None])[0]
            self._evading[a] = self._safety.paths(pose[a], out[a][None])[0]
        return out

    def _partner(self, agent: str, seen: list[Neighbour], answered: dict) -> str | None:
        """The evading teammate ``agent`` perceives whose evasive path comes nearest its own, if within the limit."""
        mine, best, best_gap = self._evading[agent], None, self._safety.limit_m
        for n in seen:
            mate = self._roster.names.get(n.id)
            if n.noncoop or mate is None or mate == agent or mate in answered or mate not in self._evading:
                continue
            gap = float(np.min(np.linalg.norm(self._evading[mate] - mine, axis=-1)))
            if gap < best_gap:
                best, best_gap = mate, gap
        return best

    def _others(self, agent: str, seen: list[Neighbour]) -> np.ndarray:
        """Everyone ``agent`` perceives, as the safety check's paths: teammates' intended paths, tracks filtered."""
        return self._safety.others(
            seen,
            lambda n: self._intended(self._roster.names.get(n.id), self._safety.t),
            lambda n: self.tracks.motion(agent, n.id) if n.noncoop else None,
        )

    def _intended(self, mate: str | None, t: np.ndarray) -> np.ndarray | None:
        """A teammate's path for the safety check: its evasive path if it overrode this step, else its plan."""
        path = self._evading.get(mate) if mate is not None else None
        if path is not None:
            self.accounting.message_bytes += path.nbytes
            return path
        return self.plans.positions(mate, self._step, t)

    def _require_reset(self) -> DarrmsConfig:
        if self._cfg is None:
            raise RuntimeError(f"{type(self).__name__}.act() called before reset(env_config)")
        return self._cfg

    def _require_planner(self) -> FollowerPlanner:
        if self._planner is None:
            raise RuntimeError(f"{type(self).__name__}.act() called before reset(env_config)")
        return self._planner


def _checked(params: DarrmsParams | None) -> DarrmsParams:
    """The params, or the defaults for ``None``: a dict failed at reset with an AttributeError, and a 0 read as None."""
    if params is not None and not isinstance(params, DarrmsParams):
        fail_type("params", params, "a DarrmsParams (DarrmsParams(replan_period=5, ...)) or None")
    return params or DarrmsParams()


def _check_world(cfg: DarrmsConfig, params: DarrmsParams) -> None:
    """Refuse a world this team cannot be safe in, whatever it does.

    - No neighbour slot: the team perceives through them (teammates beyond the
      slots are told, but a non-cooperative agent only through some teammate's
      slot), so with ``k_neighbors = 0`` every episode played blind, into collisions.
    - A planner safety distance within the world's collision distance: the plans
      themselves touch. At ``body_radius = 5`` (contact at 10 m) against the default
      6 m, DARRMS collided in 1 of 3 scenarios, saved only by overrides elsewhere.
    """
    d_safe = params.planner.d_safe_m
    if d_safe <= cfg.collision_distance:
        fail(
            "planner.d_safe_m",
            d_safe,
            f"more than the world's collision distance, 2 * body_radius = {cfg.collision_distance:g} m "
            "(--set planner.d_safe_m=...)",
        )
    if cfg.k_slots == 0 and cfg.n_agents > 1:
        fail(
            "k_neighbors",
            cfg.k_neighbors,
            "at least 1 (or None) for this team policy, which perceives through the slots",
        )


def _max_new_slack(plans: dict, warm: dict) -> float:
    """The largest safety slack among the plans a decision solved (not those it kept)."""
    return max((q.max_slack for i, q in plans.items() if q is not warm.get(i)), default=0.0)


def _slacked_around_kept(plans: dict, warm: dict) -> bool:
    """Whether a decision kept some standing plans and a plan it solved needed safety slack."""
    return any(q is warm.get(i) for i, q in plans.items()) and _max_new_slack(plans, warm) > 1e-6


class FixedRadiusPolicy(DarrmsPolicy):
    """The paper's baseline: the same planner at a fixed 100 m radius (the config's ``baseline_radius``)."""

    name = "fixed"

    def __init__(self, params: DarrmsParams | None = None) -> None:
        super().__init__(_checked(params).replace(radius_mode="fixed"))


class FullAttentionPolicy(DarrmsPolicy):
    """The same planner attending everything the sensor sees (r = r_obs)."""

    name = "full_attention"

    def __init__(self, params: DarrmsParams | None = None) -> None:
        super().__init__(_checked(params).replace(radius_mode="sensor"))
