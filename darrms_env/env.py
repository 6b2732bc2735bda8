"""The DARRMS world as a native PettingZoo ``ParallelEnv``."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import logger, spaces
from pettingzoo import ParallelEnv

from darrms_env import actions as act
from darrms_env import observation as ob
from darrms_env import proximity, scenarios
from darrms_env.config import DarrmsConfig, make_config
from darrms_env.dynamics import THETA, ControlBounds, V, X, Y
from darrms_env.dynamics import step as dynamics_step
from darrms_env.noncoop import NoncoopDriver
from darrms_env.rendering import RENDER_MODES, Renderer, RenderFrame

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
    Per agent and step: ``w_progress`` per metre of progress to the goal,
    ``goal_bonus`` on arrival, ``-collision_penalty`` on a collision,
    ``-time_penalty``, and ``-attention_cost * (r_att / R_max)^2``.

    ## Starting State
    From the ``scenario`` generator (``circle_crossing``, ``random``,
    ``symmetric``) or ``reset(options={"starts": ..., "goals": ...})``.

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
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed: None, {list(RENDER_MODES)}")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": cfg.render_fps}
        self.coop_agents = [f"coop_{i}" for i in range(cfg.n_coop)]
        self.noncoop_agents = [f"noncoop_{i}" for i in range(cfg.n_noncoop)]
        self.world_agents = self.coop_agents + self.noncoop_agents
        external = cfg.noncoop_behavior == "external"
        self.possible_agents = self.coop_agents + (self.noncoop_agents if external else [])
        if not self.possible_agents:
            raise ValueError(
                f"no agent takes actions: n_coop={cfg.n_coop} and noncoop_behavior={cfg.noncoop_behavior!r}; "
                "allowed: n_coop >= 1, or noncoop_behavior='external'"
            )
        self._world_index = {name: i for i, name in enumerate(self.world_agents)}
        self._noncoop_mask = np.arange(cfg.n_agents) >= cfg.n_coop
        self._scripted = np.flatnonzero(self._noncoop_mask) if not external else np.empty(0, dtype=np.int64)
        self._bounds = ControlBounds.from_config(cfg)
        self.observation_spaces = {a: ob.observation_space(cfg) for a in self.possible_agents}
        self.action_spaces = {a: act.action_space() for a in self.possible_agents}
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
        self.state_space = spaces.Box(np.tile(low, cfg.n_agents), np.tile(high, cfg.n_agents))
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
            raise ValueError(f"{where}: unknown agent {agent!r}; allowed: {self.possible_agents}")
        return agent

    # --- episode ----------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        cfg = self.config
        if seed is not None or self._rngs is None:
            # Independent streams, so that e.g. sensor noise never shifts the scenario.
            self._rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]
        scenario_rng, self._noise_rng, noncoop_rng = self._rngs
        starts, goals = scenarios.generate(cfg, scenario_rng, options)
        self._states = starts.astype(np.float64).copy()
        self._goals = goals.astype(np.float64).copy()
        self._alive = np.ones(cfg.n_agents, dtype=bool)
        self._radii = np.full(cfg.n_agents, cfg.r_max)
        self._radii[self._scripted] = cfg.r_min  # scripted agents ignore everyone
        self._goal_dist = np.linalg.norm(self._goals - self._states[:, :2], axis=1)
        self._driver = NoncoopDriver(cfg, noncoop_rng)
        self._step_count = 0
        self.collisions = 0
        self._contacts: set[tuple[int, int]] = set()
        # Ring buffer of positions for rendering trails; not kept when nothing renders.
        self._trails = None
        if self.render_mode is not None:
            self._trails = np.repeat(self._states[None, :, :2], max(cfg.trail_length, 1), axis=0)
        self._update_alive()
        self._set_agents(list(self.possible_agents))
        sep = proximity.check(self._states[:, :2], self._states[:, :2], cfg.collision_distance, 0.0).min_separation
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
        idx, alive = self._agent_idx, self._alive_idx
        self._radii[idx] = phys[:, 2]
        controls = np.zeros((cfg.n_agents, 2))
        controls[idx] = phys[:, :2]
        scripted = self._scripted[self._alive[self._scripted]]
        if len(scripted):
            controls[scripted] = self._driver.controls(
                scripted - cfg.n_coop, self._states[scripted], self._goals[scripted], self._step_count
            )
        everyone = len(alive) == cfg.n_agents  # the common case: skip gathers and scatters
        before = self._states if everyone else self._states[alive]
        after = dynamics_step(before, controls if everyone else controls[alive], self._bounds, cfg.dt)
        if everyone:
            self._states = after
        else:
            self._states[alive] = after
        self._step_count += 1
        if self._trails is not None:
            self._trails[self._step_count % len(self._trails)] = self._states[:, :2]

        prox = proximity.check(before[:, :2], after[:, :2], cfg.collision_distance, cfg.v_max * cfg.dt)
        # Count each contact once, when it starts (in 'count' mode a contact can last steps).
        contacts = {(int(alive[i]), int(alive[j])) for i, j in prox.pairs}
        self.collisions += len(contacts - self._contacts)
        self._contacts = contacts
        goals = self._goals if everyone else self._goals[alive]
        goal_dist = np.hypot(goals[:, 0] - after[:, X], goals[:, 1] - after[:, Y])
        reached = goal_dist <= cfg.goal_tolerance
        progress = self._goal_dist[alive] - goal_dist
        self._goal_dist[alive] = goal_dist
        done = reached | prox.collided if cfg.collision_mode == "terminate" else reached
        # Rewards in the living agents' rows, then the attention cost of each acting agent.
        shared = (
            cfg.w_progress * progress
            + cfg.goal_bonus * reached
            - cfg.collision_penalty * prox.collided
            - cfg.time_penalty
        )
        rows = self._row[idx]
        reward = shared[rows] - cfg.attention_cost * (phys[:, 2] / cfg.r_max) ** 2

        stepping = self.agents
        obs, infos = self._observe(stepping, rows, prox.min_separation, prox.collided, reached, clipped)
        truncate = self._step_count >= cfg.max_steps
        rewards = dict(zip(stepping, reward.tolist(), strict=True))
        terms = dict(zip(stepping, done[rows].tolist(), strict=True))
        truncs = dict.fromkeys(stepping, truncate)
        if truncate:
            self._alive[:] = False
        elif done.any():
            self._alive[alive[done]] = False
        if truncate or done.any():
            self._update_alive()
            self._set_agents([a for a in stepping if self._alive[self._world_index[a]]])
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def _update_alive(self) -> None:
        self._alive_idx = np.flatnonzero(self._alive)
        self._row = np.full(self.config.n_agents, -1, dtype=np.int64)
        self._row[self._alive_idx] = np.arange(len(self._alive_idx))

    def _set_agents(self, agents: list[str]) -> None:
        self.agents = agents
        self._agent_set = set(agents)
        self._agent_idx = np.array([self._world_index[a] for a in agents], dtype=np.int64)

    def _validate(self, actions: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Stack the living agents' actions, raising on anything malformed, clipping the rest."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict of agent name -> action, got {type(actions).__name__}")
        if actions.keys() != self._agent_set:
            self._raise_for_agents(actions)
        try:
            raw = np.array([actions[a] for a in self.agents])
            u = raw.astype(np.float64) if raw.dtype.kind in "biuf" else None
        except (TypeError, ValueError):
            u = None
        if u is None or u.shape != (len(self.agents), act.ACTION_DIM) or not np.isfinite(u).all():
            self._raise_for_values(actions)
        clipped = (np.abs(u) > 1.0).any(axis=1)
        return np.minimum(np.maximum(u, -1.0, out=u), 1.0, out=u), clipped

    def _raise_for_agents(self, actions: dict[str, Any]) -> None:
        for a in actions:
            if a not in self._agent_set:
                why = "is done and has left the world" if a in self.possible_agents else "is unknown"
                raise ValueError(f"actions: agent {a!r} {why}; allowed agents now: {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        raise ValueError(f"actions: no action for living agent(s) {missing}; every agent in env.agents must act")

    def _raise_for_values(self, actions: dict[str, Any]) -> None:
        for a in self.agents:
            x = np.asarray(actions[a])
            if x.dtype.kind not in "biuf":
                raise ValueError(f"actions[{a!r}] = {actions[a]!r} is not real-valued (dtype {x.dtype})")
            x = x.astype(np.float64)
            if x.shape != (act.ACTION_DIM,):
                raise ValueError(f"actions[{a!r}] has shape {x.shape}; allowed: ({act.ACTION_DIM},)")
            if not np.isfinite(x).all():
                raise ValueError(
                    f"actions[{a!r}] = {x.tolist()} contains NaN or inf; allowed: finite values in [-1, 1]"
                )
        raise AssertionError("unreachable: some action was malformed")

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
        world = alive[rows]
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
            self._goals[:, 0],
            self._goals[:, 1],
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
        return self._renderer.render(self._frame())

    def _frame(self) -> RenderFrame:
        edges = []
        if self._perception is not None:
            for r, i in enumerate(self._perceived_ids):
                edges.extend((int(i), int(j)) for j in self._perception.neighbor_ids[r] if j >= 0)
        return RenderFrame(
            positions=self._states[:, :2].copy(),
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
