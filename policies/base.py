"""What every scripted team policy is, and the compute it accounts for.

A team policy drives the cooperative agents. It decides only from what each
agent legitimately has: its own observation and info (own pose and goal,
radius-limited neighbours) and messages from teammates inside its radius. It
never reads the env's hidden state, which the benchmark checks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from darrms_env import ControlBounds, DarrmsConfig, checks

Observations = dict[str, np.ndarray]
Infos = dict[str, dict[str, Any]]
Actions = dict[str, np.ndarray]


@dataclass
class ComputeAccounting:
    """Counters of the work a policy really did (DESIGN §5); all deterministic.

    Bytes are the ``nbytes`` of arrays the pipeline really took in or made:
    attended observation entries, predictor states and outputs, teammates'
    messages, and the parameters and solution of every optimisation: each NLP
    solve's vectors, and each radius update's (``planner_bytes``).
    """

    perception_bytes: int = 0
    prediction_bytes: int = 0
    message_bytes: int = 0
    planner_bytes: int = 0
    solves: int = 0
    solver_iterations: int = 0
    fallbacks: int = 0
    safety_overrides: int = 0
    agent_steps: int = 0
    interacting_agent_steps: int = 0
    check_bytes: int = 0
    """Bytes read by the standing-plan checks (plans and predictions compared)."""
    plan_checks: int = 0
    """Plans checked instead of solved: standing plans against the latest predictions, and game-tree
    nodes against the obstacles their player's earlier plan was not solved against."""
    plans_kept: int = 0
    """Checked plans that kept their margin, so were not re-solved."""
    nodes_reused: int = 0
    """Game-tree nodes solved by a plan the player already had: the obstacles it was not solved against stay clear."""
    starts_skipped: int = 0
    """Extra starts of a multi-start solve not made: its plan kept clear of every obstacle (no side to choose)."""
    order_searches: int = 0
    """Order-of-play searches run: fresh sets, and re-decisions whose bound said a search could win."""
    decision_overruns: int = 0
    """Order decisions cut by the team decision's budget; the rest was deferred to the next step."""
    prediction_failures: int = 0
    """Predictor faults (an exception, or a non-finite output): the track was dropped and restarted."""
    input_faults: int = 0
    """Non-finite inputs ignored: a perceived neighbour's slot (left out that step), or an agent's own
    pose or goal (that agent braked)."""

    @property
    def data_bytes(self) -> int:
        return (
            self.perception_bytes + self.prediction_bytes + self.message_bytes + self.planner_bytes + self.check_bytes
        )

    def as_dict(self) -> dict[str, int]:
        return {**dataclasses.asdict(self), "data_bytes": self.data_bytes}


@runtime_checkable
class TeamPolicy(Protocol):
    """The interface the benchmark drives."""

    name: str
    accounting: ComputeAccounting

    def reset(self, env_config: DarrmsConfig, seed: int | None = None) -> None:
        """Start an episode in a world built from ``env_config``."""

    def act(self, observations: Observations, infos: Infos) -> Actions:
        """Actions for the cooperative agents present in ``observations``."""


OWN_INFO_KEYS = ("agent_id", "is_noncoop", "x", "y", "v", "theta", "goal_x", "goal_y")
"""The keys of a cooperative agent's info (the env's ``infos[a]``) that :func:`coop_agents` and :func:`own_states`
read; a non-cooperative agent's is read for ``is_noncoop`` alone."""


def checked_reset(env_config: Any, seed: Any) -> DarrmsConfig:
    """``reset``'s arguments, refused as ``env.reset`` refuses them: given the env instead of its ``config``,
    a policy used to fail deep inside its set-up with an ``AttributeError``."""
    if not isinstance(env_config, DarrmsConfig):
        checks.fail_type("env_config", env_config, "a DarrmsConfig: the env's .config, not the env")
    if seed is not None:
        checks.integer("seed", seed, 0)
    return env_config


def coop_agents(observations: Observations, infos: Infos, cfg: DarrmsConfig | None = None) -> list[str]:
    """The agents a team policy acts for: the cooperative ones, by agent id, whatever the dicts' order.

    An agent whose info is empty is not acted for: SuperSuit's ``black_death`` gives a departed agent's so.
    Given ``cfg``, the world the policy was reset for, observations of a bigger world are refused.
    """
    try:
        agents = sorted(
            (a for a in observations if infos[a] and not infos[a]["is_noncoop"]), key=lambda a: infos[a]["agent_id"]
        )
        ids = [infos[a]["agent_id"] for a in agents]
        if not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in ids):
            raise TypeError(f"agent ids {ids}, not integers")
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        refuse_unreadable(observations, infos, ("agent_id", "is_noncoop"), e)
        raise
    if cfg is not None and agents and (len(agents) > cfg.n_coop or infos[agents[-1]]["agent_id"] >= cfg.n_coop):
        checks.fail(
            "observations", agents, f"the agents of the world reset() was given (n_coop = {cfg.n_coop}); reset again"
        )
    return agents


def refuse_unreadable(observations: Any, infos: Any, keys: tuple[str, ...], error: BaseException | None = None) -> None:
    """Name what makes ``(observations, infos)`` unreadable: the argument, the agent and the missing ``keys``,
    or else the read's ``error`` (a value of the wrong kind: lists after a JSON round trip, text for a number).

    Call it once a read has failed, then re-raise (without ``error`` it returns when it finds no fault), so a
    valid step pays nothing; the bare ``KeyError`` or ``TypeError`` it replaces named neither argument nor agent."""
    for name, arg in (("observations", observations), ("infos", infos)):
        if not isinstance(arg, Mapping):
            checks.fail_type(name, arg, "a dict keyed by agent, as env.reset and env.step return it")
    for a in observations:
        info = infos.get(a)
        if not isinstance(info, Mapping):
            checks.fail("infos", sorted(infos), f"an info dict for every agent of observations ({a!r} has none)")
        if not info:  # black_death's departed agent
            continue
        missing = [k for k in (("is_noncoop",) if info.get("is_noncoop", False) else keys) if k not in info]
        if missing:
            checks.fail(f"infos[{a!r}]", sorted(info), f"the env's info of the agent; missing {missing}")
    if error is not None:
        checks.fail(
            "infos",
            f"unreadable ({type(error).__name__}: {error})",
            f"the env's infos as reset() and step() give them: numbers and numpy arrays, in the keys {list(keys)}",
        )


def sound_rows(states: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(n,)`` which agents' own pose and goal are finite; the others must brake, never act on NaN."""
    return np.isfinite(states).all(axis=1) & np.isfinite(goals).all(axis=1)


def brake(bounds: ControlBounds) -> np.ndarray:
    """The safe control ``(a_min, 0)`` of an agent that cannot trust its own state."""
    return np.array([bounds.a_min, 0.0])


def own_states(agents: list[str], infos: Infos) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 4)`` poses and ``(n, 2)`` goals of ``agents``, from their own infos."""
    try:
        states = np.array([[infos[a]["x"], infos[a]["y"], infos[a]["v"], infos[a]["theta"]] for a in agents])
        goals = np.array([[infos[a]["goal_x"], infos[a]["goal_y"]] for a in agents])
        if states.dtype.kind not in "biuf" or goals.dtype.kind not in "biuf":
            raise TypeError(f"own state or goal of dtype {states.dtype} / {goals.dtype}, not numbers")
    except (KeyError, TypeError, ValueError) as e:
        refuse_unreadable(dict.fromkeys(agents), infos, OWN_INFO_KEYS, e)
        raise
    return states.reshape(-1, 4), goals.reshape(-1, 2)
