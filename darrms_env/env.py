"""The DARRMS world as a native PettingZoo ``ParallelEnv``: the batched core with one world.

Each step validates the actions and hands them to :class:`~darrms_env.core.BatchedCore`
(``B = 1``), which holds the world's rules once: it actuates (acting agents
from their actions, scripted ones from their :mod:`~darrms_env.noncoop`
behaviour), integrates, checks collisions, rewards and observes. This class
only speaks PettingZoo: dicts keyed by agent, infos, removal of done agents,
``state()`` and rendering.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import logger, spaces
from pettingzoo import ParallelEnv

from darrms_env import actions as act
from darrms_env import kernels
from darrms_env import observation as ob
from darrms_env.checks import fail, finite_array
from darrms_env.config import DarrmsConfig, make_config
from darrms_env.core import INFO_KEYS, BatchedCore, Group
from darrms_env.dynamics import THETA, XY, V, X, Y
from darrms_env.rendering import RENDER_MODES, Renderer, RenderFrame
from darrms_env.scenarios.base import WORLD_EXTENT_M

__all__ = ["INFO_KEYS", "STATE_FIELDS", "DarrmsParallelEnv"]

STATE_FIELDS = ("x", "y", "v", "cos_heading", "sin_heading", "goal_x", "goal_y", "attention_radius", "alive", "noncoop")
"""Per-agent columns of :meth:`DarrmsParallelEnv.state`, every world agent in turn."""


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
    key ``action_clipped`` says so; NaN, inf, wrong shapes, unknown agents and
    a living agent without an action raise ``ValueError``. Actions for agents
    that have already left (in ``possible_agents``, not in ``agents``), as
    TorchRL and RLlib send, are ignored: the info key ``ignored_actions``
    counts them and :attr:`ignored_agents` names them; ``strict_actions=True``
    raises instead.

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
    ``reset(options={"starts": ..., "goals": ...})``. Every start and goal
    must lie within the world extent, ``|x|, |y| <= 1e6`` m
    (:data:`darrms_env.scenarios.base.WORLD_EXTENT_M`), or reset raises. Non-cooperative agents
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
    * v1 (darrms-env 0.2): the goal is observed as a distance clipped at
      ``goal_clip_m`` plus a bearing (cos, sin), so bounds survive normalising
      wrappers (the ego block has 8 fields); actions for departed agents are
      ignored and counted (``ignored_actions``) instead of refused; reward
      options ``threat_penalty``, ``near_miss_penalty``, ``attended_cost``
      (off by default).
    * v0: initial release.
    """

    metadata = {"render_modes": list(RENDER_MODES), "name": "darrms_v1", "is_parallelizable": True, "render_fps": 30}

    def __init__(self, config: DarrmsConfig | None = None, render_mode: str | None = None, **overrides: Any) -> None:
        self.config = cfg = make_config(config, **overrides)
        if render_mode is not None and render_mode not in RENDER_MODES:
            fail("render_mode", render_mode, f"None or one of {list(RENDER_MODES)}")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": cfg.render_fps}
        self._core = core = BatchedCore(cfg, 1)
        self.coop_agents = [f"coop_{i}" for i in range(cfg.n_coop)]
        self.noncoop_agents = [f"noncoop_{i}" for i in range(cfg.n_noncoop)]
        self.world_agents = self.coop_agents + self.noncoop_agents
        # The acting agents are the world ids 0 .. n_acting - 1 (the core's convention).
        self.possible_agents = self.world_agents[: core.n_acting]
        self._world_index = {name: i for i, name in enumerate(self.world_agents)}
        self._acting = np.arange(cfg.n_agents) < core.n_acting
        self._u = np.zeros((1, core.n_acting, act.ACTION_DIM))
        self.observation_spaces = {a: ob.observation_space(cfg) for a in self.possible_agents}
        self.action_spaces = {a: act.action_space() for a in self.possible_agents}
        self.state_space = _state_space(cfg)
        self.agents: list[str] = []
        self._agent_set: set[str] = set()
        self.ignored_agents: tuple[str, ...] = ()
        """The departed agents whose actions the last step ignored (the info's ``ignored_actions`` counts them)."""
        self._renderer: Any = None
        self._last_group: Group | None = None  # the last reset's or step's, for render_frame's edges
        self._trails: np.ndarray | None = None
        self._episodes = 0  # resets so far, so the renderer knows a new episode from a frame at step 0

    # --- spaces ---------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._check_agent(agent, "observation_space")]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[self._check_agent(agent, "action_space")]

    def _check_agent(self, agent: str, where: str) -> str:
        if not isinstance(agent, str) or agent not in self.action_spaces:
            fail(f"{where}(agent)", agent, f"one of {self.possible_agents}")
        return agent

    # --- episode ----------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        cfg = self.config
        group = self._core.reset([0], [seed], options)
        self._episodes += 1
        # Ring buffer of positions for rendering trails; not kept when nothing renders.
        self._trails = None
        if self.render_mode is not None:
            self._trails = np.repeat(self._core.states[:, :, XY], max(cfg.trail_length, 1), axis=0)
        self._set_agents(list(self.possible_agents))
        self.ignored_agents = ()
        obs, infos = self._package(self.agents, group, np.zeros(len(self.agents), dtype=bool))
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        self._require_reset("step")
        if not isinstance(actions, dict):
            fail("actions", actions, "a dict of agent name -> action")
        actions = self._living_actions(actions)
        if not self.agents:
            # SuperSuit's black_death steps a finished env once more with no actions.
            return {}, {}, {}, {}, {}
        u, clipped = self._validate(actions)
        if len(u) == len(self._u[0]):  # nobody has left: every row, in order
            self._u[0] = u
        else:
            self._u[0, self._agent_idx] = u
        (group,) = self._core.step(self._u, checked=True)  # _validate checked the actions
        if self._trails is not None:
            self._trails[self.step_count % len(self._trails)] = self._core.states[0, :, XY]
        stepping = self.agents
        n = len(stepping)
        obs, infos = self._package(stepping, group, clipped)
        rewards = dict(zip(stepping, group.reward[0, :n].tolist(), strict=True))
        done = group.done[0, :n].tolist()
        terms = dict(zip(stepping, done, strict=True))
        truncated = bool(group.truncated[0])
        truncs = dict.fromkeys(stepping, truncated)
        if truncated or any(done):  # (a scripted agent that leaves was never in self.agents)
            alive = self._core.alive[0]
            self._set_agents([a for a in stepping if alive[self._world_index[a]]])
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    # --- the phases of a step ---------------------------------------------------------
    def _living_actions(self, actions: dict[str, Any]) -> dict[str, Any]:
        """The living agents' actions: departed agents' ones dropped (and named in :attr:`ignored_agents`).

        Unknown names, a living agent without an action and, with ``strict_actions``, a departed agent raise.
        """
        if actions.keys() == self._agent_set:
            self.ignored_agents = ()
            return actions
        departed = tuple(a for a in actions if a not in self._agent_set and a in self.action_spaces)
        # Keys must be exactly the living agents plus departed ones: an unknown name in place of a living
        # agent's keeps the count, so the count alone does not tell.
        exact = len(departed) + len(self._agent_set) == len(actions) and self._agent_set <= actions.keys()
        if self.config.strict_actions or not exact:
            self._raise_for_agents(actions)
        self.ignored_agents = departed
        return {a: u for a, u in actions.items() if a in self._agent_set}

    def _validate(self, actions: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Stack the living agents' actions, raising on anything malformed, clipping the rest."""
        rows = [actions[a] for a in self.agents]
        try:
            raw = np.array(rows)
            ok = raw.dtype.kind in "biuf" and raw.shape == (len(self.agents), act.ACTION_DIM)
        except (TypeError, ValueError):
            ok = False
        # np.array reads a masked array's data under its mask: leave those to finite_array, which refuses them.
        ok = ok and not any(isinstance(r, np.ma.MaskedArray) and np.ma.is_masked(r) for r in rows)
        if ok:
            u, clipped, finite = kernels.clip_actions(raw)
            if finite:
                return u, clipped
        # The slow path, only to say which agent's action is wrong and how.
        for a in self.agents:
            finite_array(f"actions[{a!r}]", actions[a], (act.ACTION_DIM,))
        raise AssertionError("unreachable: some action was malformed")

    def _raise_for_agents(self, actions: dict[str, Any]) -> None:
        for a in actions:
            if a not in self._agent_set:
                if a in self.action_spaces:
                    why = "is done and has left the world; strict_actions=False would ignore it"
                    if not self.config.strict_actions:
                        continue
                else:
                    why = "is unknown"
                fail("actions agent", a, f"one of the living agents {self.agents} ({a!r} {why})")
        missing = [a for a in self.agents if a not in actions]
        fail("actions agents", list(actions), f"an action for every agent in env.agents; missing {missing}")

    def _set_agents(self, agents: list[str]) -> None:
        self.agents = agents
        self._agent_set = set(agents)
        self._agent_idx = np.array([self._world_index[a] for a in agents], dtype=np.int64)

    def _package(
        self, agents: list[str], group: Group, clipped: np.ndarray
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Each agent's observation row and its info (:data:`INFO_KEYS`, plain Python numbers where scalar).

        The acting agents are the first rows of the core's (only) group, in the order of ``agents``.
        """
        core, p = self._core, group.perception
        self._last_group = group
        n = len(agents)
        # Living acting agents, ascending: while none has left they are the first n, and a slice beats a gather.
        world = slice(0, n) if n == core.n_acting else group.ids[0, :n]
        # One bulk conversion to Python scalars: per-element float() dominates at small N.
        pose = core.states[0, world].tolist()
        goal = core.goals[0, world].tolist()
        radius = core.radii[0, world].tolist()
        attended = p.num_attended[0, :n].tolist()
        nbytes = [ob.perception_bytes(a) for a in attended]  # Python ints: cheaper than numpy at small N
        sep = group.min_separation[0, :n].tolist()
        flags = zip(
            core.noncoop_mask[world].tolist(),
            group.collided[0, :n].tolist(),
            group.reached[0, :n].tolist(),
            clipped.tolist(),
            strict=True,
        )
        kin = p.neighbor_kin[0, :n]
        step = int(core.steps[0])
        ignored = len(self.ignored_agents)
        # list() makes the per-agent row views in C: indexing each row in Python costs more at large N.
        rows = list(p.obs[0, :n])
        obs = dict(zip(agents, rows, strict=True))
        infos = {}
        for a, aid, (x, y, v, th), (gx, gy), r, na, nb, sp, f, nid, npos, nvel in zip(
            agents,
            group.ids[0, :n].tolist(),
            pose,
            goal,
            radius,
            attended,
            nbytes,
            sep,
            flags,
            list(p.neighbor_ids[0, :n]),
            list(kin[..., :2]),
            list(kin[..., 2:]),
            strict=True,
        ):
            infos[a] = {
                "agent_id": aid,
                "is_noncoop": int(f[0]),
                "step": step,
                "x": x,
                "y": y,
                "v": v,
                "theta": th,
                "goal_x": gx,
                "goal_y": gy,
                "attention_radius": r,
                "num_attended": na,
                "perception_bytes": nb,
                "min_separation": sp,
                "collided": int(f[1]),
                "reached_goal": int(f[2]),
                "action_clipped": int(f[3]),
                "ignored_actions": ignored,
                "neighbor_ids": nid,
                "neighbor_pos": npos,
                "neighbor_vel": nvel,
            }
        return obs, infos

    # --- global views -----------------------------------------------------------
    def _require_reset(self, where: str) -> None:
        if not self._core.seeded(0):  # before any reset, the world is zeros, not an episode
            raise RuntimeError(f"{where}() called before reset(); call env.reset(seed=...) first")

    def state(self) -> np.ndarray:
        """Every world agent's pose, goal, radius and flags, for centralised critics."""
        self._require_reset("state")
        s, core = self._core.states[0], self._core
        cols = [
            s[:, X],
            s[:, Y],
            s[:, V],
            np.cos(s[:, THETA]),
            np.sin(s[:, THETA]),
            core.goals[0, :, X],
            core.goals[0, :, Y],
            core.radii[0],
            core.alive[0],
            core.noncoop_mask,
        ]
        flat = np.column_stack(cols).astype(np.float32).ravel()
        return np.clip(flat, self.state_space.low, self.state_space.high)

    @property
    def world_state(self) -> dict[str, np.ndarray]:
        """Copies of the raw world arrays, for benchmarks and rendering (never for policies)."""
        core = self._core
        return {
            "states": core.states[0].copy(),
            "goals": core.goals[0].copy(),
            "alive": core.alive[0].copy(),
            "radii": core.radii[0].copy(),
            "noncoop": core.noncoop_mask.copy(),
        }

    @property
    def step_count(self) -> int:
        return int(self._core.steps[0])

    @property
    def collisions(self) -> int:
        """Contacts of pairs with at least one cooperative agent this episode (DESIGN §6)."""
        return int(self._core.collisions[0])

    @property
    def noncoop_collisions(self) -> int:
        """Contacts between two non-cooperative agents this episode, reported apart from the team's."""
        return int(self._core.noncoop_collisions[0])

    # --- rendering --------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            logger.warn("render() called without render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        self._require_reset("render")
        if self._renderer is None:  # pygame itself is imported lazily by the Renderer
            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.render(self.render_frame())

    def render_frame(self) -> RenderFrame:
        """What :meth:`render` draws, as plain numpy (no pygame): for custom renderers and videos."""
        self._require_reset("render_frame")
        edges = []
        if self._last_group is not None:
            perceived = self._last_group.perception.neighbor_ids[0]
            for r, i in enumerate(self._last_group.ids[0]):
                if self._acting[i]:  # scripted agents perceive too, but attend to no one
                    edges.extend((int(i), int(j)) for j in perceived[r] if j >= 0)
        core = self._core
        return RenderFrame(
            positions=core.states[0, :, XY].copy(),
            headings=core.states[0, :, THETA].copy(),
            speeds=core.states[0, :, V].copy(),
            goals=core.goals[0].copy(),
            radii=core.radii[0].copy(),
            alive=core.alive[0].copy(),
            noncoop=core.noncoop_mask.copy(),
            edges=edges,
            trails=self._trail_list(),
            step=self.step_count,
            time_s=self.step_count * self.config.dt,
            collisions=self.collisions,
            names=list(self.world_agents),
            episode=self._episodes,
        )

    def _trail_list(self) -> list[np.ndarray]:
        if self._trails is None:
            return [np.empty((0, 2)) for _ in self.world_agents]
        n, step = len(self._trails), self.step_count
        kept = min(step + 1, n)
        order = (step - kept + 1 + np.arange(kept)) % n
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
    """The bounds of :meth:`DarrmsParallelEnv.state`, column by column of :data:`STATE_FIELDS`.

    Starts and goals lie within the world's extent; an agent gets no farther
    from it than ``v_max`` for ``max_steps``. The bounds used to be 1e4 m, and
    ``state()`` clipped a 60-agent crossing (layouts grow with the team) there.
    """
    bound = WORLD_EXTENT_M
    reach = bound + cfg.v_max * cfg.dt * cfg.max_steps
    limits = {
        "x": (-reach, reach),
        "y": (-reach, reach),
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
