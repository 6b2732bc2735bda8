"""The DARRMS world as a native PettingZoo ``ParallelEnv``."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from darrms_env import actions as act
from darrms_env import observation as ob
from darrms_env import proximity, scenarios
from darrms_env.config import DarrmsConfig, make_config
from darrms_env.dynamics import THETA, ControlBounds, V, X, Y
from darrms_env.dynamics import step as dynamics_step
from darrms_env.noncoop import NoncoopDriver

RENDER_MODES = ("human", "rgb_array")
STATE_FIELDS = ("x", "y", "v", "cos_heading", "sin_heading", "goal_x", "goal_y", "attention_radius", "alive", "noncoop")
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
        n = cfg.n_agents
        bound = ob.GOAL_BOUND_M
        per_agent_lo = [-bound, -bound, 0.0, -1.0, -1.0, -bound, -bound, 0.0, 0.0, 0.0]
        per_agent_hi = [bound, bound, cfg.v_max, 1.0, 1.0, bound, bound, cfg.r_max, 1.0, 1.0]
        self.state_space = spaces.Box(
            np.array(per_agent_lo * n, dtype=np.float32), np.array(per_agent_hi * n, dtype=np.float32)
        )
        self.agents: list[str] = []
        self._rngs: list[np.random.Generator] | None = None
        self._renderer: Any = None
        self._perception: ob.Perception | None = None
        self._perceived_ids = np.empty(0, dtype=np.int64)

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
        self._trails = [deque([tuple(p)], maxlen=max(cfg.trail_length, 1)) for p in self._states[:, :2]]
        self.agents = list(self.possible_agents)
        zeros = np.zeros(cfg.n_agents, dtype=bool)
        min_sep = proximity.check(self._states[:, :2], self._states[:, :2], cfg.collision_distance, 0.0)
        obs, infos = self._observe(self.agents, min_sep.min_separation, zeros, zeros, zeros)
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        cfg = self.config
        if not self.agents:
            raise RuntimeError("step() called with no agents left; call reset() first")
        u, clipped = self._validate(actions)
        phys = act.to_physical(u, cfg)
        idx = np.array([self._world_index[a] for a in self.agents])
        controls = np.zeros((cfg.n_agents, 2))
        controls[idx] = phys[:, :2]
        self._radii[idx] = phys[:, 2]
        if len(self._scripted):
            controls[self._scripted] = self._driver.controls(
                self._states[self._scripted], self._goals[self._scripted], self._step_count
            )
        alive = np.flatnonzero(self._alive)
        old_xy = self._states[alive, :2]
        self._states[alive] = dynamics_step(self._states[alive], controls[alive], self._bounds, cfg.dt)
        for i in alive:
            self._trails[i].append((self._states[i, X], self._states[i, Y]))
        self._step_count += 1

        prox = proximity.check(old_xy, self._states[alive, :2], cfg.collision_distance, cfg.v_max * cfg.dt)
        self.collisions += len(prox.pairs)
        goal_dist = np.linalg.norm(self._goals - self._states[:, :2], axis=1)
        reached = np.zeros(cfg.n_agents, dtype=bool)
        reached[alive] = goal_dist[alive] <= cfg.goal_tolerance
        collided = np.zeros(cfg.n_agents, dtype=bool)
        collided[alive] = prox.collided
        min_sep = np.full(cfg.n_agents, np.inf)
        min_sep[alive] = prox.min_separation
        progress = self._goal_dist - goal_dist
        self._goal_dist = goal_dist
        done = reached | (collided if cfg.collision_mode == "terminate" else False)
        clipped_world = np.zeros(cfg.n_agents, dtype=bool)
        clipped_world[idx] = clipped

        stepping = self.agents
        obs, infos = self._observe(stepping, min_sep, collided, reached, clipped_world)
        rewards, terms, truncs = {}, {}, {}
        truncate = self._step_count >= cfg.max_steps
        for a in stepping:
            i = self._world_index[a]
            rewards[a] = float(
                cfg.w_progress * progress[i]
                + cfg.goal_bonus * reached[i]
                - cfg.collision_penalty * collided[i]
                - cfg.time_penalty
                - cfg.attention_cost * (self._radii[i] / cfg.r_max) ** 2
            )
            terms[a] = bool(done[i])
            truncs[a] = truncate
        self._alive &= ~done
        if truncate:
            self._alive[:] = False
        self.agents = [a for a in stepping if not (terms[a] or truncs[a])]
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def _validate(self, actions: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Stack the living agents' actions, raising on anything malformed, clipping the rest."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict of agent name -> action, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            bad = unknown[0]
            why = "is done and has left the world" if bad in self.possible_agents else "is unknown"
            raise ValueError(f"actions: agent {bad!r} {why}; allowed agents now: {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: no action for living agent(s) {missing}; every agent in env.agents must act")
        u = np.empty((len(self.agents), act.ACTION_DIM))
        for k, a in enumerate(self.agents):
            try:
                x = np.asarray(actions[a], dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise ValueError(f"actions[{a!r}] is not numeric: {actions[a]!r}") from e
            if x.shape != (act.ACTION_DIM,):
                raise ValueError(f"actions[{a!r}] has shape {x.shape}; allowed: ({act.ACTION_DIM},)")
            if not np.isfinite(x).all():
                raise ValueError(
                    f"actions[{a!r}] = {x.tolist()} contains NaN or inf; allowed: finite values in [-1, 1]"
                )
            u[k] = x
        clipped = (np.abs(u) > 1.0).any(axis=1)
        return np.clip(u, -1.0, 1.0), clipped

    def _observe(
        self,
        agents: list[str],
        min_sep: np.ndarray,
        collided: np.ndarray,
        reached: np.ndarray,
        clipped: np.ndarray,
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Observations and infos for ``agents``, perceived among all agents alive this step."""
        alive = np.flatnonzero(self._alive)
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
        row = {w: r for r, w in enumerate(alive)}
        nbytes = ob.perception_bytes(p.num_attended)
        obs, infos = {}, {}
        for a in agents:
            i = self._world_index[a]
            r = row[i]
            s = self._states[i]
            obs[a] = p.obs[r]
            infos[a] = {
                "agent_id": i,
                "is_noncoop": int(self._noncoop_mask[i]),
                "step": self._step_count,
                "x": float(s[X]),
                "y": float(s[Y]),
                "v": float(s[V]),
                "theta": float(s[THETA]),
                "goal_x": float(self._goals[i, 0]),
                "goal_y": float(self._goals[i, 1]),
                "attention_radius": float(self._radii[i]),
                "num_attended": int(p.num_attended[r]),
                "perception_bytes": int(nbytes[r]),
                "min_separation": float(min_sep[i]),
                "collided": int(collided[i]),
                "reached_goal": int(reached[i]),
                "action_clipped": int(clipped[i]),
                "neighbor_ids": p.neighbor_ids[r].copy(),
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
            import gymnasium

            gymnasium.logger.warn("render() called without render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            from darrms_env.rendering import Renderer

            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.render(self._frame())

    def _frame(self) -> Any:
        from darrms_env.rendering import RenderFrame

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
            trails=[np.array(t) for t in self._trails],
            step=self._step_count,
            time_s=self._step_count * self.config.dt,
            collisions=self.collisions,
            names=list(self.world_agents),
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle; they are rebuilt lazily
        return state
