"""The DARRMS team policy's parameters, declared once with unit, meaning and range."""

from __future__ import annotations

from dataclasses import dataclass

from darrms_env.checks import ParamSet, param
from policies.darrms.radius_strategy import radius_mode_names
from policies.planning.config import PlannerConfig
from policies.planning.ordering import MAX_EXHAUSTIVE
from policies.prediction import predictor_names
from policies.radius import RadiusWeights


def _planner() -> PlannerConfig:
    # 20 knots of 0.2 s: a 4 s horizon whose knots fall on env steps (dt = 0.1 s).
    return PlannerConfig(knot_dt_s=0.2)


@dataclass(frozen=True)
class DarrmsParams(ParamSet):
    """Knobs of the team policy (``--set policy.NAME=VALUE``); the defaults are the benchmark's.

    The planner's and the radius's parameters are nested sets (``--set
    planner.NAME=...``, ``--set radius.NAME=...``). The safety check's
    threshold is the env's collision distance plus ``safety_margin_m``: the
    last-resort override acts well inside the planner's ``d_safe_m``.

    The benchmark's planner is ``PlannerConfig(knot_dt_s=0.2)``, not
    ``PlannerConfig()`` (0.25 s knots, a 5 s horizon): change it from this one,
    ``DarrmsParams().planner.replace(kappa=2.0)``, as ``--set planner.kappa=2`` does.
    """

    SECTION = "policy"

    replan_period: int = param(10, "steps", "T: steps between replans (1 s at dt = 0.1 s)", 1)
    radius_mode: str = param(
        "adaptive", "-", "adaptive: DARRMS; fixed: fixed_radius_m; sensor: r_obs", choices=radius_mode_names
    )
    fixed_radius_m: float | None = param(
        None,
        "m",
        "radius of mode 'fixed'; None is the config's baseline_radius (checked against [r_min, r_max] at reset)",
        0.0,
        kind="real",
        optional=True,
        open_low=True,
    )
    predictor: str = param("cv", "-", "predictor of the non-cooperative agents", choices=predictor_names)
    planner: PlannerConfig = param(unit="-", doc="the follower planner (section 'planner')", factory=_planner)
    radius: RadiusWeights = param(unit="-", doc="the radius weights (section 'radius')", factory=RadiusWeights)
    exhaustive_max: int = param(
        3, "-", "most followers searched exhaustively; branch and bound beyond", 0, MAX_EXHAUSTIVE
    )  # ordering.MAX_EXHAUSTIVE says why at most 6
    node_cap: int = param(64, "-", "branch-and-bound expansions per decision", 1)
    safety_horizon_s: float = param(
        2.0, "s", "look-ahead of the every-step safety check (0: off); it rolls out every step of it", 0.0, 60.0
    )
    safety_margin_m: float = param(
        1.5,
        "m",
        "safety check threshold beyond the env's collision distance: more than one step at v_max (1.2 m), "
        "so a pair closing head-on is caught a step before contact",
        0.0,
    )
    # --- decisions that stay cheap (DESIGN §4b); fixed and darrms share them all ---
    join_margin_m: float = param(
        0.0, "m", "a teammate joins the interaction set inside radius - this; once linked it stays while perceived", 0.0
    )
    recede_margin_m: float = param(
        10.0,
        "m",
        "past its closest approach, an agent farther than d_safe_m + this (+ kappa*sigma) is not interacted with",
        0.0,
    )
    order_memory_s: float = param(
        5.0,
        "s",
        "a dissolved interaction set's order is remembered this long, so a set that forms again replays it",
        0.0,
    )
    keep_horizon_s: float = param(
        2.0,
        "s",
        "a standing plan is kept (not re-solved) only while it covers this much future and keeps its margin; 0: always re-solve",
        0.0,
    )
    keep_tolerance_m: float = param(
        0.5,
        "m",
        "a standing plan may come this much inside d_safe_m (+ kappa*sigma) of the latest predictions and still be kept",
        0.0,
    )
    keep_drift_m: float = param(
        1.0, "m", "largest distance between an agent and its standing plan for the plan to be kept", 0.0
    )
    reorder_min_gain: float = param(
        0.05,
        "-",
        "a re-decision searches orders afresh only if its bound can beat the kept order by this fraction of its cost",
        0.0,
        1.0,
    )
    decision_budget_solves: int | None = param(
        20,
        "-",
        "solves one team decision (one step) may spend before it defers searches to the next step; None: unlimited",
        1,
        kind="int",
        optional=True,
    )
    decision_budget_work: float | None = param(
        40.0,
        "-",
        "solver work one team decision may spend before it defers searches, in small solves "
        "(a solve costs 1 + iterations x obstacles / 40; 40 is about 90 ms of CPU here); None: unlimited",
        1.0,
        kind="real",
        optional=True,
    )
    decision_budget_ms: float | None = param(
        None,
        "ms",
        "wall-clock budget of one team decision (makes records machine-dependent); None: off",
        0.0,
        kind="real",
        optional=True,
        open_low=True,
    )
