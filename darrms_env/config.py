"""The single place that lists every world parameter, its unit, default and range.

Like highway-env's ``default_config()``, one table drives validation, the
README's parameter table and the benchmark records, so they cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

from darrms_env.checks import ParamSet, build, fail, parameter_rows
from darrms_env.checks import param as _param
from darrms_env.noncoop import noncoop_behavior_names
from darrms_env.scenarios import scenario_names

COLLISION_MODES = ("terminate", "count")


def __getattr__(name: str) -> tuple[str, ...]:
    """``SCENARIOS``, ``NONCOOP_BEHAVIORS`` and ``SCRIPTED_NONCOOP_BEHAVIORS``, read from the registries."""
    lists = {
        "SCENARIOS": scenario_names,
        "NONCOOP_BEHAVIORS": noncoop_behavior_names,
        "SCRIPTED_NONCOOP_BEHAVIORS": lambda: noncoop_behavior_names(scripted_only=True),
    }
    if name in lists:
        return lists[name]()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class DarrmsConfig(ParamSet):
    """Every parameter of the world, validated when built.

    Out-of-range values raise ``ValueError`` naming the parameter, its value
    and what is allowed, so a typo in a sweep fails before any episode runs.
    """

    # --- population and episode --------------------------------------------
    n_coop: int = _param(3, "agents", "cooperative agents (coop_i)", 0, 256)
    n_noncoop: int = _param(1, "agents", "non-cooperative agents (noncoop_i)", 0, 256)
    dt: float = _param(0.1, "s", "simulation step", 1e-3, 1.0)
    max_steps: int = _param(1200, "steps", "truncation horizon", 1, 10_000_000)
    # --- dynamics ------------------------------------------------------------
    v_max: float = _param(12.0, "m/s", "top speed; speed lives in [0, v_max]", 0.1, 100.0)
    a_min: float = _param(-5.0, "m/s^2", "strongest braking (negative)", -100.0, -1e-6)
    a_max: float = _param(3.0, "m/s^2", "strongest acceleration", 1e-6, 100.0)
    omega_max: float = _param(1.0, "rad/s", "turn-rate bound, omega in [-omega_max, omega_max]", 1e-6, 10.0)
    body_radius: float = _param(2.0, "m", "agent disc radius; collision when centres < 2x this", 0.01, 50.0)
    goal_tolerance: float = _param(2.0, "m", "distance at which a goal counts as reached", 0.01, 100.0)
    # --- perception ----------------------------------------------------------
    r_obs: float = _param(150.0, "m", "fixed sensor range (hardware)", 1.0, 10_000.0)
    r_min: float = _param(10.0, "m", "smallest attention radius R_min", 0.0, 10_000.0)
    r_max: float = _param(150.0, "m", "largest attention radius R_max", 0.1, 10_000.0)
    baseline_radius: float = _param(
        100.0,
        "m",
        "radius of the fixed-radius baseline (the paper's); that policy checks it within [r_min, r_max]",
        0.0,
        10_000.0,
    )
    k_neighbors: int | None = _param(
        None, "slots", "neighbour slots K; None means min(n_agents - 1, 16)", 0, 1024, optional=True, kind="int"
    )
    goal_clip_m: float = _param(
        500.0, "m", "goal distance in the observation is clipped here (its direction never is)", 1.0, 1e6
    )
    pos_noise_std: float = _param(0.5, "m", "Gaussian noise on perceived neighbour positions", 0.0, 100.0)
    vel_noise_std: float = _param(0.5, "m/s", "Gaussian noise on perceived neighbour velocities", 0.0, 100.0)
    # --- scenarios -----------------------------------------------------------
    scenario: str = _param("circle_crossing", "-", "start/goal generator", choices=scenario_names)
    scenario_radius: float = _param(
        150.0,
        "m",
        "circle radius (circle_crossing) / half side (symmetric), for density_reference_agents agents",
        1.0,
        10_000.0,
    )
    arena_half_size: float = _param(
        150.0, "m", "half side of the square used by 'random', for density_reference_agents agents", 1.0, 10_000.0
    )
    density_reference_agents: int | None = _param(
        4,
        "agents",
        "team size the layout sizes (scenario_radius, arena_half_size) are for; n_agents above it grows them by "
        "sqrt(n_agents / this), keeping the paper's area density of starts; None: sizes fixed",
        1,
        256,
        optional=True,
        kind="int",
    )
    min_start_separation: float = _param(
        20.0, "m", "minimum distance between starts (and between goals)", 0.0, 10_000.0
    )
    min_start_goal_distance: float = _param(100.0, "m", "minimum start-to-goal distance in 'random'", 0.0, 10_000.0)
    goal_jitter: float = _param(10.0, "m", "random offset of goals from the antipode (circle_crossing)", 0.0, 1_000.0)
    start_speed: float = _param(0.0, "m/s", "initial speed of every agent", 0.0, 100.0)
    # --- non-cooperative agents ----------------------------------------------
    noncoop_behavior: str = _param("straight", "-", "how non-cooperative agents move", choices=noncoop_behavior_names)
    noncoop_speed: float = _param(10.0, "m/s", "cruise speed of scripted non-cooperative agents", 0.0, 100.0)
    erratic_speed_std: float = _param(3.0, "m/s", "std of 'erratic' speed-target perturbations", 0.0, 100.0)
    erratic_turn_std: float = _param(0.6, "rad/s", "std of 'erratic' turn-rate perturbations", 0.0, 10.0)
    erratic_period: int = _param(10, "steps", "steps between 'erratic' perturbation draws", 1, 10_000)
    # --- episode rules -------------------------------------------------------
    collision_mode: str = _param(
        "terminate", "-", "'terminate': both agents leave; 'count': only counted", choices=COLLISION_MODES
    )
    strict_actions: bool = _param(
        False,
        "-",
        "True: an action for an agent that has left raises; False: it is ignored and counted in the info "
        "key ignored_actions",
    )
    # --- reward --------------------------------------------------------------
    w_progress: float = _param(0.1, "1/m", "reward per metre of progress toward the goal", 0.0, 1e6)
    goal_bonus: float = _param(10.0, "-", "reward on reaching the goal", 0.0, 1e6)
    collision_penalty: float = _param(10.0, "-", "penalty on a collision", 0.0, 1e6)
    time_penalty: float = _param(0.01, "1/step", "penalty per step alive", 0.0, 1e6)
    attention_cost: float = _param(0.01, "1/step", "penalty per step at r_att = R_max; scales as (r/R_max)^2", 0.0, 1e6)
    attended_cost: float = _param(
        0.0, "1/agent/step", "penalty per neighbour slot filled this step (what perception really processed)", 0.0, 1e6
    )
    threat_penalty: float = _param(
        0.0,
        "1/agent/step",
        "penalty per sensed agent on a conflict course (true state) left outside r_att: makes seeing pay when it matters",
        0.0,
        1e6,
    )
    threat_horizon_s: float = _param(4.0, "s", "look-ahead of the conflict test of threat_penalty", 0.0, 600.0)
    threat_distance_m: float = _param(
        10.0, "m", "closest approach under constant velocities that makes a conflict (threat_penalty)", 0.0, 10_000.0
    )
    near_miss_penalty: float = _param(
        0.0,
        "1/step",
        "penalty per step times 1 - d / near_miss_distance_m, d the closest centre distance (true state; at contact d = 2 body_radius)",
        0.0,
        1e6,
    )
    near_miss_distance_m: float = _param(10.0, "m", "separation at which the near-miss penalty starts", 1e-6, 10_000.0)
    # --- rendering -----------------------------------------------------------
    render_fps: int = _param(30, "Hz", "frame rate of 'human' rendering", 1, 1000)
    render_size: int = _param(600, "px", "side of the square render window", 64, 4096)
    trail_length: int = _param(60, "steps", "trail points kept per agent for rendering", 0, 100_000)

    SECTION = "world"

    def __post_init__(self) -> None:
        super().__post_init__()
        # Hashed on every cached lookup in the step loop: compute it once.
        object.__setattr__(self, "_hash", hash(dataclasses.astuple(self)))

    def __hash__(self) -> int:
        return self._hash

    def _check_relations(self) -> None:
        if self.n_coop + self.n_noncoop < 1:
            fail("n_coop + n_noncoop", self.n_coop + self.n_noncoop, "at least 1 agent in the world")
        if self.n_coop + self.n_noncoop > 256:
            fail("n_coop + n_noncoop", self.n_coop + self.n_noncoop, "at most 256 agents")
        if self.r_min >= self.r_max:
            fail("r_min", self.r_min, f"r_min < r_max (= {self.r_max})")
        if self.r_max > self.r_obs:
            fail("r_max", self.r_max, f"r_max <= r_obs (= {self.r_obs}); attention cannot exceed the sensor")
        if self.noncoop_speed > self.v_max:
            fail("noncoop_speed", self.noncoop_speed, f"<= v_max (= {self.v_max})")
        if self.start_speed > self.v_max:
            fail("start_speed", self.start_speed, f"<= v_max (= {self.v_max})")

    # --- derived quantities ---------------------------------------------------
    @property
    def n_agents(self) -> int:
        """Agents in the world, cooperative and not."""
        return self.n_coop + self.n_noncoop

    @functools.cached_property
    def k_slots(self) -> int:
        """Neighbour slots K actually used (cached: every step of every world reads it)."""
        if self.k_neighbors is not None:
            return int(self.k_neighbors)
        return min(self.n_agents - 1, 16)

    @property
    def layout_scale(self) -> float:
        """Factor on the layout sizes: sqrt(n_agents / density_reference_agents), never below 1.

        Area density of starts is what stays the paper's: the area a layout
        fills grows as its size squared, so the size grows as sqrt(N). Teams
        at or below the reference keep the given sizes (and so, for the
        default 3 + 1, every layout bit for bit).
        """
        ref = self.density_reference_agents
        if ref is None or self.n_agents <= ref:
            return 1.0
        return math.sqrt(self.n_agents / ref)

    @property
    def scaled_scenario_radius(self) -> float:
        """``scenario_radius`` grown for the team size (m): the circle of 'circle_crossing', the square of 'symmetric'."""
        return self.scenario_radius * self.layout_scale

    @property
    def scaled_arena_half_size(self) -> float:
        """``arena_half_size`` grown for the team size (m): the square of 'random'."""
        return self.arena_half_size * self.layout_scale

    @property
    def collision_distance(self) -> float:
        """Centre distance below which two bodies overlap."""
        return 2.0 * self.body_radius


def parameter_table() -> list[dict[str, str]]:
    """Rows of name, default, unit, range and meaning, generated from the dataclass."""
    return parameter_rows(DarrmsConfig)


def make_config(config: DarrmsConfig | None = None, **overrides: Any) -> DarrmsConfig:
    """Merge keyword overrides into a config, rejecting unknown names clearly.

    ``max_cycles`` is PettingZoo's name for ``max_steps``; giving both is refused rather than one winning.
    """
    if "max_cycles" in overrides:
        if "max_steps" in overrides:
            fail(
                "max_cycles",
                overrides["max_cycles"],
                f"max_cycles or max_steps (= {overrides['max_steps']!r}), not both: max_cycles is PettingZoo's "
                "name for max_steps",
            )
        overrides["max_steps"] = overrides.pop("max_cycles")
    return build(DarrmsConfig, config, overrides)
