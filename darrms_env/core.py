"""The batched core: ``B`` worlds of ``n`` agents in one state array, stepped together.

Every world's rules are applied here, in one order: actuation, integration
(:mod:`~darrms_env.dynamics`), swept collisions (:mod:`~darrms_env.proximity`),
arrival, rewards (:mod:`~darrms_env.rewards`), perception
(:mod:`~darrms_env.observation`) and the episode's end; a dense group's
step runs them in one compiled call (:mod:`~darrms_env.kernels`). The PettingZoo
:class:`~darrms_env.env.DarrmsParallelEnv` is this core with ``B = 1``; the
TorchRL env and the SB3 adapter are views of it with ``B`` worlds.

**Design.** State is ``(B, n, 4)``, goals ``(B, n, 2)``, and masks ``(B, n)``.
A step groups the running worlds by how many agents are alive, gathers each
group's living agents into dense ``(G, m, ...)`` stacks and runs every kernel
once per group. Within a world the numbers are the same as a world stepped
alone, bit for bit: the kernels are elementwise or reduce within a world,
and each world draws from its own seeded streams (scenario, sensor noise,
non-cooperative behaviour) with the shapes it would draw alone. Scenario
layouts and scripted behaviours are called per world through their
registries, one behaviour instance per world.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from darrms_env import actions as act
from darrms_env import kernels
from darrms_env import observation as ob
from darrms_env.checks import fail, fail_type, finite_array, integer
from darrms_env.config import DarrmsConfig
from darrms_env.dynamics import CONTROL_DIM, THETA, XY, V, X, Y
from darrms_env.noncoop import get_noncoop_behavior, noncoop_behavior_names
from darrms_env.rewards import rewards as step_rewards
from darrms_env.scenarios import get_scenario, reset_layout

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
    "ignored_actions",
    "neighbor_ids",
    "neighbor_pos",
    "neighbor_vel",
)
"""Every agent's info, at reset and at step: numeric, fixed keys (TorchRL turns them into specs)."""
STEP_KEYS = ("obs", "reward", "terminated", "truncated", "active")
"""The per-agent arrays of :meth:`BatchedCore.dense`, before the info keys."""
STREAMS = 3
"""Seeded streams per world: scenario, sensor noise, non-cooperative behaviour (in that spawn order)."""


def check_finite(u: np.ndarray, shape: tuple[int, ...], axes: str = "worlds, acting agents, 3") -> np.ndarray:
    """A batch of actions of ``shape`` (its ``axes`` named in the message), finite: else a ``ValueError``."""
    if isinstance(u, np.ma.MaskedArray) and np.ma.is_masked(u):
        fail("actions", "<masked array>", "an array without masked entries")
    u = np.asarray(u)
    if u.shape != shape:
        fail("actions shape", u.shape, f"{shape} ({axes})")
    if u.dtype.kind not in "biuf":
        fail("actions", f"an array of dtype {u.dtype}", "finite real numbers")
    if not np.isfinite(u).all():
        at = tuple(np.argwhere(~np.isfinite(u))[0].tolist())  # in a batch of 1,024 worlds, say where
        fail("actions", f"{u[at]} at index {at} ({axes})", "finite real numbers")
    return u


class Group(NamedTuple):
    """One step (or reset) of ``G`` worlds that had ``m`` living agents each, as dense stacks."""

    worlds: np.ndarray  # (G,) world indices
    ids: np.ndarray  # (G, m) world ids of the living agents, ascending; the acting ones come first
    perception: ob.Perception  # (G, m, ...)
    min_separation: np.ndarray  # (G, m) m
    collided: np.ndarray  # (G, m) bool
    reached: np.ndarray  # (G, m) bool
    reward: np.ndarray | None  # (G, m), None at reset; rows of scripted agents are not rewards of anyone
    done: np.ndarray  # (G, m) bool: terminated this step (the agent leaves)
    truncated: np.ndarray  # (G,) bool: the world hit max_steps this step


class BatchedCore:
    """``batch_size`` independent worlds of one config, seeded and reset per world.

    Acting agents (those with action spaces: the cooperative ones, and the
    non-cooperative ones when their behaviour is not scripted) are the world
    ids ``0 .. n_acting - 1``; actions are ``(B, n_acting, 3)``.
    """

    def __init__(self, config: DarrmsConfig, batch_size: int = 1) -> None:
        if not isinstance(config, DarrmsConfig):
            fail_type("config", config, "a DarrmsConfig (darrms_env.make_config(...))")
        cfg = self.config = config
        self.batch_size = b = integer("batch_size", batch_size, 1)
        self.scenario = get_scenario(cfg.scenario)
        self.behavior = get_noncoop_behavior(cfg.noncoop_behavior)
        n = self.n_agents = cfg.n_agents
        self.n_coop = cfg.n_coop
        scripted = self.behavior.scripted
        self.n_acting = cfg.n_coop if scripted else n
        if not self.n_acting:  # every front end (the env, the SB3 and TorchRL adapters) needs an agent that acts
            scripted_names = set(noncoop_behavior_names(scripted_only=True))
            acting = [b for b in noncoop_behavior_names() if b not in scripted_names]
            fail(
                "n_coop",
                cfg.n_coop,
                f">= 1, since noncoop_behavior = {cfg.noncoop_behavior!r} is scripted and no agent would take "
                f"actions; or a behaviour whose agents act, one of {acting}",
            )
        self.noncoop_mask = np.arange(n) >= cfg.n_coop
        self.scripted_ids = np.arange(cfg.n_coop, n) if scripted else np.empty(0, dtype=np.int64)
        self.states = np.zeros((b, n, 4))
        self.goals = np.zeros((b, n, 2))
        self.alive = np.zeros((b, n), dtype=bool)
        self.radii = np.full((b, n), cfg.r_max)
        self.goal_dist = np.zeros((b, n))
        self.steps = np.zeros(b, dtype=np.int64)
        self.collisions = np.zeros(b, dtype=np.int64)  # contacts of pairs with at least one cooperative agent
        self.noncoop_collisions = np.zeros(b, dtype=np.int64)  # contacts between two non-cooperative agents
        self._contacts: list[set[tuple[int, int]]] = [set() for _ in range(b)]
        self._touching = np.zeros(b, dtype=bool)  # worlds with a lasting contact to follow
        self._any_touching = False
        self._rngs: list[list[np.random.Generator] | None] = [None] * b
        self._noise_rngs: list[np.random.Generator | None] = [None] * b  # each world's sensor-noise stream
        self._drivers: list[Any] = [None] * b
        self._worlds = np.arange(b)
        self._all_ids = np.broadcast_to(np.arange(n), (b, n))  # every agent of every world alive
        self._all_noncoop = self.noncoop_mask[self._all_ids]
        self._scripted_which = self.scripted_ids - cfg.n_coop

    # --- reset --------------------------------------------------------------------
    def seeded(self, world: int) -> bool:
        return self._rngs[world] is not None

    def _world_indices(self, worlds: Any) -> np.ndarray:
        """``worlds`` as indices: a list of them, or a boolean mask of every world (a bool list read as
        indices reset worlds 1, 0, 1 for the mask [True, False, True])."""
        allowed = (
            f"a list of world indices in [0, {self.batch_size - 1}], or a boolean mask of {self.batch_size} worlds"
        )
        raw = np.asarray(worlds)
        if raw.dtype == bool:
            if raw.shape != (self.batch_size,):
                fail("worlds", raw.tolist(), allowed)
            return np.flatnonzero(raw)
        if raw.shape == (0,):
            return np.zeros(0, dtype=np.int64)
        if raw.ndim != 1 or raw.dtype.kind not in "iu" or not ((raw >= 0) & (raw < self.batch_size)).all():
            fail("worlds", raw.tolist(), allowed)
        return raw.astype(np.int64)

    def reset(
        self,
        worlds: np.ndarray | list[int],
        seeds: list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> Group:
        """Reset ``worlds``; world ``b`` seeded with ``s`` is exactly a single env's ``reset(seed=s)``.

        A world reset without a seed continues its streams (a new episode), as
        a single env's ``reset()`` does.
        """
        cfg = self.config
        worlds = self._world_indices(worlds)
        seeds = [None] * len(worlds) if seeds is None else seeds
        if len(seeds) != len(worlds):
            fail("seeds", seeds, f"one seed (or None) per reset world, {len(worlds)} of them")
        # Lay out every world and build its drivers before changing any, and put the streams back if one
        # fails: a failed first reset (bad options) left the env seeded, so its step() played an empty episode.
        saved = [(w, self._rngs[w], _stream_states(self._rngs[w])) for w in worlds.tolist()]
        episodes = []
        try:
            for w, seed in zip(worlds.tolist(), seeds, strict=True):
                if seed is not None or self._rngs[w] is None:
                    seed = None if seed is None else integer("seed", seed, 0)
                    # Independent streams, so that e.g. sensor noise never shifts the scenario.
                    self._rngs[w] = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(STREAMS)]
                scenario_rng, noise_rng, noncoop_rng = self._rngs[w]
                starts, goals = reset_layout(self.scenario, cfg, scenario_rng, options)
                driver = self.behavior(cfg, noncoop_rng) if self.behavior.scripted else None
                episodes.append((w, starts, goals, noise_rng, driver))
        except BaseException:
            for w, rngs, states in reversed(saved):
                self._rngs[w] = rngs
                for rng, state in zip(rngs or (), states, strict=True):
                    rng.bit_generator.state = state
            raise
        for w, starts, goals, noise_rng, driver in episodes:
            self._noise_rngs[w], self._drivers[w] = noise_rng, driver
            self.states[w] = starts
            self.goals[w] = goals
            self.goal_dist[w] = np.linalg.norm(self.goals[w] - self.states[w, :, XY], axis=1)
        self.alive[worlds] = True
        self.radii[worlds] = cfg.r_max
        self.radii[np.ix_(worlds, self.scripted_ids)] = cfg.r_min  # scripted agents ignore everyone
        self.steps[worlds] = 0
        self.collisions[worlds] = 0
        self.noncoop_collisions[worlds] = 0
        self._touching[worlds] = False
        self._any_touching = bool(self._touching.any())
        for w in worlds.tolist():
            self._contacts[w] = set()
        xy = self.states[worlds][..., XY]
        sep = kernels.proximity_check(xy, xy, cfg.collision_distance, 0.0).min_separation
        ids = np.broadcast_to(np.arange(self.n_agents), (len(worlds), self.n_agents))
        p = self._perceive(worlds, ids, self.states[worlds], self.goals[worlds], self.radii[worlds])
        none = np.zeros(ids.shape, dtype=bool)
        return Group(worlds, ids, p, sep, none, none, None, none, np.zeros(len(worlds), dtype=bool))

    # --- step -----------------------------------------------------------------------
    def running(self) -> np.ndarray:
        """``(B,)`` worlds with an acting agent left: the ones :meth:`step` advances."""
        return self.alive[:, : self.n_acting].any(axis=1)

    def step(self, u: np.ndarray, *, checked: bool = False) -> list[Group]:
        """Advance every running world one step under normalised actions ``u`` ``(B, n_acting, 3)``.

        ``u`` must be finite (else a ``ValueError``; ``checked``: the caller has checked it, as the env and the
        adapters do, so it is not checked twice) and inside ``[-1, 1]`` (the env clips and reports);
        rows of agents that are not alive are ignored. Agents that end leave
        the world; a world without acting agents stops until it is reset.
        """
        cfg = self.config
        n_act = self.n_acting
        if not checked:
            u = check_finite(u, (self.batch_size, n_act, act.ACTION_DIM))  # a NaN would spread through the world
        controls = np.zeros((self.batch_size, self.n_agents, CONTROL_DIM))
        if self.alive.all():  # the common case: one full group
            kernels.actuate(u, cfg, self.radii, controls)
            self._script(controls, None)
            return [self._step_group(self._worlds, None, controls)]
        radii = self.radii.copy()
        kernels.actuate(u, cfg, radii, controls)
        acting_alive = self.alive[:, :n_act]
        self.radii[:, :n_act] = np.where(acting_alive, radii[:, :n_act], self.radii[:, :n_act])
        running = acting_alive.any(axis=1)
        self._script(controls, running)
        counts = self.alive.sum(axis=1)
        groups = []
        for m in np.unique(counts[running]).tolist():
            worlds = np.flatnonzero(running & (counts == m))
            ids = np.nonzero(self.alive[worlds])[1].reshape(len(worlds), m)
            groups.append(self._step_group(worlds, ids, controls))
        return groups

    def _script(self, controls: np.ndarray, running: np.ndarray | None) -> None:
        """The scripted agents' controls, from each running world's own behaviour instance (``None``: all)."""
        if not len(self.scripted_ids):
            return
        n_coop, sid = self.n_coop, self.scripted_ids
        worlds = (
            range(self.batch_size)
            if running is None
            else np.flatnonzero(running & self.alive[:, sid].any(axis=1)).tolist()
        )
        everyone = slice(n_coop, None)
        for w in worlds:
            if running is None:  # every agent alive: slices (copied, as the gathers below are), no masks
                scripted = everyone
                args = (self._scripted_which.copy(), self.states[w, everyone].copy(), self.goals[w, everyone].copy())
                coop = self.states[w, :n_coop].copy()
            else:
                alive = self.alive[w]
                scripted = sid[alive[sid]]
                args = (scripted - n_coop, self.states[w, scripted], self.goals[w, scripted])
                coop = self.states[w, :n_coop][alive[:n_coop]]
            u = self._drivers[w].controls(*args, int(self.steps[w]), coop)
            shape = (len(args[0]), CONTROL_DIM)
            if not (type(u) is np.ndarray and u.shape == shape and u.dtype.kind in "fiu" and np.isfinite(u).all()):
                # A user's behaviour returning NaN made its agent vanish from every perception, silently.
                u = finite_array(f"noncoop_behavior {self.config.noncoop_behavior!r}: controls()", u, shape)
            controls[w, scripted] = u

    def _step_group(self, worlds: np.ndarray, ids: np.ndarray | None, controls: np.ndarray) -> Group:
        """Integrate, collide, arrive, reward, perceive and end ``G`` worlds of ``m`` living agents.

        ``ids is None`` means every agent of every world is alive: no gathers.
        """
        cfg = self.config
        full = ids is None
        if full:
            ids = self._all_ids
            before, goals, radii, prev_dist = self.states, self.goals, self.radii, self.goal_dist
        else:
            at = (worlds[:, None], ids)
            before, goals, radii, prev_dist = self.states[at], self.goals[at], self.radii[at], self.goal_dist[at]
            controls = controls[at]
        rngs = self._noise_rngs if full else [self._noise_rngs[w] for w in worlds.tolist()]
        noncoop = self._all_noncoop if full else self.noncoop_mask[ids]
        moved = kernels.world_step(cfg, before, controls, goals, radii, prev_dist, noncoop, ids, rngs)
        after, prox, goal_dist, reached, base, p = moved
        if full:
            self.states, self.goal_dist = after, goal_dist
            self.steps += 1
            steps = self.steps
        else:
            self.states[at], self.goal_dist[at] = after, goal_dist
            self.steps[worlds] += 1
            steps = self.steps[worlds]
        self._count_contacts(worlds, ids, prox.pairs)
        reward = step_rewards(cfg, base, radii, after, prox.min_separation, p.num_attended)
        done = reached | prox.collided if cfg.collision_mode == "terminate" else reached
        truncated = steps >= cfg.max_steps
        if done.any():
            g, i = np.nonzero(done)
            self.alive[worlds[g], ids[g, i]] = False
        if truncated.any():
            self.alive[worlds[truncated]] = False
        return Group(worlds, ids, p, prox.min_separation, prox.collided, reached, reward, done, truncated)

    def _count_contacts(self, worlds: np.ndarray, ids: np.ndarray, pairs: np.ndarray) -> None:
        """Count each contact once, when it starts (in 'count' mode a contact can last steps)."""
        if not len(pairs) and not self._any_touching:  # the common case: nobody touches, nobody did
            return
        rows = set(pairs[:, 0].tolist()) | set(np.flatnonzero(self._touching[worlds]).tolist())
        for g in sorted(rows):
            w = int(worlds[g])
            mine = pairs[pairs[:, 0] == g]
            contacts = {(int(ids[g, i]), int(ids[g, j])) for _, i, j in mine.tolist()}
            for i, j in contacts - self._contacts[w]:
                # Attributed (DESIGN §6): a pair with a cooperative agent counts against the team.
                if self.noncoop_mask[i] and self.noncoop_mask[j]:
                    self.noncoop_collisions[w] += 1
                else:
                    self.collisions[w] += 1
            self._contacts[w] = contacts
            self._touching[w] = bool(contacts)
        self._any_touching = bool(self._touching.any())

    def _perceive(
        self, worlds: np.ndarray, ids: np.ndarray, states: np.ndarray, goals: np.ndarray, radii: np.ndarray
    ) -> ob.Perception:
        rngs = [self._noise_rngs[w] for w in worlds.tolist()]
        return kernels.perceive(self.config, states, goals, radii, self.noncoop_mask[ids], ids, rngs)

    # --- dense views ------------------------------------------------------------------
    def dense(
        self, groups: list[Group], clipped: np.ndarray | None = None, infos: bool = True
    ) -> dict[str, np.ndarray]:
        """The groups' acting agents as ``(B, n_acting, ...)`` arrays: :data:`STEP_KEYS`, then :data:`INFO_KEYS`.

        ``active`` marks the agents that took part (alive when the step began);
        every other row is zero. ``clipped`` ``(B, n_acting)`` fills ``action_clipped``;
        ``ignored_actions`` stays 0, since dense actions have a row for every agent by design.
        """
        b, n_act, k = self.batch_size, self.n_acting, self.config.k_slots
        out = {
            "obs": np.zeros((b, n_act, ob.obs_dim(self.config)), dtype=np.float32),
            "reward": np.zeros((b, n_act)),
            "terminated": np.zeros((b, n_act), dtype=bool),
            "truncated": np.zeros((b, n_act), dtype=bool),
            "active": np.zeros((b, n_act), dtype=bool),
        }
        if infos:
            for key in INFO_KEYS:
                shape = {"neighbor_ids": (k,), "neighbor_pos": (k, 2), "neighbor_vel": (k, 2)}.get(key, ())
                dtype = np.float64 if key in _FLOAT_INFOS else np.int64
                out[key] = np.zeros((b, n_act, *shape), dtype=dtype)
            out["neighbor_ids"][:] = -1
        for g in groups:
            gi, ri = np.nonzero(g.ids < n_act)
            w, aid = g.worlds[gi], g.ids[gi, ri]
            at, src = (w, aid), (gi, ri)
            p = g.perception
            out["obs"][at] = p.obs[src]
            if g.reward is not None:
                out["reward"][at] = g.reward[src]
            out["terminated"][at] = g.done[src]
            out["truncated"][at] = g.truncated[gi]
            out["active"][at] = True
            if not infos:
                continue
            pose = self.states[at]
            for key, col in (("x", X), ("y", Y), ("v", V), ("theta", THETA)):
                out[key][at] = pose[:, col]
            out["goal_x"][at], out["goal_y"][at] = self.goals[at].T
            out["agent_id"][at] = aid
            out["is_noncoop"][at] = self.noncoop_mask[aid]
            out["step"][at] = self.steps[w]
            out["attention_radius"][at] = self.radii[at]
            out["num_attended"][at] = p.num_attended[src]
            out["perception_bytes"][at] = ob.perception_bytes(p.num_attended[src])
            out["min_separation"][at] = g.min_separation[src]
            out["collided"][at] = g.collided[src]
            out["reached_goal"][at] = g.reached[src]
            out["neighbor_ids"][at] = p.neighbor_ids[src]
            out["neighbor_pos"][at] = p.neighbor_kin[src][..., :2]
            out["neighbor_vel"][at] = p.neighbor_kin[src][..., 2:]
        if infos and clipped is not None:
            out["action_clipped"][:] = clipped & out["active"]
        return out


_FLOAT_INFOS = frozenset(
    ("x", "y", "v", "theta", "goal_x", "goal_y", "attention_radius", "min_separation", "neighbor_pos", "neighbor_vel")
)


def _stream_states(rngs: list[np.random.Generator] | None) -> list[dict[str, Any]]:
    return [rng.bit_generator.state for rng in rngs or ()]
