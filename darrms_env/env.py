"""The DARRMS world as a native PettingZoo ``ParallelEnv``: orchestration only.

Each step validates the actions, actuates (acting agents from their actions,
scripted ones from their :mod:`~darrms_env.noncoop` behaviour), integrates
(:mod:`~darrms_env.dynamics`), checks collisions (:mod:`~darrms_env.proximity`),
rewards (:mod:`~darrms_env.rewards`) and observes
(:mod:`~darrms_env.observation`); the layout comes from a
:mod:`~darrms_env.scenarios` scenario. The scenario and the behaviour are looked
up once, when the env is built.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import logger, spaces
from pettingzoo import ParallelEnv

from darrms_env import actions as act
from darrms_env import observation as ob
from darrms_env import proximity
from darrms_env.checks import fail, finite_array, integer
from darrms_env.config import DarrmsConfig, make_config
from darrms_env.dynamics import CONTROL_DIM, THETA, XY, ControlBounds, V, X, Y
from darrms_env.dynamics import step as dynamics_step
from darrms_env.noncoop import get_noncoop_behavior, noncoop_behavior_names
from darrms_env.proximity import Proximity
from darrms_env.rendering import RENDER_MODES, Renderer, RenderFrame
from darrms_env.rewards import rewards as step_rewards
from darrms_env.scenarios import get_scenario, reset_layout

STATE_FIELDS = ("x", "y", "v", "cos_heading", "sin_heading", "goal_x", "goal_y", "attention_radius", "alive", "noncoop")
"""Per-agent columns of :meth:`DarrmsParallelEnv.state`, every world agent in turn."""
INFO_KEYS = (
    "agent_id",
    "is_noncoop",
    "step",
    "x",
    "y",
    "v",
    "theta",
    "goal_x",
    "goal_y",
    "attention_radius",
    "num_attended",
    "perception_bytes",
    "min_separation",
    "collided",
    "reached_goal",
    "action_clipped",
    "neighbor_ids",
    "neighbor_pos",
    "neighbor_vel",
)


class DarrmsParallelEnv(ParallelEnv):
    """2-D unicycle agents that choose their own attention radius.

    ## Description
    Cooperative agents ``coop_i`` drive to their goals past one or more
    non-cooperative agents ``noncoop_i``. Each agent picks, with its action,
    how far it attends: it perceives only agents within ``min(r_att, r_obs)``,
    and pays an attention cost that grows with the radius. This is the world of
    DARRMS (Alcorn and Hammad); see ``policies`` for the planners.

    ## Action Space
    ``Box(-1, 1, (3,), float32)`` rescaled to ``(a, omega, r_att)``; see
    :mod:`darrms_env.actions`. Values outside the box are clipped and the info
    key ``action_clipped`` says so; NaN, inf, wrong shapes and unknown agents
    raise ``ValueError``.

    ## Observation Space
    A flat float32 ``Box``: an ego block and ``K`` neighbour slots, nearest
    first; :func:`darrms_env.observation.observation_table` prints the layout
    and :func:`darrms_env.decode` gives a named view.

    ## Rewards
    Per agent and step (:mod:`darrms_env.rewards`): ``w_progress`` per metre
    of progress to the goal, ``goal_bonus`` on arrival, ``-collision_penalty``
    on a collision, ``-time_penalty``, and ``-attention_cost * (r_att / R_max)^2``.

    ## Starting State
    From the registered scenario named by ``scenario`` (built in:
    ``circle_crossing``, ``random``, ``symmetric``; add one with
    :func:`darrms_env.register_scenario`) or from
    ``reset(options={"starts": ..., "goals": ...})``. Non-cooperative agents
    follow the registered ``noncoop_behavior`` (``straight``, ``erratic``, or
    ``external``, whose agents take actions; add one with
    :func:`darrms_env.register_noncoop_behavior`).

    ## Episode End
    An agent terminates on reaching its goal or, with
    ``collision_mode="terminate"``, on a collision (both agents), and then
    leaves the world. All remaining agents are truncated at ``max_steps``.

    ## Arguments
    ``config`` (a :class:`DarrmsConfig`) and/or any of its fields as keyword
    arguments; ``max_cycles`` is accepted as PettingZoo's name for
    ``max_steps``; ``render_mode`` is ``None``, ``"human"`` or ``"rgb_array"``.

    ## Version History
    * v0: initial release.
    """

    metadata = {"render_modes": list(RENDER_MODES), "name": "darrms_v0", "is_parallelizable": True, "render_fps": 30}

    def __init__(self, config: DarrmsConfig | None = None, render_mode: str | None = None, **overrides: Any) -> None:
        if "max_cycles" in overrides:
            overrides["max_steps"] = overrides.pop("max_cycles")
        self.config = cfg = make_config(config, **overrides)
        if render_mode is not None and render_mode not in RENDER_MODES:
            fail("render_mode", render_mode, f"None or one of {list(RENDER_MODES)}")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": cfg.render_fps}
        self._scenario = get_scenario(cfg.scenario)
        self._behavior = get_noncoop_behavior(cfg.noncoop_behavior)
        self.coop_agents = [f"coop_{i}" for i in range(cfg.n_coop)]
        self.noncoop_agents = [f"noncoop_{i}" for i in range(cfg.n_noncoop)]
        self.world_agents = self.coop_agents + self.noncoop_agents
        scripted = self._behavior.scripted
        self.possible_agents = self.coop_agents + ([] if scripted else self.noncoop_agents)
        if not self.possible_agents:
            fail(
                "n_coop",
                cfg.n_coop,
                f">= 1, since noncoop_behavior = {cfg.noncoop_behavior!r} is scripted and no agent would take "
                f"actions; or a behaviour whose agents act, one of {_acting_behaviors()}",
            )
        self._world_index = {name: i for i, name in enumerate(self.world_agents)}
        self._n_agents = cfg.n_agents  # read every step: a plain int, not the config's property
        self._noncoop_mask = np.arange(cfg.n_agents) >= cfg.n_coop
        self._scripted = np.flatnonzero(self._noncoop_mask) if scripted else np.empty(0, dtype=np.int64)
        self._acting = np.ones(cfg.n_agents, dtype=bool)
        self._acting[self._scripted] = False
        self._bounds = ControlBounds.from_config(cfg)
        self.observation_spaces = {a: ob.observation_space(cfg) for a in self.possible_agents}
        self.action_spaces = {a: act.action_space() for a in self.possible_agents}
        self.state_space = _state_space(cfg)
        self.agents: list[str] = []
        self._agent_set: set[str] = set()
        self._rngs: list[np.random.Generator] | None = None
        self._renderer: Any = None
        self._perception: ob.Perception | None = None
        self._perceived_ids = np.empty(0, dtype=np.int64)
        self._trails: np.ndarray | None = None

    # --- spaces ---------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._check_agent(agent, "observation_space")]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[self._check_agent(agent, "action_space")]

    def _check_agent(self, agent: str, where: str) -> str:
        if agent not in self.action_spaces:
            fail(f"{where}(agent)", agent, f"one of {self.possible_agents}")
        return agent

    # --- episode ----------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        cfg = self.config
        if seed is not None or self._rngs is None:
            seed = None if seed is None else integer("seed", seed, 0)
            # Independent streams, so that e.g. sensor noise never shifts the scenario.
            self._rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]
        scenario_rng, self._noise_rng, noncoop_rng = self._rngs
        starts, goals = reset_layout(self._scenario, cfg, scenario_rng, options)
        self._states = starts.astype(np.float64).copy()
        self._goals = goals.astype(np.float64).copy()
        self._alive = np.ones(cfg.n_agents, dtype=bool)
        self._radii = np.full(cfg.n_agents, cfg.r_max)
        self._radii[self._scripted] = cfg.r_min  # scripted agents ignore everyone
        self._goal_dist = np.linalg.norm(self._goals - self._states[:, XY], axis=1)
        self._driver = self._behavior(cfg, noncoop_rng) if self._behavior.scripted else None
        self._step_count = 0
        self.collisions = 0  # contacts of pairs with at least one cooperative agent
        self.noncoop_collisions = 0  # contacts between two non-cooperative agents, reported apart
        self._contacts: set[tuple[int, int]] = set()
        # Ring buffer of positions for rendering trails; not kept when nothing renders.
        self._trails = None
        if self.render_mode is not None:
            self._trails = np.repeat(self._states[None, :, XY], max(cfg.trail_length, 1), axis=0)
        self._update_alive()
        self._set_agents(list(self.possible_agents))
        xy = self._states[:, XY]
        sep = proximity.check(xy, xy, cfg.collision_distance, 0.0).min_separation
        zeros = np.zeros(cfg.n_agents, dtype=bool)
        obs, infos = self._observe(
            self.agents, self._row[self._agent_idx], sep, zeros, zeros, zeros[: len(self.agents)]
        )
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        cfg = self.config
        if self._rngs is None:
            raise RuntimeError("step() called before reset(); call env.reset(seed=...) first")
        if not self.agents:
            if actions:
                self._raise_for_agents(actions)
            # SuperSuit's black_death steps a finished env once more with no actions.
            return {}, {}, {}, {}, {}
        u, clipped = self._validate(actions)
        phys = act.to_physical(u, cfg)
        before, after = self._integrate(self._actuate(phys))
        prox = self._collide(before, after)
        reached, progress_m = self._arrive(after)
        rows = self._row[self._agent_idx]
        reward = step_rewards(cfg, progress_m, reached, prox.collided, rows, phys[:, act.RADIUS])
        stepping = self.agents
        obs, infos = self._observe(stepping, rows, prox.min_separation, prox.collided, reached, clipped)
        done = reached | prox.collided if cfg.collision_mode == "terminate" else reached
        terms, truncs = self._end(stepping, rows, done)
        if self.render_mode == "human":
            self.render()
        return obs, dict(zip(stepping, reward.tolist(), strict=True)), terms, truncs, infos

    # --- the phases of a step ---------------------------------------------------------
    def _validate(self, actions: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Stack the living agents' actions, raising on anything malformed, clipping the rest."""
        if not isinstance(actions, dict):
            fail("actions", actions, "a dict of agent name -> action")
        if actions.keys() != self._agent_set:
            self._raise_for_agents(actions)
        try:
            raw = np.array([actions[a] for a in self.agents])
            u = raw.astype(np.float64) if raw.dtype.kind in "biuf" else None
        except (TypeError, ValueError):
            u = None
        if u is None or u.shape != (len(self.agents), act.ACTION_DIM) or not np.isfinite(u).all():
            # The slow path, only to say which agent's action is wrong and how.
            for a in self.agents:
                finite_array(f"actions[{a!r}]", actions[a], (act.ACTION_DIM,))
            raise AssertionError("unreachable: some action was malformed")
        clipped = (np.abs(u) > 1.0).any(axis=1)
        return np.minimum(np.maximum(u, -1.0, out=u), 1.0, out=u), clipped

    def _raise_for_agents(self, actions: dict[str, Any]) -> None:
        for a in actions:
            if a not in self._agent_set:
                why = "is done and has left the world" if a in self.possible_agents else "is unknown"
                fail("actions agent", a, f"one of the living agents {self.agents} ({a!r} {why})")
        missing = [a for a in self.agents if a not in actions]
        fail("actions agents", list(actions), f"an action for every agent in env.agents; missing {missing}")

    def _actuate(self, phys: np.ndarray) -> np.ndarray:
        """Every world agent's control: the acting agents' from ``phys``, the scripted ones' from their behaviour."""
        cfg = self.config
        idx = self._agent_idx
        self._radii[idx] = phys[:, act.RADIUS]
        controls = np.zeros((self._n_agents, CONTROL_DIM))
        controls[idx] = phys[:, :CONTROL_DIM]
        scripted = self._scripted[self._alive[self._scripted]]
        if len(scripted):
            coop = self._alive_idx[self._alive_idx < cfg.n_coop]
            controls[scripted] = self._driver.controls(
                scripted - cfg.n_coop,
                self._states[scripted],
                self._goals[scripted],
                self._step_count,
                self._states[coop],
            )
        return controls

    def _integrate(self, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the living agents one step; their states before and after."""
        cfg = self.config
        alive = self._alive_idx
        everyone = len(alive) == self._n_agents  # the common case: skip gathers and scatters
        before = self._states if everyone else self._states[alive]
        after = dynamics_step(before, controls if everyone else controls[alive], self._bounds, cfg.dt)
        if everyone:
            self._states = after
        else:
            self._states[alive] = after
        self._step_count += 1
        if self._trails is not None:
            self._trails[self._step_count % len(self._trails)] = self._states[:, XY]
        return before, after

    def _collide(self, before: np.ndarray, after: np.ndarray) -> Proximity:
        """Swept separations and collisions of the living agents over the step."""
        cfg = self.config
        prox = proximity.check(before[:, XY], after[:, XY], cfg.collision_distance, cfg.v_max * cfg.dt)
        # Count each contact once, when it starts (in 'count' mode a contact can last steps).
        alive = self._alive_idx
        contacts = {(int(alive[i]), int(alive[j])) for i, j in prox.pairs}
        for i, j in contacts - self._contacts:
            # Attributed (DESIGN §6): a pair with a cooperative agent counts against the team.
            if self._noncoop_mask[i] and self._noncoop_mask[j]:
                self.noncoop_collisions += 1
            else:
                self.collisions += 1
        self._contacts = contacts
        return prox

    def _arrive(self, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which living agents reached their goal, and each one's progress toward it (m)."""
        alive = self._alive_idx
        goals = self._goals if len(alive) == self._n_agents else self._goals[alive]
        goal_dist = np.hypot(goals[:, X] - after[:, X], goals[:, Y] - after[:, Y])
        reached = goal_dist <= self.config.goal_tolerance
        progress_m = self._goal_dist[alive] - goal_dist
        self._goal_dist[alive] = goal_dist
        return reached, progress_m

    def _end(self, stepping: list[str], rows: np.ndarray, done: np.ndarray) -> tuple[dict[str, bool], dict[str, bool]]:
        """Terminations and truncations; agents that ended leave the world."""
        truncate = self._step_count >= self.config.max_steps
        terms = dict(zip(stepping, done[rows].tolist(), strict=True))
        truncs = dict.fromkeys(stepping, truncate)
        ended = done.any()
        if truncate:
            self._alive[:] = False
        elif ended:
            self._alive[self._alive_idx[done]] = False
        if truncate or ended:
            self._update_alive()
            self._set_agents([a for a in stepping if self._alive[self._world_index[a]]])
        return terms, truncs

    def _update_alive(self) -> None:
        self._alive_idx = np.flatnonzero(self._alive)
        self._row = np.full(self._n_agents, -1, dtype=np.int64)
        self._row[self._alive_idx] = np.arange(len(self._alive_idx))

    def _set_agents(self, agents: list[str]) -> None:
        self.agents = agents
        self._agent_set = set(agents)
        self._agent_idx = np.array([self._world_index[a] for a in agents], dtype=np.int64)

    def _observe(
        self,
        agents: list[str],
        rows: np.ndarray,
        min_sep: np.ndarray,
        collided: np.ndarray,
        reached: np.ndarray,
        clipped: np.ndarray,
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Observations and infos for ``agents``, perceived among all agents alive this step.

        ``rows`` are the agents' rows among the living; ``min_sep``, ``collided``
        and ``reached`` are indexed by those rows, ``clipped`` by agent.
        """
        alive = self._alive_idx
        p = ob.perceive(
            self.config,
            self._states[alive],
            self._goals[alive],
            self._radii[alive],
            self._noncoop_mask[alive],
            alive,
            self._noise_rng,
        )
        self._perception, self._perceived_ids = p, alive
        return self._package(agents, rows, p, min_sep, collided, reached, clipped)

    def _package(
        self,
        agents: list[str],
        rows: np.ndarray,
        p: ob.Perception,
        min_sep: np.ndarray,
        collided: np.ndarray,
        reached: np.ndarray,
        clipped: np.ndarray,
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Each agent's observation row and its info (:data:`INFO_KEYS`, plain Python numbers where scalar)."""
        world = self._alive_idx[rows]
        # One bulk conversion to Python scalars: per-element float() dominates at small N.
        pose = self._states[world].tolist()
        goal = self._goals[world].tolist()
        radius = self._radii[world].tolist()
        attended = p.num_attended[rows]
        nbytes = ob.perception_bytes(attended).tolist()
        attended = attended.tolist()
        sep = min_sep[rows].tolist()
        flags = np.empty((len(agents), 4), dtype=np.int64)
        flags[:, 0] = self._noncoop_mask[world]
        flags[:, 1] = collided[rows]
        flags[:, 2] = reached[rows]
        flags[:, 3] = clipped
        flags = flags.tolist()
        ids = p.neighbor_ids[rows]
        kin = p.neighbor_kin[rows]
        world = world.tolist()
        obs, infos = {}, {}
        for n, a in enumerate(agents):
            (x, y, v, th), (gx, gy), f = pose[n], goal[n], flags[n]
            obs[a] = p.obs[rows[n]]
            infos[a] = {
                "agent_id": world[n],
                "is_noncoop": f[0],
                "step": self._step_count,
                "x": x,
                "y": y,
                "v": v,
                "theta": th,
                "goal_x": gx,
                "goal_y": gy,
                "attention_radius": radius[n],
                "num_attended": attended[n],
                "perception_bytes": nbytes[n],
                "min_separation": sep[n],
                "collided": f[1],
                "reached_goal": f[2],
                "action_clipped": f[3],
                "neighbor_ids": ids[n],
                "neighbor_pos": kin[n, :, :2],
                "neighbor_vel": kin[n, :, 2:],
            }
        return obs, infos

    # --- global views -----------------------------------------------------------
    def state(self) -> np.ndarray:
        """Every world agent's pose, goal, radius and flags, for centralised critics."""
        s = self._states
        cols = [
            s[:, X],
            s[:, Y],
            s[:, V],
            np.cos(s[:, THETA]),
            np.sin(s[:, THETA]),
            self._goals[:, X],
            self._goals[:, Y],
            self._radii,
            self._alive,
            self._noncoop_mask,
        ]
        flat = np.column_stack(cols).astype(np.float32).ravel()
        return np.clip(flat, self.state_space.low, self.state_space.high)

    @property
    def world_state(self) -> dict[str, np.ndarray]:
        """Copies of the raw world arrays, for benchmarks and rendering (never for policies)."""
        return {
            "states": self._states.copy(),
            "goals": self._goals.copy(),
            "alive": self._alive.copy(),
            "radii": self._radii.copy(),
            "noncoop": self._noncoop_mask.copy(),
        }

    @property
    def step_count(self) -> int:
        return self._step_count

    # --- rendering --------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            logger.warn("render() called without render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:  # pygame itself is imported lazily by the Renderer
            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.render(self.render_frame())

    def render_frame(self) -> RenderFrame:
        """What :meth:`render` draws, as plain numpy (no pygame): for custom renderers and videos."""
        edges = []
        if self._perception is not None:
            for r, i in enumerate(self._perceived_ids):
                if self._acting[i]:  # scripted agents perceive too, but attend to no one
                    edges.extend((int(i), int(j)) for j in self._perception.neighbor_ids[r] if j >= 0)
        return RenderFrame(
            positions=self._states[:, XY].copy(),
            headings=self._states[:, THETA].copy(),
            speeds=self._states[:, V].copy(),
            goals=self._goals.copy(),
            radii=self._radii.copy(),
            alive=self._alive.copy(),
            noncoop=self._noncoop_mask.copy(),
            edges=edges,
            trails=self._trail_list(),
            step=self._step_count,
            time_s=self._step_count * self.config.dt,
            collisions=self.collisions,
            names=list(self.world_agents),
        )

    def _trail_list(self) -> list[np.ndarray]:
        if self._trails is None:
            return [np.empty((0, 2)) for _ in self.world_agents]
        n = len(self._trails)
        kept = min(self._step_count + 1, n)
        order = (self._step_count - kept + 1 + np.arange(kept)) % n
        return list(self._trails[order].transpose(1, 0, 2))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle; they are rebuilt lazily
        return state


def _state_space(cfg: DarrmsConfig) -> spaces.Box:
    """The bounds of :meth:`DarrmsParallelEnv.state`, column by column of :data:`STATE_FIELDS`."""
    bound = ob.GOAL_BOUND_M
    limits = {
        "x": (-bound, bound),
        "y": (-bound, bound),
        "v": (0.0, cfg.v_max),
        "cos_heading": (-1.0, 1.0),
        "sin_heading": (-1.0, 1.0),
        "goal_x": (-bound, bound),
        "goal_y": (-bound, bound),
        "attention_radius": (0.0, cfg.r_max),
        "alive": (0.0, 1.0),
        "noncoop": (0.0, 1.0),
    }
    low, high = np.array([limits[f] for f in STATE_FIELDS], dtype=np.float32).T
    return spaces.Box(np.tile(low, cfg.n_agents), np.tile(high, cfg.n_agents))


def _acting_behaviors() -> list[str]:
    scripted = set(noncoop_behavior_names(scripted_only=True))
    return [b for b in noncoop_behavior_names() if b not in scripted]
